"""Tests of the Kalman-filter baselines: filterpy agreement, known-truth noise recovery
(conformance: tests/test_conformance.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from baselines.kalman import (
    KalmanCV,
    KalmanIMM,
    cv_forecast,
    cv_forecast_filterpy,
    cv_model,
    imm_forecast,
    imm_forecast_filterpy,
)
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError
from toolkit.metrics.coverage import coverage_2d
from toolkit.predictors.registry import create_predictor


def _split_by_agent(windows, n_test_agents):
    agents = np.unique(windows.agent)
    is_test = np.isin(windows.agent, agents[-n_test_agents:])
    return windows.subset(~is_test), windows.subset(is_test)


@pytest.fixture(scope="module")
def noisy_scene():
    rec = synthetic_recording(n_agents=40, n_steps=30, process_std=0.3, measurement_std=0.1, seed=5)
    return track_windows(rec, 8, 12, stride=1)


@pytest.fixture(scope="module")
def straight_scene():
    rec = synthetic_recording(n_agents=30, n_steps=30, process_std=0.0, measurement_std=0.0, seed=3)
    return _split_by_agent(track_windows(rec, 8, 12, stride=1), 8)


# ---------------------------------------------------------------- the model
def test_process_noise_is_the_generators_white_noise_acceleration_model():
    dt, accel = 0.4, 0.7
    F, Q, H, R = cv_model(dt, accel, 0.2)
    per_axis = accel**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    expected = np.kron(per_axis, np.eye(2))  # state order [x, y, vx, vy]
    np.testing.assert_allclose(Q, expected, rtol=1e-12)
    np.testing.assert_allclose(F, [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_allclose(H @ np.array([1.0, 2.0, 3.0, 4.0]), [1.0, 2.0])
    np.testing.assert_allclose(R, 0.04 * np.eye(2))


def test_batched_cv_equals_per_window_filterpy(noisy_scene):
    obs = noisy_scene.obs[:6]
    m1, c1 = cv_forecast(obs, 12, 0.4, 0.3, 0.1)
    m2, c2 = cv_forecast_filterpy(obs, 12, 0.4, 0.3, 0.1)
    np.testing.assert_allclose(m1, m2, atol=1e-10)
    np.testing.assert_allclose(np.broadcast_to(c1, c2.shape), c2, atol=1e-12)
    # the forecast variance grows with the horizon and includes R
    assert np.all(np.diff(c1[:, 0, 0]) > 0)
    assert c1[0, 0, 0] > 0.1**2


def test_batched_imm_equals_filterpy_imm_estimator(noisy_scene):
    obs = noisy_scene.obs[::37][:6]
    args = (obs, 12, 0.4, (0.1, 1.5), 0.1, 0.07)
    m1, c1, p1 = imm_forecast(*args)
    m2, c2, p2 = imm_forecast_filterpy(*args)
    np.testing.assert_allclose(m1, m2, atol=1e-8)
    np.testing.assert_allclose(c1, c2, atol=1e-8)
    np.testing.assert_allclose(p1, p2, atol=1e-8)
    assert not np.allclose(p1, 0.5), "mode probabilities should depend on the data"


def test_predictor_backends_agree(noisy_scene):
    train, test = _split_by_agent(noisy_scene, 5)
    obs = test.subset(np.arange(5)).observed()
    for cls, kw in ((KalmanCV, {"accel_std": 0.3, "meas_std": 0.1}),
                    (KalmanIMM, {"accel_std_quiet": 0.1, "accel_std_manoeuvre": 1.0, "meas_std": 0.1,
                                 "learn_switch": False})):
        fast = cls(**kw).fit(train).predict(obs, 7)
        slow = cls(backend="filterpy", **kw).fit(train).predict(obs, 7)
        np.testing.assert_allclose(fast.mean, slow.mean, atol=1e-8)
        np.testing.assert_allclose(fast.cov, slow.cov, atol=1e-8)


# ------------------------------------------------------------- known truth
@pytest.mark.parametrize("process_std, measurement_std", [(0.05, 0.05), (0.3, 0.1)])
def test_kalman_cv_recovers_generator_noise_and_is_calibrated(process_std, measurement_std):
    rec = synthetic_recording(n_agents=300, n_steps=40, process_std=process_std,
                              measurement_std=measurement_std, seed=1)
    train, test = _split_by_agent(track_windows(rec, 8, 12, stride=1), 100)
    model = KalmanCV().fit(train)
    fit = model.describe_fit()
    assert fit["noise"] == "learned"
    assert fit["accel_std"] == pytest.approx(process_std, rel=0.2)
    assert fit["meas_std"] == pytest.approx(measurement_std, rel=0.2)
    forecast = model.predict(test.observed(), 12)
    forecast.check()
    coverage = coverage_2d(forecast, test.future).mean()
    assert 0.93 <= coverage <= 0.97


def test_given_noise_is_used_as_is(noisy_scene):
    model = KalmanCV(accel_std=0.3, meas_std=0.1).fit(noisy_scene)
    assert model.describe_fit()["noise"] == "given"
    assert model.accel_std_ == 0.3 and model.meas_std_ == 0.1
    mean, cov = cv_forecast(noisy_scene.obs[:4], 12, 0.4, 0.3, 0.1)
    f = model.predict(noisy_scene.subset(np.arange(4)).observed(), 12)
    np.testing.assert_allclose(f.mean, mean)
    np.testing.assert_allclose(f.cov, np.broadcast_to(cov, f.cov.shape), rtol=1e-9)


def test_imm_learns_a_quiet_and_a_manoeuvring_model():
    rec = synthetic_recording(n_agents=60, n_steps=40, process_std=0.3, measurement_std=0.05, seed=2)
    train = track_windows(rec, 8, 12, stride=2)
    model = create_predictor("kalman-imm", tiny=True).fit(train)
    fit = model.describe_fit()
    json.dumps(fit)
    assert fit["accel_std_quiet"] <= fit["accel_std_manoeuvre"]
    assert 0.0 < fit["switch_prob"] < 1.0
    assert fit["meas_std"] == pytest.approx(0.05, rel=0.3)


@pytest.mark.parametrize("name", ["kalman-cv", "kalman-imm"])
def test_noise_free_straight_walkers_are_forecast_exactly(name, straight_scene):
    train, test = straight_scene
    forecast = create_predictor(name, tiny=True).fit(train).predict(test.observed(), 12)
    ade = np.linalg.norm(forecast.mean - test.future, axis=-1).mean()
    assert ade < 0.01


def test_any_horizon_is_forecast(noisy_scene):
    model = KalmanCV(accel_std=0.3, meas_std=0.1).fit(noisy_scene)
    obs = noisy_scene.subset(np.arange(3)).observed()
    long = model.predict(obs, 20)
    short = model.predict(obs, 5)
    assert long.mean.shape == (3, 20, 2)
    np.testing.assert_allclose(long.mean[:, :5], short.mean)
    np.testing.assert_allclose(long.cov[:, :5], short.cov)


def test_bad_configuration_raises(noisy_scene):
    with pytest.raises(ConfigError, match="backend"):
        KalmanCV(backend="gpu").fit(noisy_scene)
    with pytest.raises(ConfigError, match="meas_std"):
        KalmanCV(meas_std=-1.0).fit(noisy_scene)
    with pytest.raises(ConfigError, match="switch_prob"):
        KalmanIMM(switch_prob=1.5).fit(noisy_scene)
