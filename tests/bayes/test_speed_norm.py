"""Speed-normalised networks (``speed_norm``): equivariance to walking speed, the floor, the cache key."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bayes import cache
from bayes.training import Normaliser
from toolkit.data.cutting import track_windows
from toolkit.data.protocols import split_by_agent
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.predictors.conformance import check_predictor
from toolkit.predictors.registry import create_predictor
from toolkit.speed import SPEED_FLOOR, observed_speed, speed_scale
from toolkit.windows import Windows


def faster(windows: Windows, factor: float) -> Windows:
    """The same paths walked ``factor`` times as fast: offsets from the last observation times ``factor``."""
    last = windows.obs[:, -1:]
    return replace(windows, obs=last + factor * (windows.obs - last), future=None, neighbours=None)


def _fitted(name, data, cache_dir, **overrides):
    overrides = {"cache_dir": cache_dir, "speed_norm": True, **overrides}
    return create_predictor(name, tiny=True, overrides=overrides).fit(data.train, data.val)


def _covariances(f: Forecast) -> list[np.ndarray]:
    return [c for c in (f.cov, f.joint_cov) if c is not None]


def assert_equivariant(slow: Forecast, fast: Forecast, last: np.ndarray, factor: float) -> None:
    """``fast`` has ``factor`` times the offsets (means, samples) and ``factor**2`` times the covariances."""
    np.testing.assert_allclose(fast.mean - last, factor * (slow.mean - last), rtol=1e-5, atol=1e-6)
    if slow.samples is not None:
        np.testing.assert_allclose(fast.samples - last[:, None], factor * (slow.samples - last[:, None]),
                                   rtol=1e-5, atol=1e-6)
    slow_covs, fast_covs = _covariances(slow), _covariances(fast)
    assert len(slow_covs) == len(fast_covs)
    for a, b in zip(slow_covs, fast_covs):
        np.testing.assert_allclose(b, factor ** 2 * a, rtol=1e-4, atol=1e-9)


def test_speed_scale_is_the_mean_observed_step_with_a_floor():
    obs = np.zeros((3, 5, 2))
    obs[0, :, 0] = np.arange(5) * 0.5  # 0.5 m per step
    obs[1, :, 1] = np.arange(5) * 0.01  # 1 cm per step: below the floor at dt = 0.4 s
    dt = 0.4
    np.testing.assert_allclose(observed_speed(obs, dt), [0.5 / dt, 0.01 / dt, 0.0])
    np.testing.assert_allclose(speed_scale(obs, dt), [0.5, SPEED_FLOOR * dt, SPEED_FLOOR * dt])
    with pytest.raises(ConfigError, match="dt"):
        speed_scale(obs, 0.0)


@pytest.mark.slow
def test_a_network_fitted_on_walkers_of_one_speed_forecasts_the_same_paths_at_twice_the_speed_to_scale(tmp_path):
    """Fitted on walkers of 1 m/s, tested on their own paths at 1 and 2 m/s: twice the offsets, four times the cov."""
    rec = synthetic_recording(n_agents=12, n_steps=24, speed=(1.0, 1.0), process_std=0.02, measurement_std=0.01,
                              seed=4, stagger=False)
    windows = track_windows(rec, 8, 12, stride=3)
    train, val = split_by_agent(windows, n_agents=2, order="id")
    assert np.allclose(observed_speed(train.obs, train.dt), 1.0, atol=0.1)  # one speed
    obs = train.observed()
    last = obs.obs[:, -1:]
    fitted = {}
    for on in (True, False):
        fitted[on] = create_predictor("cnn-het", tiny=True, overrides={
            "speed_norm": on, "cache_dir": str(tmp_path)}).fit(train, val)
    model = fitted[True]
    slow, fast = model.predict(obs, 12), model.predict(faster(obs, 2.0), 12)
    np.testing.assert_allclose(fast.mean - last, 2.0 * (slow.mean - last), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(fast.cov, 4.0 * slow.cov, rtol=1e-4, atol=1e-9)
    # the offsets are not trivially zero (the tiny training budget leaves them short of the walkers' 4.8 m)
    assert np.median(np.linalg.norm(slow.mean[:, -1] - last[:, 0], axis=-1)) > 0.2
    # without the option the same training gives neither (the network never saw 2 m/s)
    plain = fitted[False]
    p_slow, p_fast = plain.predict(obs, 12), plain.predict(faster(obs, 2.0), 12)
    assert not np.allclose(p_fast.mean - last, 2.0 * (p_slow.mean - last), rtol=0.05, atol=0.05)
    assert not np.allclose(p_fast.cov, 4.0 * p_slow.cov, rtol=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cnn-het", "lstm-mc", "cnn-het-mc", "cnn", "lstm-ens", "cnn-la", "lstm-het-la"])
def test_twice_the_speed_gives_twice_the_offsets_and_four_times_the_covariances(name, data, cache_dir):
    model = _fitted(name, data, cache_dir)
    obs = data.test.observed()
    assert np.all(observed_speed(obs.obs, obs.dt) > SPEED_FLOOR)  # the floor plays no part
    slow = model.predict(obs, 12, seed=3)
    fast = model.predict(faster(obs, 2.0), 12, seed=3)
    assert not np.allclose(fast.mean, slow.mean)
    assert_equivariant(slow, fast, obs.obs[:, -1:], 2.0)
    if name != "cnn":
        assert _covariances(slow)


@pytest.mark.slow
def test_without_speed_norm_the_spread_does_not_follow_the_speed(data, cache_dir):
    """The counterpart: an ordinary Gaussian head does not give four times the covariance."""
    model = _fitted("cnn-het", data, cache_dir, speed_norm=False)
    obs = data.test.observed()
    slow, fast = model.predict(obs, 12), model.predict(faster(obs, 2.0), 12)
    assert not np.allclose(fast.cov, 4.0 * slow.cov, rtol=0.05)


@pytest.mark.slow
def test_speed_norm_combines_with_cv_residual(data, cache_dir):
    model = _fitted("cnn-het", data, cache_dir, cv_residual=True)
    obs = data.test.observed()
    assert_equivariant(model.predict(obs, 12), model.predict(faster(obs, 2.0), 12), obs.obs[:, -1:], 2.0)


@pytest.mark.slow
def test_a_standing_walker_gets_the_floor_and_a_finite_forecast(data, cache_dir):
    model = _fitted("cnn-het", data, cache_dir)
    obs = data.test.observed().subset(np.arange(3))
    standing = replace(obs, obs=np.repeat(obs.obs[:, -1:], obs.obs_len, axis=1))  # no motion at all
    np.testing.assert_allclose(speed_scale(standing.obs, standing.dt), SPEED_FLOOR * standing.dt)
    f = model.predict(standing, 12)
    assert np.all(np.isfinite(f.mean)) and np.all(np.isfinite(f.cov))
    assert np.all(np.linalg.eigvalsh(f.cov) > 0)
    # the same for a walker creeping below the floor (5 cm/s): the same scale as standing, finite too
    creeping = replace(standing, obs=standing.obs + 0.05 * standing.dt * np.arange(obs.obs_len)[None, :, None])
    np.testing.assert_allclose(speed_scale(creeping.obs, creeping.dt), SPEED_FLOOR * standing.dt)
    assert np.all(np.isfinite(model.predict(creeping, 12).cov))


def test_the_normaliser_maps_units_back_with_the_scale_and_its_square(data):
    norm = Normaliser.fit(data.train, speed_norm=True)
    obs = data.test.obs[:2]
    scale = speed_scale(obs, data.test.dt)
    outputs = np.zeros((2, 12, 2))
    plain = Normaliser.fit(data.train)
    assert not np.allclose(norm.target_std, plain.target_std)
    world = norm.to_world(outputs, obs, data.test.dt)
    expected = np.broadcast_to(scale[:, None, None] * norm.target_mean, world.shape)
    np.testing.assert_allclose(world - obs[:, -1:], expected)
    cov = np.broadcast_to(np.eye(2), (2, 12, 2, 2))
    np.testing.assert_allclose(norm.cov_to_world(cov, obs, data.test.dt)[:, 0, 0, 0],
                               scale ** 2 * norm.target_std[0] ** 2)
    with pytest.raises(ConfigError, match="dt"):
        norm.to_world(outputs, obs)
    with pytest.raises(ConfigError, match="relative"):
        Normaliser.fit(data.train, relative=False, speed_norm=True)
    back = Normaliser.from_dict(norm.to_dict())
    assert back.speed_norm and back.speed_floor == SPEED_FLOOR
    assert "speed_norm" not in plain.to_dict()


@pytest.mark.slow
def test_the_cache_key_changes_with_speed_norm_and_stays_put_without_it(data, tmp_path):
    cache.clear_memory_cache()
    key = lambda name, **kw: create_predictor(  # noqa: E731
        name, tiny=True, overrides={"cache_dir": str(tmp_path), **kw}).fit(data.train, data.val).describe_fit()
    base = key("cnn-het")
    assert key("cnn-het", speed_norm=False)["cache_key"] == base["cache_key"]
    on = key("cnn-het", speed_norm=True)
    assert on["cache_key"] != base["cache_key"] and on["cache"] == "trained"
    both = key("cnn-het", speed_norm=True, cv_residual=True)
    assert both["cache_key"] not in (base["cache_key"], on["cache_key"])
    # the point, Laplace and ensemble families key it too
    assert key("lstm", speed_norm=True)["cache_key"] != key("lstm")["cache_key"]
    point = create_predictor("cnn", tiny=True, overrides={"speed_norm": True})
    assert point._training_params()["speed_norm"] is True
    assert "speed_norm" not in create_predictor("cnn", tiny=True)._training_params()


def test_speed_norm_without_relative_is_one_clear_error(data, tmp_path):
    p = create_predictor("cnn", tiny=True, overrides={"cache_dir": str(tmp_path), "speed_norm": True,
                                                      "relative": False})
    with pytest.raises(ConfigError, match="speed_norm needs relative"):
        p.fit(data.train, data.val)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cnn-het", "lstm-mc"])
def test_speed_normalised_networks_pass_the_conformance_suite(name, tmp_path):
    result = check_predictor(lambda: create_predictor(name, tiny=True, overrides={
        "speed_norm": True, "cache_dir": str(tmp_path)}))
    assert result.passed, result.format()
