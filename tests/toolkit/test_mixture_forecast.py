"""Mixture forecasts: the Gaussian mixture a forecast carries, its density, moments, samples and metrics."""

from __future__ import annotations

import numpy as np
import pytest

import toolkit.mixture
from toolkit.forecast import Forecast
from toolkit.metrics.scores import gaussian_nll, mixture_nll, mode_count, mode_entropy
from toolkit.metrics.table import METRICS, apply_metrics
from toolkit.mixture import GaussianMixture, mixture_moments, sample_mixture

LARGE_S = 200_000


def _random_mixture(n=3, k=3, horizon=4, seed=0, weighted=True) -> GaussianMixture:
    rng = np.random.default_rng(seed)
    means = rng.normal(scale=2.0, size=(n, k, horizon, 2))
    a = rng.normal(scale=0.5, size=(n, k, horizon, 2, 2))
    covs = a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(2)
    weights = rng.dirichlet(np.ones(k), size=n) if weighted else None
    return GaussianMixture(means, covs, weights)


def _direct_log_density(mix: GaussianMixture, truth: np.ndarray) -> np.ndarray:
    """``log sum_k w_k N(y_t; mu_kt, S_kt)`` per window and step, by a loop over plain numpy formulas."""
    n, k, horizon, _ = mix.means.shape
    w = mix.weight_array()
    out = np.empty((n, horizon))
    for i in range(n):
        for t in range(horizon):
            density = 0.0
            for c in range(k):
                cov = mix.covs[i, c, t]
                d = truth[i, t] - mix.means[i, c, t]
                density += w[i, c] * np.exp(-0.5 * d @ np.linalg.solve(cov, d)) / (
                    2 * np.pi * np.sqrt(np.linalg.det(cov)))
            out[i, t] = np.log(density)
    return out


@pytest.mark.parametrize("chunk", [1024, 2])
def test_mixture_nll_equals_a_direct_evaluation_of_the_mixture_density(chunk, monkeypatch):
    monkeypatch.setattr(toolkit.mixture, "DENSITY_CHUNK", chunk)  # windows in blocks, or all at once
    mix = _random_mixture()
    forecast = Forecast.from_mixture(mix, 10, seed=0)
    truth = np.random.default_rng(1).normal(scale=2.0, size=(3, 4, 2))
    expected = -_direct_log_density(mix, truth).mean(axis=1)
    np.testing.assert_allclose(mixture_nll(forecast, truth), expected, rtol=1e-9)
    # not the Gaussian fitted to the mixture's moments
    assert not np.allclose(gaussian_nll(forecast, truth), expected, rtol=1e-3)


def test_whole_path_log_density_is_the_mixture_of_the_products_over_steps():
    mix = _random_mixture(seed=2)
    truth = np.random.default_rng(3).normal(scale=2.0, size=(3, 4, 2))
    one_mode = [GaussianMixture(mix.means[:, [c]], mix.covs[:, [c]]) for c in range(mix.n_components)]
    per_mode = np.stack([m.log_density_per_step(truth).sum(axis=1) for m in one_mode], axis=1)  # (n, K)
    expected = np.log((mix.weight_array() * np.exp(per_mode)).sum(axis=1))
    np.testing.assert_allclose(mix.log_density_path(truth), expected, rtol=1e-10)


def test_log_density_is_stable_far_from_every_component():
    mix = _random_mixture()
    truth = np.full((3, 4, 2), 1e3)  # every component's density underflows to zero in float64
    log_density = mix.log_density_per_step(truth)
    assert np.all(np.isfinite(log_density)) and np.all(log_density < -1e3)


def test_one_component_mixture_nll_is_the_gaussian_nll():
    mix = _random_mixture(k=1, weighted=False)
    forecast = Forecast.from_mixture(mix, 10, seed=0)
    truth = np.random.default_rng(4).normal(size=(3, 4, 2))
    np.testing.assert_allclose(mixture_nll(forecast, truth), gaussian_nll(forecast, truth), rtol=1e-12)


@pytest.mark.slow
def test_weighted_mixture_samples_have_the_mixture_moments():
    mix = _random_mixture(n=2, k=3, horizon=2, seed=5)
    samples = mix.sample(LARGE_S, seed=6)
    mean, cov = mix.moments()
    sample_mean = samples.mean(axis=1)
    centred = samples - sample_mean[:, None]
    sample_cov = np.einsum("nshi,nshj->nhij", centred, centred) / LARGE_S
    mean_se = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1) / LARGE_S)
    assert np.all(np.abs(sample_mean - mean) < 6 * mean_se)
    products = np.einsum("nshi,nshj->nshij", centred, centred)
    assert np.all(np.abs(sample_cov - cov) < 6 * products.std(axis=1) / np.sqrt(LARGE_S) + 1e-12)


def test_weighted_sampling_picks_components_by_their_weights():
    means = np.zeros((2, 3, 1, 2))
    means[:, :, 0, 0] = [0.0, 100.0, 200.0]
    covs = np.broadcast_to(1e-6 * np.eye(2), (2, 3, 1, 2, 2)).copy()
    weights = np.array([[0.2, 0.0, 0.8], [0.5, 0.25, 0.25]])
    samples = sample_mixture(means, covs, 40_000, seed=0, weights=weights)
    share = np.stack([(np.abs(samples[:, :, 0, 0] - x) < 1).mean(axis=1) for x in (0.0, 100.0, 200.0)], axis=1)
    np.testing.assert_allclose(share, weights, atol=0.01)
    assert share[0, 1] == 0.0  # a component of weight zero is never picked


def test_equal_weights_keep_the_arithmetic_of_the_ensembles_and_mc_mixtures():
    """``weights=None``: the moments and paths the ensembles and MC mixtures always had, bit for bit."""
    mix = _random_mixture(n=4, k=5, horizon=3, weighted=False)
    means, covs = mix.means, mix.covs
    forecast = Forecast.from_mixture(mix, 100, seed=7)
    # the formulas as they were before mixtures had weights
    mean = means.mean(axis=1)
    centred = means - mean[:, None]
    cov = covs.mean(axis=1) + np.einsum("nkhi,nkhj->nhij", centred, centred) / means.shape[1]
    np.testing.assert_array_equal(forecast.mean, mean)
    np.testing.assert_array_equal(forecast.cov, cov)
    rng = np.random.default_rng(7)
    pick = rng.integers(0, 5, size=(4, 100))
    rows = np.arange(4)[:, None]
    chol = np.linalg.cholesky(covs)[rows, pick]
    paths = means[rows, pick] + np.einsum("nshij,nshj->nshi", chol, rng.standard_normal((4, 100, 3, 2)))
    np.testing.assert_allclose(forecast.samples, paths, rtol=1e-12, atol=1e-12)
    # weights of 1/K give the same moments (to rounding)
    weighted = mixture_moments(means, covs, mix.weight_array())
    np.testing.assert_allclose(weighted[0], mean, rtol=1e-12)
    np.testing.assert_allclose(weighted[1], cov, rtol=1e-12)


def test_mode_count_and_entropy():
    mix = _random_mixture(n=2, k=3)
    weights = np.array([[0.5, 0.5, 0.0], [1 / 3, 1 / 3, 1 / 3]])
    forecast = Forecast.from_mixture(GaussianMixture(mix.means, mix.covs, weights), 10, seed=0)
    np.testing.assert_array_equal(mode_count(forecast), [2, 3])
    np.testing.assert_allclose(mode_entropy(forecast), [np.log(2), np.log(3)])
    gaussian = Forecast(mean=forecast.mean, cov=forecast.cov)
    np.testing.assert_array_equal(mode_count(gaussian), [1, 1])
    np.testing.assert_array_equal(mode_entropy(gaussian), [0, 0])


def test_sample_forecasts_without_components_have_no_density_columns():
    samples = np.random.default_rng(0).normal(size=(3, 20, 4, 2))
    forecast = Forecast.from_samples(samples)
    truth = np.zeros((3, 4, 2))
    values = apply_metrics([m for m in METRICS if m.key in ("mixture_nll", "modes", "mode_entropy", "nll")],
                           forecast, truth)
    assert values["mixture_nll"] is None and values["modes"] is None and values["mode_entropy"] is None
    assert values["nll"] is not None


def test_mixture_columns_are_not_in_the_default_view():
    printed = {m.key for m in METRICS if m.printed}
    assert not {"mixture_nll", "modes", "mode_entropy"} & printed


def test_subset_and_first_steps_keep_the_mixture():
    forecast = Forecast.from_mixture(_random_mixture(n=4, k=2, horizon=5), 10, seed=0)
    truth = np.random.default_rng(8).normal(size=(4, 5, 2))
    sub = forecast.subset(np.array([2, 0]))
    np.testing.assert_array_equal(mixture_nll(sub, truth[[2, 0]]), mixture_nll(forecast, truth)[[2, 0]])
    short = forecast.first_steps(3)
    assert short.mixture.means.shape == (4, 2, 3, 2)
    np.testing.assert_allclose(mixture_nll(short, truth[:, :3]),
                               -forecast.mixture.log_density_per_step(truth)[:, :3].mean(axis=1))


def test_bad_mixtures_are_named():
    mix = _random_mixture(n=2, k=2, horizon=3)
    mean, cov = mix.moments()
    with pytest.raises(ValueError, match=r"Forecast.mixture must have components"):
        Forecast(mean=mean[:1], cov=cov[:1], mixture=mix)
    with pytest.raises(ValueError, match=r"weights must have shape"):
        GaussianMixture(mix.means, mix.covs, np.ones((2, 3)) / 3)
    bad = Forecast(mean=mean, cov=cov, mixture=GaussianMixture(mix.means, mix.covs, np.array([[0.5, 0.6], [0.5, 0.5]])))
    with pytest.raises(ValueError, match=r"weights of window 0 sum to 1.1"):
        bad.check()
    covs = mix.covs.copy()
    covs[1, 0, 2] = [[1.0, 0.0], [0.0, -1.0]]
    with pytest.raises(ValueError, match=r"covs is not positive semi-definite \(first in window 1, component 0"):
        Forecast(mean=mean, cov=cov, mixture=GaussianMixture(mix.means, covs, mix.weights)).check()
