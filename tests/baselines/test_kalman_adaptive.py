"""Tests of kalman-adaptive: filterpy agreement, nesting of kalman-cv, learning on speed-dependent noise
(conformance: tests/test_conformance.py)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.kalman import KalmanCV, cv_forecast_filterpy
from baselines.kalman_adaptive import KalmanAdaptive, adaptive_forecast, observed_speed
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.forecast import joint_step_blocks
from toolkit.metrics.scores import gaussian_nll
from toolkit.windows import Windows


def _speed_dependent_walkers(seed: int, n_per_group: int) -> Windows:
    """Walkers in three speed bands whose acceleration noise is 0.3 s^-1 times their speed."""
    parts = []
    for g, (lo, hi) in enumerate([(0.3, 0.5), (0.9, 1.1), (1.6, 1.8)]):
        rec = synthetic_recording(n_agents=n_per_group, n_steps=20, process_std=0.3 * (lo + hi) / 2,
                                  measurement_std=0.05, speed=(lo, hi), seed=seed * 10 + g, stagger=False)
        parts.append(track_windows(rec, 8, 12, stride=20))
    return Windows.concat(parts)


def test_batched_filter_equals_filterpy_per_window():
    rec = synthetic_recording(n_agents=6, n_steps=20, process_std=0.3, measurement_std=0.1, seed=2)
    w = track_windows(rec, 8, 12, stride=20)
    accel = np.array([0.05, 0.2, 0.4, 0.8, 1.5, 3.0])[: len(w)]
    mean, cov, states = adaptive_forecast(w.obs, 12, 0.4, accel, 0.1)
    for i in range(len(w)):
        m, c = cv_forecast_filterpy(w.obs[i: i + 1], 12, 0.4, float(accel[i]), 0.1)
        np.testing.assert_allclose(mean[i], m[0], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(cov[i], c[0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(states[i, :, :2, :2] + 0.01 * np.eye(2), c[0], rtol=1e-9, atol=1e-12)


def test_zero_speed_coefficient_is_kalman_cv():
    rec = synthetic_recording(n_agents=20, n_steps=20, process_std=0.3, measurement_std=0.1, seed=3)
    w = track_windows(rec, 8, 12, stride=20)
    f = KalmanAdaptive(accel_base=0.3, accel_per_speed=0.0, meas_std=0.1).fit(w).predict(w.observed(), 12)
    g = KalmanCV(accel_std=0.3, meas_std=0.1).fit(w).predict(w.observed(), 12)
    np.testing.assert_allclose(f.mean, g.mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(f.joint_cov, g.joint_cov, rtol=1e-8, atol=1e-12)
    np.testing.assert_array_equal(joint_step_blocks(f.joint_cov), f.cov)
    # steps of 0.5 m and 1 m in 0.5 s: 1 m/s and 2 m/s
    np.testing.assert_allclose(observed_speed(np.array([[[0, 0], [0.3, 0.4], [0.3, 1.4]]]), 0.5), [1.5])


@pytest.mark.slow
def test_learns_speed_dependent_noise_and_beats_kalman_cv_held_out():
    train, test = _speed_dependent_walkers(1, 600), _speed_dependent_walkers(2, 600)
    adaptive = KalmanAdaptive().fit(train)
    cv = KalmanCV().fit(train)
    assert adaptive.accel_per_speed_ == pytest.approx(0.3, rel=0.2)  # the generator's 0.3 per m/s
    assert adaptive.accel_base_ < 0.1
    nll_adaptive = gaussian_nll(adaptive.predict(test.observed(), 12), test.future).mean()
    nll_cv = gaussian_nll(cv.predict(test.observed(), 12), test.future).mean()
    assert nll_adaptive <= nll_cv - 0.02
    info = adaptive.describe_fit()
    assert info["noise"] == "learned" and info["fit_nll"] is not None


def test_bad_parameters_raise():
    from toolkit.errors import ConfigError

    rec = synthetic_recording(n_agents=5, n_steps=20, seed=4)
    w = track_windows(rec, 8, 12, stride=20)
    with pytest.raises(ConfigError, match="accel_per_speed"):
        KalmanAdaptive(accel_per_speed=-1.0).fit(w)
    with pytest.raises(ValueError, match=r"accel_std must have shape \(n,\)"):
        adaptive_forecast(w.obs, 12, 0.4, np.ones(2), 0.1)


@pytest.mark.slow
def test_same_marginal_scale_as_kalman_cv_for_constant_speed():
    # sanity: with the speeds all equal, the learned noise at that speed matches kalman-cv's
    rec = synthetic_recording(n_agents=800, n_steps=20, process_std=0.3, measurement_std=0.05, speed=(1.0, 1.0),
                              seed=6, stagger=False)
    w = track_windows(rec, 8, 12, stride=20)
    adaptive, cv = KalmanAdaptive().fit(w), KalmanCV().fit(w)
    at_speed = adaptive.accel_base_ + adaptive.accel_per_speed_ * observed_speed(w.obs, 0.4).mean()
    assert at_speed == pytest.approx(cv.accel_std_, rel=0.1)
