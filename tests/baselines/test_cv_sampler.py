"""The sampled constant velocity (baselines.constant_velocity.CVSampler): fitted noise, samples, failures."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.constant_velocity import CVSampler
from toolkit.errors import DataError
from toolkit.windows import Windows

OBS, PRED, DT = 8, 12, 0.4


def turning_walkers(n: int, heading_std: float, log_speed_std: float = 0.0, seed: int = 0) -> Windows:
    """Walkers at constant velocity who turn by ``N(0, heading_std)`` (and change speed) after the last observation.

    Parameters
    ----------
    n : int
        Windows.
    heading_std : float
        Standard deviation of the turn, radians.
    log_speed_std : float
        Standard deviation of the log speed factor.
    """
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0.8, 1.6, n) * DT
    phi = rng.uniform(-np.pi, np.pi, n)
    start = rng.uniform(-5, 5, (n, 2))
    v = speed[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    obs = start[:, None] + v[:, None] * np.arange(OBS)[None, :, None]
    turn = phi + rng.normal(0.0, heading_std, n)
    factor = np.exp(rng.normal(0.0, log_speed_std, n))
    u = (factor * speed)[:, None] * np.stack([np.cos(turn), np.sin(turn)], axis=1)
    future = obs[:, -1][:, None] + u[:, None] * np.arange(1, PRED + 1)[None, :, None]
    return Windows(obs, future, np.array([f"w:{i}" for i in range(n)]), np.zeros(n), np.full(n, "w"), DT)


@pytest.mark.parametrize("degrees", [5.0, 25.0])
def test_fitted_heading_noise_recovers_the_known_one(degrees):
    """4000 walkers turning by N(0, sigma): the fitted sigma is within 5 % of the truth (its standard error is ~1 %)."""
    truth = np.radians(degrees)
    p = CVSampler().fit(turning_walkers(4000, truth))
    assert p.heading_std_ == pytest.approx(truth, rel=0.05)
    assert p.log_speed_std_ == 0.0
    assert p.describe_fit()["heading_std_deg"] == pytest.approx(degrees, rel=0.05)


def test_fitted_speed_noise_recovers_the_known_one():
    p = CVSampler(speed_noise=True).fit(turning_walkers(4000, np.radians(10), log_speed_std=0.3, seed=1))
    assert p.heading_std_ == pytest.approx(np.radians(10), rel=0.05)
    assert p.log_speed_std_ == pytest.approx(0.3, rel=0.05)


def test_samples_are_turned_copies_of_the_constant_velocity_path():
    """Every sample path is straight, starts at the last position and keeps the last speed (heading only)."""
    w = turning_walkers(50, np.radians(20), seed=2)
    p = CVSampler(n_samples=30).fit(w)
    f = p.predict(w.observed(), PRED, seed=3)
    assert f.samples.shape == (50, 30, PRED, 2) and f.sample_kind == "native"
    step = np.diff(np.concatenate([np.repeat(w.obs[:, None, -1:], 30, axis=1), f.samples], axis=2), axis=2)
    last = np.linalg.norm(w.obs[:, -1] - w.obs[:, -2], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(step, axis=-1), np.broadcast_to(last[:, None, None], (50, 30, PRED)))
    np.testing.assert_allclose(step, np.repeat(step[:, :, :1], PRED, axis=2), atol=1e-12)
    # the sampled turns have the fitted spread
    v = w.obs[:, -1] - w.obs[:, -2]
    d = step[:, :, 0]
    ang = np.arctan2(v[:, None, 0] * d[..., 1] - v[:, None, 1] * d[..., 0], np.einsum("ni,nsi->ns", v, d))
    assert np.sqrt(np.mean(ang**2)) == pytest.approx(p.heading_std_, rel=0.1)
    g = p.predict(w.observed(), PRED, seed=4)
    assert not np.allclose(f.samples, g.samples)


def test_standing_walkers_only_is_a_clear_error():
    w = turning_walkers(10, 0.1)
    still = Windows(np.zeros_like(w.obs), np.zeros_like(w.future), w.agent, w.start_frame, w.source, DT)
    with pytest.raises(DataError, match="no training window of a walker moving"):
        CVSampler().fit(still)


def test_futures_cut_short_are_fitted_on_their_last_step():
    """NaN-padded futures (the cvm windows) use the last step that exists."""
    w = turning_walkers(3000, np.radians(15), seed=5)
    fut = w.future.copy()
    fut[::2, 6:] = np.nan
    short = Windows(w.obs, fut, w.agent, w.start_frame, w.source, DT)
    assert CVSampler().fit(short).heading_std_ == pytest.approx(CVSampler().fit(w).heading_std_, rel=1e-9)
