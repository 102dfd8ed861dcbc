"""Trajectory-level metrics: golden values, scoringrules references, calibration of the coverage and ranks."""

from __future__ import annotations

import numpy as np
import pytest
import scoringrules as sr
from scipy.stats import chi2

from tests.toolkit.three_windows import COV, MEAN, TRUTH
from toolkit.forecast import Forecast
from toolkit.gaussian import block_diagonal_joint
from toolkit.metrics.coverage import mahalanobis_sq
from toolkit.metrics.table import metric_spec
from toolkit.metrics.trajectory import (
    multivariate_rank_histogram,
    multivariate_ranks,
    path_coverage,
    path_energy_score,
    path_mahalanobis_sq,
    variogram_score,
)


def test_path_mahalanobis_golden_on_the_three_windows():
    f = Forecast(mean=MEAN, cov=COV)
    # by hand: 9 + 4 + 0 + 25/4; 9 + 0 + 0 + 0.04/0.25; 0 + (16*9 + 2*8.5*12 + 9*16)/71.75
    np.testing.assert_allclose(path_mahalanobis_sq(f, TRUTH), [19.25, 9.16, 492 / 71.75], rtol=1e-10)
    np.testing.assert_allclose(path_mahalanobis_sq(f, TRUTH), mahalanobis_sq(f, TRUTH).sum(axis=1), rtol=1e-10)
    np.testing.assert_array_equal(path_coverage(f, TRUTH), [0.0, 1.0, 1.0])  # chi2_4(0.95) = 9.49


def test_path_mahalanobis_uses_the_cross_step_covariance():
    joint = np.eye(4)
    joint[0, 2] = joint[2, 0] = 0.5  # x_1 and x_2 correlated
    f = Forecast(mean=np.zeros((1, 2, 2)), joint_cov=joint[None])
    truth = np.array([[[1.0, 0.0], [1.0, 0.0]]])
    assert path_mahalanobis_sq(f, truth)[0] == pytest.approx(1 / 0.75)  # [1 1] [[1 .5] [.5 1]]^-1 [1 1]^T
    assert path_mahalanobis_sq(f.per_step(), truth)[0] == pytest.approx(2.0)


def test_variogram_golden_and_against_scoringrules():
    samples = np.array([[[[0.0, 0.0]], [[1.0, 3.0]]]])  # one window, two samples, one step
    truth = np.array([[[0.0, 4.0]]])
    f = Forecast.from_samples(samples)
    # components x, y: forecast mean |x - y|^0.5 = (0 + sqrt 2) / 2, truth 2; both ordered pairs
    assert variogram_score(f, truth)[0] == pytest.approx(2 * (2 - np.sqrt(2) / 2) ** 2)
    rng = np.random.default_rng(3)
    samples = rng.standard_normal((5, 32, 4, 2)).cumsum(axis=2)
    truth = rng.standard_normal((5, 4, 2)).cumsum(axis=1)
    f = Forecast.from_samples(samples)
    for p in (0.5, 1.0, 2.0):
        expected = sr.vs_ensemble(truth.reshape(5, 8), samples.reshape(5, 32, 8), p=p, backend="numpy")
        np.testing.assert_allclose(variogram_score(f, truth, p=p), expected, rtol=1e-10)


def test_path_energy_against_scoringrules():
    rng = np.random.default_rng(4)
    samples = rng.standard_normal((6, 32, 3, 2))
    truth = rng.standard_normal((6, 3, 2))
    f = Forecast.from_samples(samples)
    expected = sr.es_ensemble(truth.reshape(6, 6), samples.reshape(6, 32, 6), estimator="fair", backend="numpy")
    np.testing.assert_allclose(path_energy_score(f, truth), expected, rtol=1e-9)


def _gaussian_paths(n, m, horizon, seed, scale=1.0):
    """Calibrated (scale 1) or mis-scaled sample forecasts of correlated random-walk paths, and truths."""
    rng = np.random.default_rng(seed)
    truth = rng.standard_normal((n, horizon, 2)).cumsum(axis=1)
    samples = scale * rng.standard_normal((n, m, horizon, 2)).cumsum(axis=2)
    return Forecast.from_samples(samples), truth


def test_sample_path_coverage_is_nominal_for_calibrated_samples():
    f, truth = _gaussian_paths(4000, 32, 6, seed=5)
    assert path_coverage(f, truth).mean() == pytest.approx(0.95, abs=0.01)
    narrow, truth = _gaussian_paths(2000, 32, 6, seed=6, scale=0.5)
    assert path_coverage(narrow, truth).mean() < 0.6


def test_gaussian_path_coverage_is_nominal_for_a_calibrated_joint():
    rng = np.random.default_rng(7)
    a = rng.standard_normal((1, 8, 8))
    joint = np.repeat(a @ a.transpose(0, 2, 1) + 0.1 * np.eye(8), 5000, axis=0)
    truth = (np.linalg.cholesky(joint[0]) @ rng.standard_normal((8, 5000))).T.reshape(5000, 4, 2)
    f = Forecast(mean=np.zeros((5000, 4, 2)), joint_cov=joint)
    assert path_coverage(f, truth).mean() == pytest.approx(0.95, abs=0.01)
    assert path_coverage(f.per_step(), truth).mean() != pytest.approx(0.95, abs=0.02)
    np.testing.assert_allclose(path_mahalanobis_sq(f, truth).mean(), chi2.mean(8), rtol=0.05)


@pytest.mark.parametrize("pre_rank", ["average", "band_depth"])
def test_rank_histogram_is_flat_when_calibrated(pre_rank):
    f, truth = _gaussian_paths(3300, 10, 4, seed=8)
    counts = multivariate_rank_histogram(f, truth, pre_rank=pre_rank, n_samples=10)
    assert counts.shape == (11,) and counts.sum() == 3300
    expected = 3300 / 11
    assert ((counts - expected) ** 2 / expected).sum() < chi2.ppf(0.999, 10)
    np.testing.assert_array_equal(multivariate_ranks(f, truth, pre_rank, 10),
                                  multivariate_ranks(f, truth, pre_rank, 10))


def test_rank_histogram_shows_an_over_confident_forecast():
    f, truth = _gaussian_paths(2200, 10, 4, seed=9, scale=0.5)
    average = multivariate_rank_histogram(f, truth, pre_rank="average", n_samples=10)
    assert average[0] + average[-1] > 1.5 * (2 / 11) * average.sum()  # U-shaped
    depth = multivariate_rank_histogram(f, truth, pre_rank="band_depth", n_samples=10)
    assert depth[0] > 3 * depth.sum() / 11  # the truth is outlying
    with pytest.raises(ValueError, match="pre_rank"):
        multivariate_ranks(f, truth, pre_rank="depth")


def test_table_entries():
    for key, unit in (("coverage_path_95", "%"), ("energy_path", "m"), ("variogram", "m")):
        spec = metric_spec(key)
        assert spec.probabilistic and spec.unit == unit and spec.description
    f = Forecast(mean=MEAN, cov=COV)
    np.testing.assert_array_equal(metric_spec("coverage_path_95").fn(f, TRUTH), [0.0, 100.0, 100.0])
    assert block_diagonal_joint(COV).shape == (3, 4, 4)


def test_rank_histogram_figure(tmp_path):
    from toolkit.reporting.plots import plot_rank_histogram

    f, truth = _gaussian_paths(200, 10, 3, seed=10)
    counts = {"calibrated": multivariate_rank_histogram(f, truth, n_samples=10)}
    out = plot_rank_histogram(tmp_path / "ranks.png", counts)
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("kind", ["average", "band_depth"])
def test_pre_ranks_are_those_of_the_double_argsort_ties_too(kind):
    """Each component's rank is the inverse of the permutation that sorts it: argsort of argsort, from one sort."""
    from toolkit.metrics.trajectory import _pre_ranks

    rng = np.random.default_rng(4)
    for shape in [(1, 1, 1), (3, 33, 24), (17, 5, 2), (2, 21, 7)]:
        vectors = rng.standard_normal(shape)
        tied = np.round(vectors, 1)
        tied[:, 1:3] = tied[:, :1]  # duplicated paths
        for v in (vectors, tied):
            ranks = v.argsort(axis=1).argsort(axis=1) + 1.0
            size = v.shape[1]
            want = ranks.mean(axis=2) if kind == "average" else ((size - ranks) * (ranks - 1.0)).mean(axis=2)
            np.testing.assert_array_equal(_pre_ranks(v, kind), want)
