"""Proper scores and sharpness (toolkit.metrics.scores).

Golden values on the three-window fixture of ``test_metrics_core`` (horizon 2),
worked out from the closed forms:

Gaussian NLL per step, log(2 pi) + log(det)/2 + d^2/2 with log(2 pi) = 1.837877:
    w1: det 4, d^2 13, 6.25  -> 9.031024, 5.656024 -> 7.343524
    w2: det 1, d^2 9, 0.16   -> 6.337877, 1.917877 -> 4.127877
    w3: det 1, 71.75; d^2 0, 6.857143 -> 1.837877, 1.837877 + 2.136594 + 3.428571 -> 4.620460
CRPS of N(mu, s^2) at z = (y - mu)/s: s (z (2 Phi(z) - 1) + 2 phi(z) - 1/sqrt(pi)); at z = 0
it is 0.233695 s. x: w1 z = 3, 0 -> (2.436575 + 0.233695)/2 = 1.335135 ...
Sharpness sqrt(det): w1 2, 2; w2 1, 1; w3 1, sqrt(71.75) = 8.470537 -> 2, 1, 4.735269.
Standard deviations: x w1 1, 1; w2 1, 2; w3 1, 3;  y w1 2, 2; w2 1, 0.5; w3 1, 4.

Sample fixture: three samples per window, offset from the truth along x only by
    w1: (0, 0), (5, 5), (1, 1)     w2: (0, 2), (3, 0), (4, 4)     w3: (1, 1), (2, 0), (5, 5)
(offsets at steps 1, 2). Along x the energy score is the 1-D fair CRPS:
mean |d_i| - sum_{i != j} |d_i - d_j| / (2 * 3 * 2):
    w1: 2 - 20/12 = 1/3 at both steps                      -> 1/3
    w2: 7/3 - 16/12 = 1;  2 - 16/12 = 2/3                  -> 5/6
    w3: 8/3 - 16/12 = 4/3;  2 - 20/12 = 1/3                -> 5/6
and the y samples equal the truth, so CRPS_y = 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scoringrules
from scipy.stats import gaussian_kde

from tests.toolkit.three_windows import COV, MEAN, TRUTH
from toolkit.forecast import Forecast
from toolkit.metrics.scores import (
    KDE_LOG_DENSITY_FLOOR,
    crps_ensemble,
    crps_gaussian,
    crps_x,
    crps_y,
    energy_score,
    energy_score_per_step,
    gaussian_kde_logpdf,
    gaussian_nll,
    gaussian_nll_per_step,
    kde_clipped_share,
    kde_log_density_per_step,
    kde_nll,
    sharpness,
    std_x,
    std_y,
)

OFFSETS_X = np.array([
    [[0.0, 0.0], [5.0, 5.0], [1.0, 1.0]],
    [[0.0, 2.0], [3.0, 0.0], [4.0, 4.0]],
    [[1.0, 1.0], [2.0, 0.0], [5.0, 5.0]],
])  # (window, sample, step)


def sample_fixture() -> Forecast:
    samples = np.repeat(TRUTH[:, None], 3, axis=1).copy()
    samples[..., 0] += OFFSETS_X
    return Forecast(mean=samples.mean(axis=1), samples=samples)


@pytest.fixture
def gaussian() -> Forecast:
    return Forecast(mean=MEAN, cov=COV)


# --------------------------------------------------------------- Gaussian
def test_gaussian_nll_golden(gaussian):
    np.testing.assert_allclose(
        gaussian_nll_per_step(gaussian, TRUTH),
        [[9.031024, 5.656024], [6.337877, 1.917877], [1.837877, 7.403042]], atol=1e-6,
    )
    np.testing.assert_allclose(gaussian_nll(gaussian, TRUTH), [7.343524, 4.127877, 4.620460], atol=1e-6)


def test_gaussian_nll_against_scipy(gaussian):
    from scipy.stats import multivariate_normal

    ref = [[-multivariate_normal(MEAN[i, t], COV[i, t]).logpdf(TRUTH[i, t]) for t in range(2)] for i in range(3)]
    np.testing.assert_allclose(gaussian_nll_per_step(gaussian, TRUTH), ref, rtol=1e-9)


def test_crps_gaussian_golden(gaussian):
    np.testing.assert_allclose(crps_x(gaussian, TRUTH), [1.335135, 0.350542, 1.020510], atol=1e-6)
    np.testing.assert_allclose(crps_y(gaussian, TRUTH), [3.392611, 1.292459, 1.321730], atol=1e-6)
    # z = 0 gives sigma (sqrt(2/pi) - 1/sqrt(pi))
    assert crps_gaussian(gaussian, TRUTH, 0)[1, 0] == pytest.approx(math.sqrt(2 / math.pi) - 1 / math.sqrt(math.pi))


def test_crps_gaussian_against_scoringrules_and_samples(gaussian):
    for axis in (0, 1):
        sigma = np.sqrt(COV[..., axis, axis])
        ref = scoringrules.crps_normal(TRUTH[..., axis], MEAN[..., axis], sigma)
        np.testing.assert_allclose(crps_gaussian(gaussian, TRUTH, axis), ref, rtol=1e-9)
    # the closed form against the ensemble estimate at a large sample count
    rng = np.random.default_rng(0)
    draws = MEAN[..., 0, None] + np.sqrt(COV[..., 0, 0])[..., None] * rng.standard_normal((3, 2, 200_000))
    np.testing.assert_allclose(crps_ensemble(draws, TRUTH[..., 0]), crps_gaussian(gaussian, TRUTH, 0), rtol=1e-2)


def test_crps_ensemble_fair_against_scoringrules_and_a_loop():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((4, 3, 7))
    y = rng.standard_normal((4, 3))
    ref = scoringrules.crps_ensemble(y, x, estimator="fair")
    np.testing.assert_allclose(crps_ensemble(x, y), ref, rtol=1e-9)
    m = 7
    loop = np.mean(np.abs(x - y[..., None]), axis=-1) - np.abs(x[..., :, None] - x[..., None, :]).sum(
        axis=(-1, -2)
    ) / (2 * m * (m - 1))
    np.testing.assert_allclose(crps_ensemble(x, y), loop, rtol=1e-9)
    # one member: the absolute error
    np.testing.assert_allclose(crps_ensemble(x[..., :1], y), np.abs(x[..., 0] - y))


def test_sample_crps_golden():
    f = sample_fixture()
    np.testing.assert_allclose(crps_x(f, TRUTH), [1 / 3, 5 / 6, 5 / 6], atol=1e-12)
    np.testing.assert_allclose(crps_y(f, TRUTH), [0.0, 0.0, 0.0], atol=1e-12)


# ------------------------------------------------------------- sharpness
def test_sharpness_golden(gaussian):
    np.testing.assert_allclose(sharpness(gaussian, TRUTH), [2.0, 1.0, (1 + math.sqrt(71.75)) / 2])
    np.testing.assert_allclose(std_x(gaussian, TRUTH), [1.0, 1.5, 2.0])
    np.testing.assert_allclose(std_y(gaussian, TRUTH), [2.0, 0.75, 2.5])


def test_probabilistic_scores_need_a_distribution():
    det = Forecast(mean=MEAN)
    for fn in (gaussian_nll, crps_x, sharpness, kde_nll, energy_score):
        with pytest.raises(ValueError, match="probabilistic"):
            fn(det, TRUTH)


# ---------------------------------------------------------------- energy
def test_energy_score_golden():
    f = sample_fixture()
    np.testing.assert_allclose(energy_score_per_step(f, TRUTH), [[1 / 3, 1 / 3], [1, 2 / 3], [4 / 3, 1 / 3]])
    np.testing.assert_allclose(energy_score(f, TRUTH), [1 / 3, 5 / 6, 5 / 6])
    # two samples at (0, 0) and (3, 4), truth (0, 0): 2.5 - 2 * 5 / 4 = 0; truth (0, 4): 3.5 - 2.5 = 1
    samples = np.array([[[[0.0, 0.0]], [[3.0, 4.0]]]])
    two = Forecast(mean=samples.mean(axis=1), samples=samples)
    assert energy_score(two, np.zeros((1, 1, 2)))[0] == pytest.approx(0.0)
    assert energy_score(two, np.array([[[0.0, 4.0]]]))[0] == pytest.approx(1.0)


def test_energy_score_against_scoringrules():
    rng = np.random.default_rng(2)
    for m in (2, 5, 8, 32):
        samples = rng.standard_normal((6, m, 3, 2))
        truth = rng.standard_normal((6, 3, 2))
        f = Forecast(mean=samples.mean(axis=1), samples=samples)
        ref = scoringrules.es_ensemble(truth, np.moveaxis(samples, 1, 2), estimator="fair")  # (6, 3)
        np.testing.assert_allclose(energy_score_per_step(f, truth, n_samples=m), ref, rtol=1e-5)
        np.testing.assert_allclose(energy_score(f, truth, n_samples=m), ref.mean(axis=1), rtol=1e-5)


def test_energy_score_of_gaussian_is_seeded_and_near_the_truth():
    rng = np.random.default_rng(3)
    n = 2000
    mean = rng.normal(size=(n, 2, 2))
    cov = np.broadcast_to(np.eye(2) * 0.25, (n, 2, 2, 2)).copy()
    truth = mean + 0.5 * rng.standard_normal((n, 2, 2))
    f = Forecast(mean=mean, cov=cov)
    a, b = energy_score(f, truth), energy_score(f, truth)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, energy_score(f, truth, seed=1))
    # for a calibrated isotropic Gaussian N(0, s^2 I): E ES = E||X - Y|| - E||X - X'|| / 2
    # = s sqrt(pi) - s sqrt(pi) / 2 (X - Y ~ N(0, 2 s^2 I), Rayleigh mean s sqrt(2) sqrt(pi/2))
    assert a.mean() == pytest.approx(0.5 * math.sqrt(math.pi) / 2, rel=0.03)


# ------------------------------------------------------------------- KDE
def test_vectorised_kde_equals_scipy():
    rng = np.random.default_rng(4)
    samples = rng.standard_normal((3, 2, 40, 2)) * [1.5, 0.3] + rng.normal(size=(3, 2, 1, 2)) * 5
    points = samples[:, :, :5] + rng.normal(size=(3, 2, 5, 2))
    ours = gaussian_kde_logpdf(samples, points)
    ref = np.array([[gaussian_kde(samples[i, t].T).logpdf(points[i, t].T) for t in range(2)] for i in range(3)])
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    np.testing.assert_allclose(gaussian_kde_logpdf(samples, points, dtype=np.float32), ref, atol=2e-4)
    # correlated cloud
    c = rng.multivariate_normal([0, 0], [[1.0, 0.9], [0.9, 1.0]], size=300)
    p = rng.normal(size=(7, 2))
    np.testing.assert_allclose(gaussian_kde_logpdf(c, p), gaussian_kde(c.T).logpdf(p.T), atol=1e-6)


def test_kde_nll_of_samples_against_scipy_loop():
    rng = np.random.default_rng(5)
    samples = rng.standard_normal((4, 25, 3, 2)) * 0.5
    truth = rng.standard_normal((4, 3, 2)) * 0.7
    truth[0, 2] = [40.0, 40.0]  # far away: clipped at -20
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    ref = np.zeros(4)
    for i in range(4):
        logs = [max(gaussian_kde(samples[i, :, t].T).logpdf(truth[i, t][:, None])[0], -20.0) for t in range(3)]
        ref[i] = -np.mean(logs)
    np.testing.assert_allclose(kde_nll(f, truth), ref, atol=2e-4)
    assert kde_log_density_per_step(f, truth)[0, 2] < KDE_LOG_DENSITY_FLOOR


def test_kde_clipped_share_counts_the_steps_scipy_puts_below_the_floor():
    rng = np.random.default_rng(8)
    samples = rng.standard_normal((5, 30, 4, 2)) * 0.2
    truth = rng.standard_normal((5, 4, 2)) * 0.2
    truth[1, [0, 3]] = [30.0, -30.0]  # two of four steps far outside the samples
    truth[4, :] = [50.0, 50.0]  # every step
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    ref = np.array([[gaussian_kde(samples[i, :, t].T).logpdf(truth[i, t][:, None])[0] < KDE_LOG_DENSITY_FLOOR
                     for t in range(4)] for i in range(5)]).mean(axis=1)
    share = kde_clipped_share(f, truth)
    np.testing.assert_array_equal(share, ref)
    assert share[1] == 0.5 and share[4] == 1.0 and share[0] == 0.0
    # one KDE serves both columns: the clip share and the NLL agree with fresh computations
    kde_nll(f, truth)
    np.testing.assert_array_equal(kde_clipped_share(f, truth), share)
    fresh = Forecast(mean=f.mean, samples=samples.copy())
    np.testing.assert_array_equal(kde_nll(f, truth), kde_nll(fresh, truth.copy()))
    # a lower floor clips fewer steps
    assert (kde_clipped_share(f, truth, floor=-1e6) == 0).all()


def test_kde_clipped_column_on_the_leaderboard():
    from toolkit.metrics.table import METRICS, apply_metrics

    rng = np.random.default_rng(9)
    samples = rng.standard_normal((6, 20, 3, 2)) * 0.1
    truth = samples.mean(axis=1).copy()
    truth[:3] += 25.0  # half the windows are clipped at every step
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    spec = next(s for s in METRICS if s.key == "kde_clipped")
    values = apply_metrics([spec], f, truth)["kde_clipped"]
    np.testing.assert_array_equal(values, [100.0, 100.0, 100.0, 0.0, 0.0, 0.0])
    assert apply_metrics([spec], Forecast(mean=truth), truth)["kde_clipped"] is None


def test_kde_nll_of_gaussian_equals_scipy_on_its_samples(gaussian):
    # the Gaussian path samples mean + L z with one z per step shared by all windows
    n_samples, seed = 500, 7
    z = np.random.default_rng(seed).standard_normal((2, n_samples, 2))
    ref = np.zeros((3, 2))
    for i in range(3):
        for t in range(2):
            chol = np.linalg.cholesky(COV[i, t])
            pts = MEAN[i, t] + z[t] @ chol.T
            ref[i, t] = gaussian_kde(pts.T).logpdf(TRUTH[i, t][:, None])[0]
    ours = kde_log_density_per_step(gaussian, TRUTH, n_samples=n_samples, seed=seed)
    np.testing.assert_allclose(ours, ref, atol=2e-4)
    np.testing.assert_allclose(kde_nll(gaussian, TRUTH, n_samples, seed), -np.maximum(ref, -20).mean(axis=1), atol=2e-4)


def test_kde_nll_of_gaussian_is_near_the_gaussian_nll():
    # Scott's kernel widens N(0, S) to about N(0, (1 + 2000^(-1/3)) S): NLL a little above the Gaussian one
    rng = np.random.default_rng(6)
    n = 3000
    mean = rng.normal(size=(n, 2, 2))
    cov = np.broadcast_to(np.array([[0.3, 0.1], [0.1, 0.2]]), (n, 2, 2, 2)).copy()
    chol = np.linalg.cholesky(cov[0, 0])
    truth = mean + rng.standard_normal((n, 2, 2)) @ chol.T
    f = Forecast(mean=mean, cov=cov)
    gap = kde_nll(f, truth).mean() - gaussian_nll(f, truth).mean()
    # the widened Gaussian alone costs log c + 1/c - 1 = 0.003 nats (c = 1 + 2000^(-1/3)); the noise of a
    # 2000-sample KDE costs a little more (the mean of a log lies below the log of the mean)
    widen = 2000 ** (-1 / 3)
    assert math.log(1 + widen) + 1 / (1 + widen) - 1 < gap < 0.03


def test_degenerate_samples_give_the_clip():
    samples = np.zeros((2, 5, 2, 2))  # every sample on the mean
    f = Forecast(mean=np.zeros((2, 2, 2)), samples=samples)
    np.testing.assert_allclose(kde_nll(f, np.ones((2, 2, 2))), [20.0, 20.0])


def test_energy_per_step_and_window_share_the_draws():
    rng = np.random.default_rng(8)
    n = 600  # more than one chunk of windows
    mean = rng.normal(size=(n, 3, 2))
    cov = np.broadcast_to(np.eye(2) * 0.2, (n, 3, 2, 2)).copy()
    f = Forecast(mean=mean, cov=cov)
    truth = mean + rng.normal(size=(n, 3, 2)) * 0.4
    np.testing.assert_allclose(energy_score(f, truth), energy_score_per_step(f, truth).mean(axis=1), rtol=1e-12)


@pytest.mark.parametrize("m", [2, 5, 33, 100])
def test_kde_of_samples_made_in_cache_sized_blocks_equals_the_whole_bit_for_bit(m, monkeypatch):
    from toolkit.metrics import scores

    rng = np.random.default_rng(m)
    f = Forecast.from_samples(rng.normal(size=(37, m, 12, 2)) * np.array([0.1, 3.0]))
    truth = rng.normal(size=(37, 12, 2))
    monkeypatch.setattr(scores, "KDE_SAMPLE_BLOCK", 10**9)
    whole = scores._kde_log_density_per_step(f, truth, 2000, 0)
    for block in (1, 3 * m * 12, 1 << 16):
        monkeypatch.setattr(scores, "KDE_SAMPLE_BLOCK", block)
        assert scores._kde_log_density_per_step(f, truth, 2000, 0).tobytes() == whole.tobytes()
