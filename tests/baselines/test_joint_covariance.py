"""Joint covariances of the Gaussian baselines over the horizon: known truth, references, exact marginals."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor

from baselines.gp import GPRegression, GPTime, _future_times, _obs_times
from baselines.kalman import KalmanCV, KalmanIMM, cv_forecast, cv_joint_covariance
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.gaussian import clean_covariance, joint_step_blocks

PROCESS_STD, MEAS_STD = 0.3, 0.1


@pytest.fixture(scope="module")
def walkers():
    """One window per walker (independent residuals), noise known."""
    rec = synthetic_recording(n_agents=4000, n_steps=20, process_std=PROCESS_STD, measurement_std=MEAS_STD,
                              seed=11, stagger=False)
    return track_windows(rec, 8, 12, stride=20)


@pytest.fixture(scope="module")
def scene():
    rec = synthetic_recording(n_agents=30, n_steps=30, process_std=0.3, measurement_std=0.1, seed=5)
    return track_windows(rec, 8, 12, stride=1)


def test_kalman_joint_equals_the_covariance_of_simulated_future_paths(walkers):
    assert len(walkers) == 4000
    f = KalmanCV(accel_std=PROCESS_STD, meas_std=MEAS_STD).fit(walkers).predict(walkers.observed(), 12)
    joint = f.joint_cov[0]
    residual = (walkers.future - f.mean).reshape(len(walkers), -1)  # (n, 24) step-major
    # whiten by the claimed joint: the empirical covariance must be the identity within sampling error
    L = np.linalg.cholesky(joint)
    white = np.linalg.solve(L, residual.T).T
    emp = white.T @ white / len(walkers)
    se = np.sqrt((1.0 + np.eye(24)) / len(walkers))
    assert np.max(np.abs(emp - np.eye(24)) / se) < 4.5
    # and the cross-step part matters: per-step independence is rejected by the same data
    L0 = np.linalg.cholesky(f.per_step().path_cov()[0])
    white0 = np.linalg.solve(L0, residual.T).T
    emp0 = white0.T @ white0 / len(walkers)
    assert np.max(np.abs(emp0 - np.eye(24)) / se) > 20


def test_kalman_marginals_are_exactly_the_per_step_recursion(scene):
    p = KalmanCV(accel_std=0.3, meas_std=0.1).fit(scene)
    f = p.predict(scene.observed(), 12)
    _, cov = cv_forecast(scene.obs, 12, 0.4, 0.3, 0.1)
    np.testing.assert_array_equal(f.cov[0], clean_covariance(cov))
    np.testing.assert_array_equal(joint_step_blocks(f.joint_cov), f.cov)
    np.testing.assert_array_equal(f.joint_cov[0], cv_joint_covariance(8, 12, 0.4, 0.3, 0.1))
    # the filterpy reference path gives the same joint
    q = KalmanCV(accel_std=0.3, meas_std=0.1, backend="filterpy").fit(scene)
    g = q.predict(scene.observed().subset(np.arange(5)), 12)
    np.testing.assert_allclose(g.joint_cov, f.joint_cov[:5], rtol=1e-9, atol=1e-14)


def test_kalman_cross_step_blocks_follow_the_state_transition():
    # two steps ahead from the same state: Cov(z_2, z_1) = H F P_1 H^T, hand-computed for one axis
    joint = cv_joint_covariance(8, 2, 0.4, 0.3, 0.1)
    from baselines.kalman import _gain_sequence, cv_model

    F, _, _, _ = cv_model(0.4, 0.3, 0.1)
    _, _, states = _gain_sequence(8, 2, 0.4, 0.3, 0.1, 10.0)
    P1 = states[0]
    expected = P1[0, 0] + 0.4 * P1[2, 0]  # x_2 = x_1 + dt vx_1 + noise
    assert joint[2, 0] == pytest.approx(expected, rel=1e-12)
    assert joint[0, 2] == joint[2, 0]


def test_imm_joint_keeps_the_per_step_covariances_and_agrees_with_filterpy(scene):
    kw = dict(accel_std_quiet=0.1, accel_std_manoeuvre=0.8, meas_std=0.1, learn_switch=False)
    f = KalmanIMM(**kw).fit(scene).predict(scene.observed(), 12)
    f.check()
    np.testing.assert_array_equal(joint_step_blocks(f.joint_cov), f.cov)
    g = KalmanIMM(backend="filterpy", **kw).fit(scene).predict(scene.observed().subset(np.arange(4)), 12)
    np.testing.assert_allclose(g.joint_cov, f.joint_cov[:4], rtol=1e-6, atol=1e-10)
    corr = f.joint_cov[0] / np.sqrt(np.outer(np.diag(f.joint_cov[0]), np.diag(f.joint_cov[0])))
    assert 0.5 < corr[0, 2] < 1.0  # x at steps 1 and 2 strongly, not perfectly, correlated


def test_gp_time_joint_is_the_scikit_learn_posterior_covariance(scene):
    p = GPTime(n_hyper_windows=60).fit(scene)
    f = p.predict(scene.observed().subset(np.arange(3)), 12)
    t_obs, t_fut = _obs_times(8, 0.4), _future_times(8, 12, 0.4)
    y = scene.obs[1, :, 0] - scene.obs[1, :, 0].mean()
    gpr = GaussianProcessRegressor(kernel=p._kernel, alpha=1e-10, optimizer=None).fit(t_obs, y)
    _, cov = gpr.predict(t_fut, return_cov=True)
    np.testing.assert_allclose(f.joint_cov[1][0::2, 0::2], cov, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(f.joint_cov[1][1::2, 1::2], cov, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(f.joint_cov[1][0::2, 1::2], 0.0)


def test_gp_regression_joint_keeps_its_marginals(scene):
    kw = dict(n_train_windows=150, n_hyper_windows=100)
    co = GPRegression(**kw).fit(scene).predict(scene.observed(), 12)
    ind = GPRegression(step_correlation="independent", **kw).fit(scene).predict(scene.observed(), 12)
    co.check()
    np.testing.assert_array_equal(co.cov, ind.cov)
    np.testing.assert_array_equal(ind.joint_cov, ind.per_step().path_cov())
    var = np.diag(co.joint_cov[0])[0::2]
    corr = co.joint_cov[0][0::2, 0::2] / np.sqrt(np.outer(var, var))
    assert corr[0, 1] > 0.3
    np.testing.assert_array_equal(co.joint_cov[:, 0::2, 1::2], 0.0)


# ------------------------------------------------- whole-path metrics, known truth
@pytest.fixture(scope="module")
def kalman_on_walkers(walkers):
    """kalman-cv with noise learned on other walkers, scored on ``walkers`` through the evaluator."""
    from toolkit.data.protocols import Split
    from toolkit.scoring.evaluate import evaluate
    from toolkit.windows import Windows

    rec = synthetic_recording(n_agents=5000, n_steps=20, process_std=PROCESS_STD, measurement_std=MEAS_STD,
                              seed=12, stagger=False)
    train = track_windows(rec, 8, 12, stride=20)
    split = Split("walkers", "within", train, Windows.empty(8, 12), walkers)
    predictor = KalmanCV()
    result = evaluate(predictor, split, keep_forecast=True)
    assert result.status == "ok", result.error
    return predictor, result


@pytest.mark.slow
def test_kalman_learns_the_generators_noise(kalman_on_walkers):
    predictor, _ = kalman_on_walkers
    assert predictor.accel_std_ == pytest.approx(PROCESS_STD, rel=0.1)
    assert predictor.meas_std_ == pytest.approx(MEAS_STD, rel=0.1)


@pytest.mark.slow
def test_kalman_best_of_20_beats_its_mean_path(kalman_on_walkers):
    _, result = kalman_on_walkers
    values = result.per_window
    assert values["min_ade_20"].mean() < 0.8 * values["ade"].mean()
    assert values["min_ade_1"].mean() > values["min_ade_5"].mean() > values["min_ade_20"].mean()
    assert result.sample_kind == "joint"


@pytest.mark.slow
def test_kalman_whole_path_coverage_is_nominal(kalman_on_walkers):
    _, result = kalman_on_walkers
    assert result.per_window["coverage_path_95"].mean() == pytest.approx(95.0, abs=2.0)
    assert result.per_window["coverage_95"].mean() == pytest.approx(95.0, abs=2.0)


@pytest.mark.slow
def test_joint_sampling_lowers_the_path_energy_score(kalman_on_walkers, walkers):
    from toolkit.metrics.trajectory import path_energy_score

    _, result = kalman_on_walkers
    joint = result.per_window["energy_path"]
    per_step = path_energy_score(result.forecast.per_step(), walkers.future)
    diff = per_step - joint
    assert diff.mean() > 4 * diff.std(ddof=1) / np.sqrt(len(diff))
