"""Mixture forecasts: their moments are those of their samples (heteroscedastic MC dropout, ensembles)."""

from __future__ import annotations

import numpy as np
import pytest

import bayes.predictors
from bayes.mixture import mixture_moments, sample_mixture
from toolkit.forecast import moments_from_samples
from toolkit.gaussian import psd_cholesky
from toolkit.predictors.conformance import default_data
from toolkit.predictors.registry import create_predictor

LARGE_S = 40_000


def _assert_moments_of_samples(mean, cov, samples):
    """``mean`` (n, h, 2) and ``cov`` (n, h, 2, 2) are the moments of ``samples`` (n, S, h, 2), within 6 std errors."""
    s = samples.shape[1]
    sample_mean, sample_cov = moments_from_samples(samples)
    mean_se = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1) / s)
    assert np.all(np.abs(sample_mean - mean) < 6 * mean_se + 1e-12)
    centred = samples - sample_mean[:, None]
    products = np.einsum("nshi,nshj->nshij", centred, centred)
    cov_se = products.std(axis=1) / np.sqrt(s)
    assert np.all(np.abs(sample_cov - cov) < 6 * cov_se + 1e-12)


def test_mixture_moments_of_two_components_by_hand():
    means = np.array([[[[0.0, 0.0]], [[2.0, 0.0]]]])  # (1, 2, 1, 2)
    covs = np.broadcast_to(np.eye(2), (1, 2, 1, 2, 2))
    mean, cov = mixture_moments(means, covs)
    np.testing.assert_allclose(mean, [[[1.0, 0.0]]])
    np.testing.assert_allclose(cov, [[[[2.0, 0.0], [0.0, 1.0]]]])  # I + spread of the means (1 along x)


def test_mixture_samples_have_the_mixture_moments():
    rng = np.random.default_rng(0)
    means = rng.normal(size=(3, 4, 2, 2))
    a = rng.normal(size=(3, 4, 2, 2, 2))
    covs = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)
    samples = sample_mixture(means, covs, LARGE_S, seed=1)
    _assert_moments_of_samples(*mixture_moments(means, covs), samples)
    np.testing.assert_array_equal(sample_mixture(means, covs, 5, seed=1), sample_mixture(means, covs, 5, seed=1))
    assert not np.allclose(sample_mixture(means, covs, 5, seed=2), sample_mixture(means, covs, 5, seed=1))


def test_mixture_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match=r"\(n, n_components, horizon, 2, 2\)"):
        mixture_moments(np.zeros((2, 3, 4, 2)), np.zeros((2, 3, 4, 2)))


@pytest.mark.parametrize("name", ["lstm-het-mc", "cnn-het-mc", "lstm-ens"])
def test_forecast_moments_are_those_of_its_samples(name, tmp_path, monkeypatch):
    data = default_data()
    predictor = create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(data.train, data.val)
    test = data.test.subset(np.arange(3))
    monkeypatch.setattr(bayes.predictors, "MIXTURE_SAMPLES", LARGE_S)
    forecast = predictor.predict(test.observed(), test.pred_len, seed=4)
    assert forecast.samples.shape == (3, LARGE_S, test.pred_len, 2)
    _assert_moments_of_samples(forecast.mean, forecast.cov, forecast.samples)
    # the forecast carries the mixture it came from: one equally weighted component per pass or member
    assert forecast.mixture.weights is None
    assert forecast.mixture.n_components == (5 if name.endswith("-ens") else 30)
    mean, cov = forecast.mixture.moments()
    np.testing.assert_array_equal(mean, forecast.mean)
    np.testing.assert_array_equal(cov, forecast.cov)


def test_components_factored_once_give_the_paths_of_factoring_every_picked_copy():
    """Sampling factors each component's covariance once and picks the factors: the paths are bit-identical."""
    rng = np.random.default_rng(3)
    means = rng.normal(size=(7, 4, 5, 2))
    a = rng.normal(size=(7, 4, 5, 2, 2))
    covs = a @ a.transpose(0, 1, 2, 4, 3)
    covs[0, 1, 2] = [[0.0, 0.0], [0.0, 1.0]]  # a singular component
    got = sample_mixture(means, covs, 30, seed=11)
    # the paths drawn by factoring the covariance of every picked component again
    draw = np.random.default_rng(11)
    pick = draw.integers(0, 4, size=(7, 30))
    rows = np.arange(7)[:, None]
    z = draw.standard_normal((7, 30, 5, 2))
    expected = means[rows, pick] + np.einsum("nshij,nshj->nshi", psd_cholesky(covs[rows, pick]), z)
    np.testing.assert_array_equal(got, expected)
