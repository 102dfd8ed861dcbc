"""Constant-velocity extrapolation of the last observed velocity, and its sampled variant."""

from __future__ import annotations

import numpy as np

from toolkit.errors import ConfigError, DataError
from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor
from toolkit.windows import Windows


class ConstantVelocity(BasePredictor):
    """Constant velocity: extrapolates the mean velocity of the last ``n_velocity`` observed steps.

    Parameters
    ----------
    n_velocity : int
        Number of last backward differences averaged into the velocity
        (1: the last step only).
    """

    probabilistic = False
    stochastic = False
    cost = "light"

    def __init__(self, n_velocity: int = 1):
        self.n_velocity = n_velocity

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        xy = obs.obs
        k = int(min(max(self.n_velocity, 1), xy.shape[1] - 1))
        step = (xy[:, -1] - xy[:, -1 - k]) / k
        mean = xy[:, -1][:, None, :] + step[:, None, :] * np.arange(1, horizon + 1)[None, :, None]
        return Forecast(mean=mean)


def _heading_deviations(obs: np.ndarray, future: np.ndarray, min_step: float) -> tuple[np.ndarray, np.ndarray]:
    """Angle and log speed ratio of each window's future displacement to its last observed velocity.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
    future : ndarray, shape (n, pred_len, 2)
        Steps past a window's end may be NaN (futures cut short); the last
        finite step is used.
    min_step : float
        Windows whose last observed step or mean future step is shorter
        (metres) are left out: a walker standing still has no heading.

    Returns
    -------
    angle : ndarray, shape (m,)
        Signed angle (radians, in ``(-pi, pi]``) from the last observed
        velocity to the displacement from the last observed position to the
        last future position.
    log_speed : ndarray, shape (m,)
        Log of the future's mean speed over the last observed speed.
    """
    finite = np.isfinite(future).all(axis=-1)
    steps = finite.sum(axis=1)
    ok = steps > 0
    last = future[np.arange(len(future)), np.maximum(steps - 1, 0)]
    v = obs[:, -1] - obs[:, -2]
    d = last - obs[:, -1]
    speed = np.linalg.norm(v, axis=-1)
    mean_step = np.linalg.norm(d, axis=-1) / np.maximum(steps, 1)
    keep = ok & (speed >= min_step) & (mean_step >= min_step)
    v, d = v[keep], d[keep]
    angle = np.arctan2(v[:, 0] * d[:, 1] - v[:, 1] * d[:, 0], np.einsum("ij,ij->i", v, d))
    return angle, np.log(mean_step[keep] / speed[keep])


class CVSampler(BasePredictor):
    """Sampled constant velocity (Schöller et al. 2020, "OUR-S"): the last velocity turned by a random angle.

    Each sample path walks straight on at the last observed velocity
    rotated by an angle drawn from ``N(0, heading_std_)`` (and, with
    ``speed_noise``, scaled by ``exp(N(0, log_speed_std_))``). The scales
    are fitted on the training windows by maximum likelihood: for every
    training window whose walker moves (last observed step and mean future
    step at least ``min_speed * dt``), the signed angle between the last
    observed velocity and the displacement to the last future position, and
    the log ratio of the future's mean speed to the last observed speed;
    ``heading_std_ = sqrt(mean(angle**2))`` and ``log_speed_std_ =
    sqrt(mean(log_ratio**2))``, the maximum-likelihood scales of zero-mean
    normals (the reference implementation fixes 25 degrees by hand; on the
    ETH/UCY training files this rule gives about 27).

    Parameters
    ----------
    n_samples : int
        Sample paths per window (20: the best-of-20 protocol).
    speed_noise : bool
        Also perturb the speed (log-normal factor); default heading only.
    min_speed : float
        Walkers slower than this (m/s) do not enter the fit.
    """

    probabilistic = True
    stochastic = True
    cost = "light"

    def __init__(self, n_samples: int = 20, speed_noise: bool = False, min_speed: float = 0.2):
        self.n_samples = n_samples
        self.speed_noise = speed_noise
        self.min_speed = min_speed

    def _fit(self, train: Windows, val: Windows | None) -> None:
        if int(self.n_samples) < 2:
            raise ConfigError(f"{self.name}: n_samples must be at least 2, got {self.n_samples!r}")
        angle, log_speed = _heading_deviations(train.obs, train.future, float(self.min_speed) * train.dt)
        if angle.size == 0:
            raise DataError(
                f"{self.name}: no training window of a walker moving at {self.min_speed} m/s or more "
                "to fit the heading noise on"
            )
        self.heading_std_ = float(np.sqrt(np.mean(angle**2)))
        self.log_speed_std_ = float(np.sqrt(np.mean(log_speed**2))) if self.speed_noise else 0.0
        self.n_fit_windows_ = int(angle.size)

    def describe_fit(self) -> dict[str, float]:
        """The fitted scales: heading spread in degrees, log-speed spread, windows fitted on."""
        if not getattr(self, "fitted_", False):
            return {}
        return {"heading_std_deg": float(np.degrees(self.heading_std_)),
                "log_speed_std": float(self.log_speed_std_), "n_fit_windows": self.n_fit_windows_}

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        xy = obs.obs
        n, s = xy.shape[0], int(self.n_samples)
        rng = np.random.default_rng(seed)
        theta = rng.normal(0.0, self.heading_std_, size=(n, s))
        scale = np.exp(rng.normal(0.0, self.log_speed_std_, size=(n, s))) if self.speed_noise else 1.0
        v = xy[:, -1] - xy[:, -2]  # (n, 2)
        c, si = np.cos(theta), np.sin(theta)
        turned = np.stack([c * v[:, None, 0] - si * v[:, None, 1], si * v[:, None, 0] + c * v[:, None, 1]], axis=-1)
        turned = turned * np.asarray(scale)[..., None]  # (n, s, 2)
        steps = np.arange(1, horizon + 1, dtype=np.float64)
        samples = xy[:, -1][:, None, None, :] + turned[:, :, None, :] * steps[None, None, :, None]
        return Forecast.from_samples(samples)
