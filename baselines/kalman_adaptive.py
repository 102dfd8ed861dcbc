"""A constant-velocity Kalman filter whose process noise depends on the observed track.

``kalman-adaptive``
    The model of ``kalman-cv`` (state ``[x, y, vx, vy]``, white-noise
    acceleration, white position measurement noise), except that the
    acceleration noise of each window grows with its observed speed:

    ``accel_std(window) = accel_base + accel_per_speed * speed``

    with ``speed`` the mean over the observed steps of the backward-difference
    speed ``|z_t - z_{t-1}| / dt`` (m/s; it uses observed positions only).
    Fast walkers swerve and change pace by more in absolute terms than slow
    ones; a single ``accel_std`` is then too wide for the slow and too narrow
    for the fast. ``accel_base`` (m/s^2), ``accel_per_speed`` (1/s) and the
    measurement noise are learned on the training windows by maximising the
    likelihood of their futures under the forecast, as for ``kalman-cv``;
    ``accel_per_speed = 0`` is ``kalman-cv``'s model, so on training data the
    fit is never worse than it up to the optimiser.

Since the noise differs per window, so do the gains and covariances: the
filter runs batched in numpy with per-window covariances (filterpy's
equations, Joseph-form update; the tests check it against one filterpy
``KalmanFilter`` per window). The forecast carries the exact joint
covariance over the horizon, ``Cov(z_i, z_j) = H F^(i-j) P_j H^T + [i == j] R``
(see :mod:`baselines.kalman`).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from scipy.optimize import minimize

from baselines.kalman import (
    LEARN_BOUNDS_ACCEL,
    LEARN_BOUNDS_MEAS,
    MIN_ACCEL_STD,
    _check_init_vel_std,
    _check_positive,
    _cv_start,
    _forecast_from_states,
    _initial_covariance,
    _initial_states,
    _noise_fit,
    _predict_ahead,
    _subsample,
    cv_model,
)
from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.gaussian import neg_log_density_pd
from toolkit.predictors.base import BasePredictor
from toolkit.speed import observed_speed
from toolkit.windows import Windows

__all__ = ["KalmanAdaptive", "observed_speed", "adaptive_forecast"]

log = logging.getLogger(__name__)

#: Bounds of the learned speed coefficient (1/s; learning works on its logarithm).
LEARN_BOUNDS_PER_SPEED = (1e-5, 10.0)


def adaptive_forecast(
    obs: np.ndarray,
    horizon: int,
    dt: float,
    accel_std: np.ndarray,
    meas_std: float,
    init_vel_std: float = 10.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched constant-velocity Kalman forecast with a process noise per window.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
    horizon : int
    dt : float
    accel_std : ndarray, shape (n,)
        Acceleration noise standard deviation of each window (m/s^2), floored
        at :data:`~baselines.kalman.MIN_ACCEL_STD`.
    meas_std : float
    init_vel_std : float

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
    cov : ndarray, shape (n, horizon, 2, 2)
        Future measurement covariance (``R`` included).
    state_cov : ndarray, shape (n, horizon, 4, 4)
        Predicted state covariances (for the joint covariance).
    """
    obs = np.asarray(obs, dtype=np.float64)
    n, obs_len, _ = obs.shape
    accel = np.maximum(np.asarray(accel_std, dtype=np.float64), MIN_ACCEL_STD)
    if accel.shape != (n,):
        raise ValueError(f"accel_std must have shape (n,) = ({n},), got {accel.shape}")
    F, Q1, _, R = cv_model(dt, 1.0, meas_std)
    Q = accel[:, None, None] ** 2 * Q1
    x = _initial_states(obs)
    P = np.broadcast_to(_initial_covariance(meas_std, init_vel_std), (n, 4, 4)).copy()
    eye = np.eye(4)
    for t in range(1, obs_len):
        x = x @ F.T
        P = F @ P @ F.T + Q
        S = P[:, :2, :2] + R
        K = np.linalg.solve(S, P[:, :2, :]).transpose(0, 2, 1)  # P H^T S^-1, S symmetric
        x = x + np.einsum("nij,nj->ni", K, obs[:, t] - x[:, :2])
        IKH = eye - np.concatenate([K, np.zeros((n, 4, 2))], axis=2)  # I - K H
        P = IKH @ P @ IKH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)  # Joseph form, as filterpy
    mean, state_cov = _predict_ahead(x, P, F, Q, horizon)
    return mean, state_cov[..., :2, :2] + R, state_cov


class KalmanAdaptive(BasePredictor):
    """Constant-velocity Kalman filter with an acceleration noise per window from its observed speed.

    ``accel_std = accel_base + accel_per_speed * speed`` (see the module
    docstring). The values left ``None`` are learned by maximising the
    log-likelihood of the training futures under the forecast (the 2-D
    Gaussian log-density per future step, averaged) on a seeded subsample of
    at most ``max_fit_windows`` windows, with L-BFGS-B over their logarithms,
    starting from the ``kalman-cv`` fit.

    Parameters
    ----------
    accel_base : float, optional
        Acceleration noise at zero speed (m/s^2); ``None``: learned.
    accel_per_speed : float, optional
        Increase of the acceleration noise per m/s of observed speed (1/s); ``None``: learned.
    meas_std : float, optional
        Position measurement noise (m); ``None``: learned.
    init_vel_std : float
        Prior standard deviation of the initial velocity (m/s).
    max_fit_windows : int
    max_iter : int
        Iterations of the optimiser.
    seed : int
        Seed of the subsample.
    """

    probabilistic = True
    cost = "light"
    quick_params: dict[str, Any] = {"max_fit_windows": 2000}
    tiny_params: dict[str, Any] = {"max_fit_windows": 200, "max_iter": 10}

    def __init__(
        self,
        accel_base: float | None = None,
        accel_per_speed: float | None = None,
        meas_std: float | None = None,
        init_vel_std: float = 10.0,
        max_fit_windows: int = 5000,
        max_iter: int = 100,
        seed: int = 0,
    ):
        self.accel_base = accel_base
        self.accel_per_speed = accel_per_speed
        self.meas_std = meas_std
        self.init_vel_std = init_vel_std
        self.max_fit_windows = max_fit_windows
        self.max_iter = max_iter
        self.seed = seed

    def _accel(self, obs: np.ndarray, dt: float, base: float, per_speed: float) -> np.ndarray:
        return base + per_speed * observed_speed(obs, dt)

    def _fit(self, train: Windows, val: Windows | None) -> None:
        for what in ("accel_base", "accel_per_speed", "meas_std"):
            _check_positive(getattr(self, what), what, self.name)
        _check_init_vel_std(self.init_vel_std, self.name)
        if int(self.max_iter) < 1:
            raise ConfigError(f"{self.name}: max_iter must be >= 1, got {self.max_iter!r}")
        self.dt_ = float(train.dt)
        given = {"base": self.accel_base, "per_speed": self.accel_per_speed, "meas": self.meas_std}
        if all(v is not None for v in given.values()):
            self.accel_base_, self.accel_per_speed_, self.meas_std_ = (float(v) for v in given.values())
            self.noise_source_ = "given"
            self.fit_nll_ = None
            return
        idx = _subsample(len(train), int(self.max_fit_windows), int(self.seed))
        obs, future = train.obs[idx], train.future[idx]
        horizon = future.shape[1]
        speed = observed_speed(obs, self.dt_)
        cv = _cv_start(self, train, idx)
        mean_speed = max(float(speed.mean()), 1e-3)
        start = {
            "base": 0.5 * cv.accel_std_,
            "per_speed": 0.5 * cv.accel_std_ / mean_speed,  # the cv noise at the mean speed
            "meas": cv.meas_std_,
        }
        bounds = {"base": LEARN_BOUNDS_ACCEL, "per_speed": LEARN_BOUNDS_PER_SPEED, "meas": LEARN_BOUNDS_MEAS}
        free = [k for k in ("base", "per_speed", "meas") if given[k] is None]

        def unpack(theta: np.ndarray) -> dict[str, float]:
            values = {k: (float(v) if v is not None else 0.0) for k, v in given.items()}
            for name, v in zip(free, theta):
                values[name] = float(np.exp(v))
            return values

        def objective(theta: np.ndarray) -> float:
            v = unpack(theta)
            accel = v["base"] + v["per_speed"] * speed
            mean, cov, _ = adaptive_forecast(obs, horizon, self.dt_, accel, v["meas"], self.init_vel_std)
            return float(np.mean(neg_log_density_pd(future - mean, cov)))

        theta0 = np.log([np.clip(start[k], *bounds[k]) for k in free])
        result = minimize(objective, theta0, method="L-BFGS-B", bounds=[tuple(np.log(bounds[k])) for k in free],
                          options={"maxiter": int(self.max_iter)})
        best = unpack(result.x)
        self.accel_base_, self.accel_per_speed_, self.meas_std_ = best["base"], best["per_speed"], best["meas"]
        self.noise_source_ = "learned"
        self.fit_nll_ = float(result.fun)
        log.info(
            "%s: learned accel_std = %.4g + %.4g * speed, meas_std=%.4g m (NLL %.4f on %d windows)",
            self.name, self.accel_base_, self.accel_per_speed_, self.meas_std_, self.fit_nll_, len(idx),
        )

    def describe_fit(self) -> dict[str, Any]:
        """Fitted noise: ``accel_base``, ``accel_per_speed``, ``meas_std``, whether learned, training NLL."""
        if not getattr(self, "fitted_", False):
            return {}
        return {
            "accel_base": float(self.accel_base_),
            "accel_per_speed": float(self.accel_per_speed_),
            "meas_std": float(self.meas_std_),
            **_noise_fit(self),
        }

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        dt = float(obs.dt)
        accel = self._accel(obs.obs, dt, float(self.accel_base_), float(self.accel_per_speed_))
        mean, cov, states = adaptive_forecast(obs.obs, horizon, dt, accel, float(self.meas_std_),
                                              float(self.init_vel_std))
        return _forecast_from_states(mean, cov, states, dt, float(self.meas_std_))
