"""Tests of the Gaussian-process baselines: closed forms against scikit-learn, known truth
(conformance: tests/test_conformance.py)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor

from baselines.gp import (
    JITTER,
    GPRegression,
    GPTime,
    fit_shared_kernel,
    regression_kernel,
    shared_kernel_lml,
    time_kernel,
)
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError
from toolkit.predictors.conformance import check_predictor
from toolkit.predictors.registry import create_predictor
from toolkit.speed import SPEED_FLOOR, observed_speed


def _split_by_agent(windows, n_test_agents):
    agents = np.unique(windows.agent)
    is_test = np.isin(windows.agent, agents[-n_test_agents:])
    return windows.subset(~is_test), windows.subset(is_test)


@pytest.fixture(scope="module")
def noisy_split():
    rec = synthetic_recording(n_agents=30, n_steps=30, process_std=0.3, measurement_std=0.05, seed=4)
    return _split_by_agent(track_windows(rec, 8, 12, stride=1), 6)


@pytest.fixture(scope="module")
def straight_split():
    rec = synthetic_recording(n_agents=30, n_steps=30, process_std=0.0, measurement_std=0.0, seed=3)
    return _split_by_agent(track_windows(rec, 8, 12, stride=1), 8)


def test_gp_time_closed_form_equals_per_window_sklearn_fit(noisy_split):
    train, test = noisy_split
    model = GPTime(n_hyper_windows=80).fit(train)
    obs = test.subset(np.arange(4)).observed()
    forecast = model.predict(obs, 12)
    t_obs = ((np.arange(8) - 3.5) * 0.4)[:, None]
    t_fut = (3.5 * 0.4 + 0.4 * np.arange(1, 13))[:, None]
    for i in range(4):
        for axis in range(2):
            y = obs.obs[i, :, axis]
            gpr = GaussianProcessRegressor(kernel=model._kernel, alpha=JITTER, optimizer=None)
            gpr.fit(t_obs, y - y.mean())
            mean, std = gpr.predict(t_fut, return_std=True)
            np.testing.assert_allclose(forecast.mean[i, :, axis], mean + y.mean(), atol=1e-8)
            np.testing.assert_allclose(np.sqrt(forecast.cov[i, :, axis, axis]), std, rtol=1e-6)
    np.testing.assert_allclose(forecast.cov[..., 0, 1], 0.0, atol=1e-12)


def test_gp_time_hyperparameters_are_learned_not_initial(noisy_split):
    train, _ = noisy_split
    model = GPTime(n_hyper_windows=80).fit(train)
    assert not np.allclose(model.kernel_theta_, time_kernel().theta)
    fit = model.describe_fit()
    json.dumps(fit)
    # white noise of the generator: 0.05 m per axis; the learned level is of that order
    assert 0.02**2 < fit["noise_level"] < 0.1**2


def test_shared_kernel_lml_equals_sklearn():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 3))
    Y = np.column_stack([np.sin(X[:, 0]), X[:, 1] * 0.5, X[:, 2] ** 2]) + 0.1 * rng.normal(size=(40, 3))
    Y = (Y - Y.mean(0)) / Y.std(0)
    kernel = regression_kernel()
    theta = kernel.theta + 0.3
    gpr = GaussianProcessRegressor(kernel=kernel, alpha=JITTER, optimizer=None).fit(X, Y)
    expected, expected_grad = gpr.log_marginal_likelihood(theta, eval_gradient=True)
    lml, grad = shared_kernel_lml(kernel, theta, X, Y)
    assert lml == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(grad, expected_grad, rtol=1e-7, atol=1e-9)
    fitted, best = fit_shared_kernel(kernel, X, Y)
    assert best >= expected


def test_gp_regression_truncates_shorter_horizons_and_rejects_longer(noisy_split):
    train, test = noisy_split
    model = create_predictor("gp-regression", tiny=True).fit(train)
    obs = test.observed()
    full = model.predict(obs, 12)
    short = model.predict(obs, 5)
    np.testing.assert_allclose(short.mean, full.mean[:, :5])
    np.testing.assert_allclose(short.cov, full.cov[:, :5])
    with pytest.raises(ConfigError, match="horizon 13"):
        model.predict(obs, 13)
    full.check()
    assert np.all(full.cov[..., 0, 0] > 0) and np.all(full.cov[..., 1, 1] > 0)


def test_gp_regression_rejects_other_observation_length(noisy_split):
    train, test = noisy_split
    model = create_predictor("gp-regression", tiny=True).fit(train)
    rec = synthetic_recording(n_agents=4, n_steps=25, seed=9)
    other = track_windows(rec, 6, 12).observed()
    with pytest.raises(ConfigError, match="obs_len"):
        model.predict(other, 12)


def test_gp_regression_uses_documented_subset_sizes(noisy_split):
    train, _ = noisy_split
    model = GPRegression(n_train_windows=120, n_hyper_windows=60).fit(train)
    assert model.train_inputs_.shape == (120, 14)
    assert model.train_outputs_.shape == (120, 24)
    assert model.describe_fit()["n_train_windows"] == 120
    refit = GPRegression(n_train_windows=120, n_hyper_windows=60).fit(train)
    np.testing.assert_array_equal(model.train_inputs_, refit.train_inputs_)


@pytest.mark.parametrize("name", ["gp-time", "gp-regression"])
def test_noise_free_straight_walkers_are_forecast_exactly(name, straight_split):
    train, test = straight_split
    forecast = create_predictor(name, tiny=True).fit(train).predict(test.observed(), 12)
    forecast.check()
    ade = np.linalg.norm(forecast.mean - test.future, axis=-1).mean()
    assert ade < 0.01


def _faster(windows, factor):
    """The same paths walked ``factor`` times as fast (offsets from the last observation times ``factor``)."""
    last = windows.obs[:, -1:]
    return replace(windows, obs=last + factor * (windows.obs - last), future=None, neighbours=None)


@pytest.mark.parametrize("cls", [GPRegression, GPTime])
def test_speed_norm_forecasts_twice_the_offsets_and_four_times_the_covariances_at_twice_the_speed(cls, noisy_split):
    train, test = noisy_split
    sizes = {"n_train_windows": 120, "n_hyper_windows": 60} if cls is GPRegression else {"n_hyper_windows": 60}
    model = cls(speed_norm=True, **sizes).fit(train)
    obs = test.observed()
    assert np.all(observed_speed(obs.obs, obs.dt) > SPEED_FLOOR)
    slow, fast = model.predict(obs, 12), model.predict(_faster(obs, 2.0), 12)
    last = obs.obs[:, -1:]
    np.testing.assert_allclose(fast.mean - last, 2.0 * (slow.mean - last), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(fast.cov, 4.0 * slow.cov, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(fast.joint_cov, 4.0 * slow.joint_cov, rtol=1e-6, atol=1e-12)
    # without it the spread is the same at any speed (gp-time) or not four times (gp-regression)
    plain = cls(**sizes).fit(train)
    assert not np.allclose(plain.predict(_faster(obs, 2.0), 12).cov, 4.0 * plain.predict(obs, 12).cov, rtol=0.05)
    # a standing walker gets the floor's scale and a finite forecast
    standing = replace(obs, obs=np.repeat(last, obs.obs_len, axis=1))
    f = model.predict(standing, 12)
    assert np.all(np.isfinite(f.mean)) and np.all(np.isfinite(f.cov)) and np.all(f.cov[..., 0, 0] > 0)


def test_speed_norm_is_a_parameter_of_both_and_off_by_default():
    for name in ("gp-regression", "gp-time"):
        p = create_predictor(name, tiny=True)
        assert p.get_params()["speed_norm"] is False
        assert create_predictor(name, tiny=True, overrides={"speed_norm": True}).get_params()["speed_norm"] is True


@pytest.mark.slow
def test_speed_normalised_gp_regression_passes_the_conformance_suite():
    result = check_predictor(lambda: create_predictor("gp-regression", tiny=True, overrides={"speed_norm": True}))
    assert result.passed, result.format()
