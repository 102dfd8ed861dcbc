"""Kalman-filter forecasters on a constant-velocity state (filterpy).

Two predictors are registered:

``kalman-cv``
    One :class:`filterpy.kalman.KalmanFilter` with state ``[x, y, vx, vy]``,
    the discrete white-noise-acceleration process noise and white position
    measurement noise. The observed positions are filtered, then the state is
    predicted ``horizon`` steps without updates.
``kalman-imm``
    An interacting-multiple-model filter (:class:`filterpy.kalman.IMMEstimator`)
    mixing a quiet and a manoeuvring constant-velocity model on the shared
    state; the forecast per step is the moment-matched Gaussian of the mixture.

Both forecast a *future measurement*: the covariance of each step is the
position block of the predicted state covariance plus the measurement noise
``R``, since the recorded future positions are themselves noisy.

Joint covariance over the horizon
---------------------------------
The predicted states are correlated across steps: with ``s_k`` the state
``k`` steps ahead (no updates), ``s_i = F^(i-j) s_j + sum_{l=j+1..i} F^(i-l) w_l``
with process noise ``w_l`` independent of ``s_j``, so
``Cov(s_i, s_j) = F^(i-j) P_j`` for ``i >= j``, ``P_j`` the predicted
covariance ``j`` steps ahead. The future measurements ``z_k = H s_k + v_k``
then have ``Cov(z_i, z_j) = H F^(i-j) P_j H^T + [i == j] R`` (the
measurement noise is white, so ``R`` enters the diagonal blocks only). Both
predictors return this joint covariance (``Forecast.joint_cov``, step-major)
alongside the per-step covariances, which are its diagonal blocks and are
exactly those of the per-step recursion. ``kalman-imm`` has no closed-form
joint (the mixture over mode sequences grows with the horizon); see
:func:`imm_joint_covariance` for the moment-matched approximation it uses.

Initial state
-------------
Every window starts from the exact posterior of a flat prior on position
after the first measurement, ``x0 = z0`` with covariance ``R``, and a wide
zero-mean prior on velocity (standard deviation ``init_vel_std``, 10 m/s by
default, far wider than any walker): the forecast then depends on the data,
not on a hand-set initial velocity.

Speed
-----
With fixed ``F, H, Q, R`` and a fixed initial covariance, the covariances and
gains of a Kalman filter do not depend on the measurements, so they are the
same for every window. ``kalman-cv`` therefore runs filterpy's
``KalmanFilter`` once per ``(obs_len, dt, noise)`` to record the gain
sequence and the forecast covariances, and applies the (linear) mean
recursion to all windows at once with numpy. The IMM's mode probabilities
depend on the data, so ``kalman-imm`` runs a batched numpy IMM with exactly
filterpy's equations (validated against ``IMMEstimator`` in the tests); both
predictors offer ``backend="filterpy"``, a per-window loop over filterpy
objects, as a slow reference path.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache
from typing import Any

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import IMMEstimator, KalmanFilter
from scipy.optimize import minimize

from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.gaussian import (
    block_diagonal_joint,
    clean_covariance,
    det_and_inverse_2x2,
    joint_step_blocks,
    neg_log_density_pd,
    symmetric_power,
    symmetrise,
)
from toolkit.predictors.base import BasePredictor
from toolkit.windows import Windows

__all__ = [
    "KalmanCV",
    "KalmanIMM",
    "cv_model",
    "cv_forecast",
    "cv_forecast_filterpy",
    "imm_forecast",
    "imm_forecast_filterpy",
    "cv_joint_covariance",
    "joint_from_state_covariances",
    "imm_joint_covariance",
]

log = logging.getLogger(__name__)

#: Smallest standard deviations used inside the filter (m/s^2 and m), so that
#: noise-free inputs never make an innovation covariance singular.
MIN_ACCEL_STD = 1e-6
MIN_MEAS_STD = 1e-5
#: Bounds of the learned standard deviations (noise learning works on their logarithms).
LEARN_BOUNDS_ACCEL = (1e-4, 30.0)
LEARN_BOUNDS_MEAS = (1e-4, 10.0)
_BACKENDS = ("batched", "filterpy")


# ------------------------------------------------------------------ helpers
def _check_backend(backend: str, who: str) -> str:
    if backend not in _BACKENDS:
        raise ConfigError(f"{who}: backend must be one of {', '.join(_BACKENDS)}, got {backend!r}")
    return backend


def _check_positive(value: float | None, what: str, who: str) -> None:
    if value is not None and not (float(value) >= 0.0 and math.isfinite(float(value))):
        raise ConfigError(f"{who}: {what} must be a finite number >= 0, got {value!r}")


def _check_init_vel_std(value: float, who: str) -> None:
    if not (value > 0):
        raise ConfigError(f"{who}: init_vel_std must be positive, got {value!r}")


def _subsample(n: int, size: int, seed: int) -> np.ndarray:
    """Sorted indices of a seeded subsample of ``min(n, size)`` of ``range(n)``."""
    if n <= size:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=size, replace=False))


# --------------------------------------------------------------- the model
def cv_model(dt: float, accel_std: float, meas_std: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Matrices of the constant-velocity model with state ``[x, y, vx, vy]``.

    The process noise is the discrete white-noise-acceleration model of
    :func:`toolkit.data.synthetic.synthetic_recording`: per axis
    ``accel_std**2 * [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]``
    (filterpy's ``Q_discrete_white_noise``).

    Parameters
    ----------
    dt : float
        Seconds per step.
    accel_std : float
        Acceleration noise standard deviation (m/s^2), floored at :data:`MIN_ACCEL_STD`.
    meas_std : float
        Position measurement noise standard deviation (m), floored at :data:`MIN_MEAS_STD`.

    Returns
    -------
    F : ndarray, shape (4, 4)
    Q : ndarray, shape (4, 4)
    H : ndarray, shape (2, 4)
    R : ndarray, shape (2, 2)
    """
    accel_std = max(float(accel_std), MIN_ACCEL_STD)
    meas_std = max(float(meas_std), MIN_MEAS_STD)
    eye = np.eye(2)
    F = np.block([[eye, dt * eye], [np.zeros((2, 2)), eye]])
    Q = Q_discrete_white_noise(dim=2, dt=dt, var=accel_std**2, block_size=2, order_by_dim=False)
    H = np.hstack([eye, np.zeros((2, 2))])
    R = meas_std**2 * eye
    return F, Q, H, R


def _initial_covariance(meas_std: float, init_vel_std: float) -> np.ndarray:
    """Covariance ``(4, 4)`` of the state after the first measurement (flat position prior)."""
    meas_var = max(float(meas_std), MIN_MEAS_STD) ** 2
    vel_var = float(init_vel_std) ** 2
    return np.diag([meas_var, meas_var, vel_var, vel_var])


def _initial_states(obs: np.ndarray) -> np.ndarray:
    """States ``(n, 4)`` after the first measurement: position ``z0``, velocity 0."""
    x0 = np.zeros((obs.shape[0], 4))
    x0[:, :2] = obs[:, 0]
    return x0


def _predict_ahead(
    x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """The filters' predictions ``1 .. horizon`` steps ahead, without updates.

    Parameters
    ----------
    x : ndarray, shape (n, 4)
        States after the last observed step.
    P : ndarray, shape (n, 4, 4)
        Their covariances.
    F : ndarray, shape (4, 4)
    Q : ndarray, shape (4, 4) or (n, 4, 4)
        Process noise, shared or per window.
    horizon : int

    Returns
    -------
    positions : ndarray, shape (n, horizon, 2)
        Predicted positions.
    state_cov : ndarray, shape (n, horizon, 4, 4)
        Predicted state covariances.
    """
    n = x.shape[0]
    positions = np.empty((n, horizon, 2))
    state_cov = np.empty((n, horizon, 4, 4))
    for k in range(horizon):
        x = x @ F.T
        P = F @ P @ F.T + Q
        positions[:, k] = x[:, :2]
        state_cov[:, k] = P
    return positions, state_cov


def _make_kf(dt: float, accel_std: float, meas_std: float, init_vel_std: float, z0: np.ndarray) -> KalmanFilter:
    F, Q, H, R = cv_model(dt, accel_std, meas_std)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
    kf.x = np.array([z0[0], z0[1], 0.0, 0.0])
    kf.P = _initial_covariance(meas_std, init_vel_std)
    return kf


@lru_cache(maxsize=256)
def _gain_sequence(
    obs_len: int, horizon: int, dt: float, accel_std: float, meas_std: float, init_vel_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """Kalman gains of the observed steps and forecast covariances, from one filterpy run.

    The covariance recursion does not depend on the measurements, so one
    ``KalmanFilter`` fed with zeros yields the gains of every window.

    Returns
    -------
    gains : ndarray, shape (obs_len - 1, 4, 2)
        Gain of the update at observed steps ``1 .. obs_len - 1``.
    forecast_cov : ndarray, shape (horizon, 2, 2)
        Covariance of the future measurement ``k = 1 .. horizon`` steps ahead.
    state_cov : ndarray, shape (horizon, 4, 4)
        Predicted state covariance ``k = 1 .. horizon`` steps ahead.
    """
    kf = _make_kf(dt, accel_std, meas_std, init_vel_std, np.zeros(2))
    gains = np.empty((obs_len - 1, 4, 2))
    zero = np.zeros(2)
    for t in range(obs_len - 1):
        kf.predict()
        kf.update(zero)
        gains[t] = kf.K
    cov = np.empty((horizon, 2, 2))
    state_cov = np.empty((horizon, 4, 4))
    for k in range(horizon):
        kf.predict()
        cov[k] = kf.P[:2, :2] + kf.R
        state_cov[k] = kf.P
    for a in (gains, cov, state_cov):
        a.setflags(write=False)
    return gains, cov, state_cov


def joint_from_state_covariances(
    state_cov: np.ndarray, F: np.ndarray, R: np.ndarray, step_cov: np.ndarray | None = None
) -> np.ndarray:
    """Joint covariance of the future measurements from the predicted state covariances.

    ``Cov(z_i, z_j) = H F^(i-j) P_j H^T + [i == j] R`` for ``i >= j`` (see the
    module docstring), with ``H`` selecting the position.

    Parameters
    ----------
    state_cov : ndarray, shape (..., horizon, 4, 4)
        Predicted state covariances ``P_1 .. P_horizon``.
    F : ndarray, shape (4, 4)
    R : ndarray, shape (2, 2)
    step_cov : ndarray, shape (..., horizon, 2, 2), optional
        Diagonal blocks to use instead of ``P_k[:2, :2] + R`` (the same numbers
        from the per-step recursion, e.g. after cleaning), so that the joint's
        blocks equal the per-step covariances exactly.

    Returns
    -------
    ndarray, shape (..., 2 horizon, 2 horizon)
        Step-major ``[x_1, y_1, x_2, y_2, ...]``, symmetric.
    """
    state_cov = np.asarray(state_cov, dtype=np.float64)
    lead, horizon = state_cov.shape[:-3], state_cov.shape[-3]
    joint = np.zeros(lead + (horizon, 2, horizon, 2))
    for j in range(horizon):
        cross = state_cov[..., j, :, :]
        joint[..., j, :, j, :] = cross[..., :2, :2] + R
        for i in range(j + 1, horizon):
            cross = F @ cross  # Cov(s_i, s_j) = F^(i-j) P_j
            joint[..., i, :, j, :] = cross[..., :2, :2]
            joint[..., j, :, i, :] = np.swapaxes(cross[..., :2, :2], -1, -2)
    if step_cov is not None:
        steps = np.arange(horizon)
        joint[..., steps, :, steps, :] = np.moveaxis(np.asarray(step_cov, dtype=np.float64), -3, 0)
    joint = joint.reshape(lead + (2 * horizon, 2 * horizon))
    return symmetrise(joint)


def _forecast_from_states(
    mean: np.ndarray, cov: np.ndarray, state_cov: np.ndarray, dt: float, meas_std: float
) -> Forecast:
    """The forecast of filters run per window: cleaned step covariances and the exact joint of their states.

    Parameters
    ----------
    mean : ndarray, shape (n, horizon, 2)
    cov : ndarray, shape (n, horizon, 2, 2)
        Future measurement covariances, not yet cleaned.
    state_cov : ndarray, shape (n, horizon, 4, 4)
        Predicted state covariances.
    dt, meas_std : float
        See :func:`cv_model`.
    """
    cov = clean_covariance(cov)
    F, _, _, R = cv_model(dt, 1.0, meas_std)
    return Forecast(mean=mean, cov=cov, joint_cov=joint_from_state_covariances(state_cov, F, R, cov))


def cv_joint_covariance(
    obs_len: int, horizon: int, dt: float, accel_std: float, meas_std: float, init_vel_std: float = 10.0
) -> np.ndarray:
    """Joint covariance of the constant-velocity Kalman forecast, the same for every window.

    Its diagonal blocks are ``clean_covariance`` of the per-step covariances
    of :func:`cv_forecast`, exactly.

    Returns
    -------
    ndarray, shape (2 horizon, 2 horizon)
        Step-major (see :class:`toolkit.forecast.Forecast`).
    """
    F, _, _, R = cv_model(dt, accel_std, meas_std)
    _, cov, state_cov = _gain_sequence(
        int(obs_len), int(horizon), float(dt), float(accel_std), float(meas_std), float(init_vel_std)
    )
    return joint_from_state_covariances(state_cov, F, R, clean_covariance(np.array(cov)))


def cv_forecast(
    obs: np.ndarray, horizon: int, dt: float, accel_std: float, meas_std: float, init_vel_std: float = 10.0
) -> tuple[np.ndarray, np.ndarray]:
    """Batched constant-velocity Kalman forecast of many windows.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
        Observed positions (m).
    horizon : int
    dt, accel_std, meas_std, init_vel_std : float
        See :func:`cv_model`; ``init_vel_std`` is the prior velocity standard deviation (m/s).

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
    cov : ndarray, shape (horizon, 2, 2)
        The same for every window (future measurement, ``R`` included).
    """
    obs = np.asarray(obs, dtype=np.float64)
    n, obs_len, _ = obs.shape
    F, _, _, _ = cv_model(dt, accel_std, meas_std)
    gains, cov, _ = _gain_sequence(
        int(obs_len), int(horizon), float(dt), float(accel_std), float(meas_std), float(init_vel_std)
    )
    x = _initial_states(obs)
    for t in range(1, obs_len):
        x = x @ F.T
        x = x + (obs[:, t] - x[:, :2]) @ gains[t - 1].T
    mean = np.empty((n, horizon, 2))
    for k in range(horizon):
        x = x @ F.T
        mean[:, k] = x[:, :2]
    return mean, np.array(cov)


def cv_forecast_filterpy(
    obs: np.ndarray,
    horizon: int,
    dt: float,
    accel_std: float,
    meas_std: float,
    init_vel_std: float = 10.0,
    *,
    state_cov: bool = False,
) -> tuple[np.ndarray, ...]:
    """Reference path of :func:`cv_forecast`: one filterpy ``KalmanFilter`` per window.

    Parameters
    ----------
    state_cov : bool
        Also return the predicted state covariances (for the joint covariance).

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
    cov : ndarray, shape (n, horizon, 2, 2)
    state_cov : ndarray, shape (n, horizon, 4, 4)
        Only with ``state_cov=True``.
    """
    obs = np.asarray(obs, dtype=np.float64)
    n, obs_len, _ = obs.shape
    mean = np.empty((n, horizon, 2))
    cov = np.empty((n, horizon, 2, 2))
    states = np.empty((n, horizon, 4, 4))
    for i in range(n):
        kf = _make_kf(dt, accel_std, meas_std, init_vel_std, obs[i, 0])
        for t in range(1, obs_len):
            kf.predict()
            kf.update(obs[i, t])
        for k in range(horizon):
            kf.predict()
            mean[i, k] = kf.x[:2]
            cov[i, k] = kf.P[:2, :2] + kf.R
            states[i, k] = kf.P
    return (mean, cov, states) if state_cov else (mean, cov)


# --------------------------------------------------------------------- IMM
def _transition_matrix(switch_prob: float, n_modes: int) -> np.ndarray:
    """Mode transition matrix: stay with ``1 - switch_prob``, else move to another mode uniformly."""
    p = float(switch_prob)
    M = np.full((n_modes, n_modes), p / (n_modes - 1))
    np.fill_diagonal(M, 1.0 - p)
    return M


def _mixing(mu: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted mode probabilities ``cbar`` ``(n, r)`` and mixing weights ``omega`` ``(n, r, r)``.

    ``omega[:, i, j] = M[i, j] mu[:, i] / cbar[:, j]`` as in filterpy.
    """
    cbar = mu @ M
    omega = M[None] * mu[:, :, None] / cbar[:, None, :]
    return cbar, omega


def _mix_predict(x: np.ndarray, P: np.ndarray, omega: np.ndarray, F: np.ndarray, Qs: np.ndarray):
    """IMM mixing followed by each model's prediction; ``x`` ``(n, r, 4)``, ``P`` ``(n, r, 4, 4)``."""
    n, r = omega.shape[:2]
    weights = np.swapaxes(omega, 1, 2)  # (n, j, i)
    xm = weights @ x
    d = x[:, :, None, :] - xm[:, None, :, :]  # (n, i, j, 4)
    wd = d * np.sqrt(omega)[..., None]
    Pm = (weights @ P.reshape(n, r, 16)).reshape(n, r, 4, 4) + np.einsum("nijk,nijl->njkl", wd, wd)
    x = xm @ F.T
    P = F @ Pm @ F.T + Qs[None]
    return x, P


def _combine(x: np.ndarray, P: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched mixture ``(n, 4)``, ``(n, 4, 4)`` of the models' estimates."""
    xc = np.einsum("nj,njk->nk", mu, x)
    d = x - xc[:, None]
    Pc = np.einsum("nj,njkl->nkl", mu, P) + np.einsum("nj,njk,njl->nkl", mu, d, d)
    return xc, Pc


def imm_forecast(
    obs: np.ndarray,
    horizon: int,
    dt: float,
    accel_stds: tuple[float, ...],
    meas_std: float,
    switch_prob: float,
    init_vel_std: float = 10.0,
    *,
    modes: bool = False,
) -> tuple[np.ndarray, ...]:
    """Batched IMM forecast of many windows, with the equations of filterpy's ``IMMEstimator``.

    Filtering: per observed step, mixing then each model's ``predict``, then
    each model's ``update`` (the
    standard covariance update ``P - K S K^T``, equal to filterpy's Joseph form
    in exact arithmetic) and the mode probabilities
    ``mu = cbar * likelihood`` normalised (computed in the log domain).
    Forecast: per future step, mixing and prediction as above, the mode
    probabilities propagated through the transition matrix
    (``mu <- mu @ M``), and the moment-matched mixture of the models.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
    horizon : int
    dt : float
    accel_stds : tuple of float, length r >= 2
        Acceleration noise standard deviation of each model (m/s^2).
    meas_std : float
        Shared position measurement noise standard deviation (m).
    switch_prob : float
        Probability of leaving the current mode per step.
    init_vel_std : float
    modes : bool
        Also return each model's state after the last observed step.

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
    cov : ndarray, shape (n, horizon, 2, 2)
        Future measurement covariance (``R`` included), not yet cleaned.
    mode_probs : ndarray, shape (n, r)
        Mode probabilities after the last observed step.
    mode_states : tuple of ndarray
        Only with ``modes=True``: the models' states ``(n, r, 4)`` and
        covariances ``(n, r, 4, 4)`` after the last observed step.
    """
    obs = np.asarray(obs, dtype=np.float64)
    n, obs_len, _ = obs.shape
    r = len(accel_stds)
    F, _, H, R = cv_model(dt, accel_stds[0], meas_std)
    Qs = np.stack([cv_model(dt, a, meas_std)[1] for a in accel_stds])
    M = _transition_matrix(switch_prob, r)
    x = np.repeat(_initial_states(obs)[:, None], r, axis=1)
    P = np.broadcast_to(_initial_covariance(meas_std, init_vel_std), (n, r, 4, 4)).copy()
    log_mu = np.full((n, r), -math.log(r))
    mu = np.exp(log_mu)
    cbar, omega = _mixing(mu, M)
    for t in range(1, obs_len):
        x, P = _mix_predict(x, P, omega, F, Qs)
        y = obs[:, t][:, None, :] - x[..., :2]
        S = P[..., :2, :2] + R
        S = symmetrise(S)
        det, SI = det_and_inverse_2x2(S)
        K = P[..., :, :2] @ SI
        x = x + np.einsum("nrij,nrj->nri", K, y)
        # P - K S K^T: filterpy's Joseph form in exact arithmetic, at a quarter of the cost
        P = P - P[..., :, :2] @ np.swapaxes(K, -1, -2)
        P = symmetrise(P)
        loglik = -math.log(2 * math.pi) - 0.5 * np.log(det) - 0.5 * np.einsum("nri,nrij,nrj->nr", y, SI, y)
        log_mu = np.log(cbar) + loglik
        log_mu -= log_mu.max(axis=1, keepdims=True)
        mu = np.exp(log_mu)
        mu /= mu.sum(axis=1, keepdims=True)
        cbar, omega = _mixing(mu, M)
    mode_probs = mu.copy()
    mode_states = (x.copy(), P.copy())
    mean = np.empty((n, horizon, 2))
    cov = np.empty((n, horizon, 2, 2))
    for k in range(horizon):
        x, P = _mix_predict(x, P, omega, F, Qs)
        mu = cbar
        cbar, omega = _mixing(mu, M)
        xc, Pc = _combine(x, P, mu)
        mean[:, k] = xc[:, :2]
        cov[:, k] = Pc[:, :2, :2] + R
    if modes:
        return mean, cov, mode_probs, mode_states
    return mean, cov, mode_probs


def imm_forecast_filterpy(
    obs: np.ndarray,
    horizon: int,
    dt: float,
    accel_stds: tuple[float, ...],
    meas_std: float,
    switch_prob: float,
    init_vel_std: float = 10.0,
    *,
    modes: bool = False,
) -> tuple[np.ndarray, ...]:
    """Reference path of :func:`imm_forecast`: one filterpy ``IMMEstimator`` per window.

    After each forecast ``predict`` the estimator's mode probabilities are set
    to the predicted ones (``cbar``), its mixing weights recomputed and its
    mixed estimate formed with them, since no measurement updates them.

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
    cov : ndarray, shape (n, horizon, 2, 2)
    mode_probs : ndarray, shape (n, r)
    mode_states : tuple of ndarray
        Only with ``modes=True``, as in :func:`imm_forecast`.
    """
    obs = np.asarray(obs, dtype=np.float64)
    n, obs_len, _ = obs.shape
    r = len(accel_stds)
    M = _transition_matrix(switch_prob, r)
    mean = np.empty((n, horizon, 2))
    cov = np.empty((n, horizon, 2, 2))
    mode_probs = np.empty((n, r))
    mode_x = np.empty((n, r, 4))
    mode_P = np.empty((n, r, 4, 4))
    for i in range(n):
        filters = [_make_kf(dt, a, meas_std, init_vel_std, obs[i, 0]) for a in accel_stds]
        imm = IMMEstimator(filters, np.full(r, 1.0 / r), M)
        for t in range(1, obs_len):
            imm.predict()
            imm.update(obs[i, t])
        mode_probs[i] = imm.mu
        for j, f in enumerate(filters):
            mode_x[i, j], mode_P[i, j] = f.x, f.P
        R = filters[0].R
        for k in range(horizon):
            imm.predict()
            imm.mu = imm.cbar.copy()
            imm._compute_mixing_probabilities()
            imm._compute_state_estimate()
            mean[i, k] = imm.x[:2]
            cov[i, k] = imm.P[:2, :2] + R
    if modes:
        return mean, cov, mode_probs, (mode_x, mode_P)
    return mean, cov, mode_probs


def imm_joint_covariance(
    mode_x: np.ndarray,
    mode_P: np.ndarray,
    mode_probs: np.ndarray,
    dt: float,
    accel_stds: tuple[float, ...],
    meas_std: float,
    step_cov: np.ndarray,
) -> np.ndarray:
    """Joint covariance of an IMM forecast over the horizon (moment-matched over modes).

    The exact forecast distribution of an IMM is a mixture over every
    sequence of modes, which grows as ``r ** horizon``; its per-step
    covariances (``step_cov``) come from the IMM's step-by-step mixing. The
    cross-step structure is taken from the mixture over the ``r`` models, each
    held over the whole horizon:

    1. per model ``j``, from its state ``(x_j, P_j)`` after the last observed
       step, the exact joint ``J_j`` of its future measurements (see
       :func:`joint_from_state_covariances`) and its mean path ``m_j``;
    2. the moment-matched mixture with the mode probabilities ``mu_j``:
       ``J = sum_j mu_j (J_j + (m_j - m)(m_j - m)^T)``, ``m = sum_j mu_j m_j``;
    3. each step's 2x2 block mapped onto the IMM's per-step covariance
       ``S_k`` by the congruence ``B = blockdiag(S_k^(1/2) M_k^(-1/2))``
       (``M_k`` the diagonal blocks of ``J``): ``B J B^T`` has the
       correlations between steps of the mixture and diagonal blocks exactly
       ``S_k``, and is positive semi-definite.

    Parameters
    ----------
    mode_x : ndarray, shape (n, r, 4)
    mode_P : ndarray, shape (n, r, 4, 4)
    mode_probs : ndarray, shape (n, r)
    dt : float
    accel_stds : tuple of float, length r
    meas_std : float
    step_cov : ndarray, shape (n, horizon, 2, 2)
        The IMM's per-step covariances (cleaned), kept exactly.

    Returns
    -------
    ndarray, shape (n, 2 horizon, 2 horizon)
        Step-major.
    """
    n, r = mode_probs.shape
    horizon = step_cov.shape[1]
    mix = np.zeros((n, 2 * horizon, 2 * horizon))
    paths = np.empty((n, r, 2 * horizon))
    for j in range(r):
        F, Q, _, R = cv_model(dt, accel_stds[j], meas_std)
        positions, states = _predict_ahead(mode_x[:, j], mode_P[:, j], F, Q, horizon)
        paths[:, j] = positions.reshape(n, 2 * horizon)
        mix += mode_probs[:, j, None, None] * joint_from_state_covariances(states, F, R)
    centre = np.einsum("nj,nji->ni", mode_probs, paths)
    spread = paths - centre[:, None]
    mix += np.einsum("nj,nji,njk->nik", mode_probs, spread, spread)
    B = symmetric_power(step_cov, 0.5) @ symmetric_power(joint_step_blocks(mix), -0.5)  # (n, horizon, 2, 2)
    full = block_diagonal_joint(B)
    joint = full @ mix @ np.swapaxes(full, -1, -2)
    joint = symmetrise(joint)
    joint = joint.reshape(n, horizon, 2, horizon, 2)
    steps = np.arange(horizon)
    joint[:, steps, :, steps, :] = np.swapaxes(step_cov, 0, 1)
    return joint.reshape(n, 2 * horizon, 2 * horizon)


# -------------------------------------------------------------- predictors
def _cv_start(learner: BasePredictor, train: Windows, idx: np.ndarray) -> KalmanCV:
    """The ``kalman-cv`` fit (cheap, batched) on the subsample ``idx`` that a richer filter's noise learning
    starts from.

    ``learner`` gives its ``meas_std`` (learned when ``None``), ``init_vel_std``, ``max_fit_windows`` and ``seed``.
    """
    cv = KalmanCV(meas_std=learner.meas_std, init_vel_std=learner.init_vel_std,
                  max_fit_windows=int(learner.max_fit_windows), seed=int(learner.seed))
    cv.name = f"{learner.name}/cv-start"
    cv.fit(train.subset(idx))
    return cv


def _noise_fit(learner: BasePredictor) -> dict[str, Any]:
    """Where a fitted filter's noise came from (``given`` or ``learned``) and its training NLL when learned."""
    return {"noise": str(learner.noise_source_),
            "fit_nll": None if learner.fit_nll_ is None else float(learner.fit_nll_)}


class KalmanCV(BasePredictor):
    """Constant-velocity Kalman filter forecasting a Gaussian per future step.

    Noise learning: when ``accel_std`` or ``meas_std`` is ``None``, the
    missing ones are fitted by maximising the log-likelihood of the training
    futures under the forecast (the mean over windows and steps of the 2-D
    Gaussian log-density of each future position, the quantity the
    leaderboard's NLL scores), on a seeded subsample of at most
    ``max_fit_windows`` training windows, with L-BFGS-B over the logarithms
    of the standard deviations and the batched filter. When the forecast
    model is the generator's (as for :func:`toolkit.data.synthetic.synthetic_recording`)
    each per-step term is a correctly specified Gaussian, so the estimate is
    consistent.

    Parameters
    ----------
    accel_std : float, optional
        Acceleration noise standard deviation (m/s^2); ``None``: learned.
    meas_std : float, optional
        Position measurement noise standard deviation (m); ``None``: learned.
    init_vel_std : float
        Prior standard deviation of the initial velocity (m/s).
    max_fit_windows : int
        Training windows used by noise learning.
    seed : int
        Seed of the subsample.
    backend : {"batched", "filterpy"}
        ``"batched"``: one filterpy run for the gains, numpy for all windows;
        ``"filterpy"``: one filterpy ``KalmanFilter`` per window (slow reference).
    """

    probabilistic = True
    cost = "light"
    quick_params: dict[str, Any] = {"max_fit_windows": 2000}
    tiny_params: dict[str, Any] = {"max_fit_windows": 300}

    def __init__(
        self,
        accel_std: float | None = None,
        meas_std: float | None = None,
        init_vel_std: float = 10.0,
        max_fit_windows: int = 5000,
        seed: int = 0,
        backend: str = "batched",
    ):
        self.accel_std = accel_std
        self.meas_std = meas_std
        self.init_vel_std = init_vel_std
        self.max_fit_windows = max_fit_windows
        self.seed = seed
        self.backend = backend

    # ------------------------------------------------------------ fitting
    def _fit(self, train: Windows, val: Windows | None) -> None:
        _check_backend(self.backend, self.name)
        _check_positive(self.accel_std, "accel_std", self.name)
        _check_positive(self.meas_std, "meas_std", self.name)
        _check_init_vel_std(self.init_vel_std, self.name)
        self.dt_ = float(train.dt)
        if self.accel_std is not None and self.meas_std is not None:
            self.accel_std_, self.meas_std_ = float(self.accel_std), float(self.meas_std)
            self.noise_source_ = "given"
            self.fit_nll_ = None
            return
        idx = _subsample(len(train), int(self.max_fit_windows), int(self.seed))
        obs, future = train.obs[idx], train.future[idx]
        horizon = future.shape[1]
        fixed = {"accel": self.accel_std, "meas": self.meas_std}
        free = [k for k in ("accel", "meas") if fixed[k] is None]
        bounds = {"accel": LEARN_BOUNDS_ACCEL, "meas": LEARN_BOUNDS_MEAS}
        start = {"accel": 0.5, "meas": 0.05}

        def unpack(theta: np.ndarray) -> tuple[float, float]:
            values = dict(fixed)
            for name, v in zip(free, theta):
                values[name] = float(np.exp(v))
            return values["accel"], values["meas"]

        def objective(theta: np.ndarray) -> float:
            accel, meas = unpack(theta)
            mean, cov = cv_forecast(obs, horizon, self.dt_, accel, meas, self.init_vel_std)
            return float(np.mean(neg_log_density_pd(future - mean, cov)))

        theta0 = np.log([start[k] for k in free])
        log_bounds = [tuple(np.log(bounds[k])) for k in free]
        result = minimize(objective, theta0, method="L-BFGS-B", bounds=log_bounds)
        self.accel_std_, self.meas_std_ = unpack(result.x)
        self.noise_source_ = "learned"
        self.fit_nll_ = float(result.fun)
        log.info(
            "%s: learned accel_std=%.4g m/s^2, meas_std=%.4g m (NLL %.4f on %d windows)",
            self.name, self.accel_std_, self.meas_std_, self.fit_nll_, len(idx),
        )

    def describe_fit(self) -> dict[str, Any]:
        """Fitted noise: ``accel_std`` (m/s^2), ``meas_std`` (m), whether learned, training NLL."""
        if not getattr(self, "fitted_", False):
            return {}
        return {
            "accel_std": float(self.accel_std_),
            "meas_std": float(self.meas_std_),
            **_noise_fit(self),
        }

    # --------------------------------------------------------- prediction
    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        _check_backend(self.backend, self.name)
        args = (obs.obs, horizon, float(obs.dt), float(self.accel_std_), float(self.meas_std_),
                float(self.init_vel_std))
        if self.backend == "filterpy":
            mean, cov, states = cv_forecast_filterpy(*args, state_cov=True)
            return _forecast_from_states(mean, cov, states, float(obs.dt), float(self.meas_std_))
        mean, cov = cv_forecast(*args)
        cov = np.broadcast_to(clean_covariance(cov), (len(obs),) + cov.shape).copy()
        joint = cv_joint_covariance(obs.obs_len, *args[1:])
        return Forecast(mean=mean, cov=cov, joint_cov=np.broadcast_to(joint, (len(obs),) + joint.shape).copy())


class KalmanIMM(BasePredictor):
    """Interacting multiple models: two constant-velocity filters with different process noise.

    Both models share the state ``[x, y, vx, vy]`` and the measurement noise;
    the quiet one has acceleration noise ``accel_std_quiet``, the manoeuvring
    one ``accel_std_manoeuvre >= accel_std_quiet``. The mode switches with
    probability ``switch_prob`` per step. The forecast per step is the
    moment-matched Gaussian of the mixture, with the mode probabilities
    propagated through the transition matrix.

    Noise learning: the values left ``None`` are fitted by maximising the
    log-likelihood of the training futures under the forecast (see
    :class:`KalmanCV`), on a seeded subsample of ``max_fit_windows`` windows,
    with L-BFGS-B over log standard deviations (the manoeuvring one as a
    log-ratio ``>= 0`` to the quiet one) and the logit of ``switch_prob``
    when ``learn_switch``. The start point is the constant-velocity fit.

    Parameters
    ----------
    accel_std_quiet, accel_std_manoeuvre : float, optional
        Acceleration noise standard deviations (m/s^2); ``None``: learned.
    meas_std : float, optional
        Measurement noise standard deviation (m); ``None``: learned.
    switch_prob : float
        Probability of leaving the current mode per step (start value when learned).
    learn_switch : bool
        Learn ``switch_prob`` with the noise.
    init_vel_std : float
        Prior standard deviation of the initial velocity (m/s).
    max_fit_windows : int
        Training windows used by noise learning.
    max_iter : int
        Iterations of the optimiser.
    seed : int
    backend : {"batched", "filterpy"}
        ``"filterpy"``: one ``IMMEstimator`` per window (slow reference).
    """

    probabilistic = True
    cost = "light"
    quick_params: dict[str, Any] = {"max_fit_windows": 800, "max_iter": 40}
    tiny_params: dict[str, Any] = {"max_fit_windows": 100, "max_iter": 4}

    def __init__(
        self,
        accel_std_quiet: float | None = None,
        accel_std_manoeuvre: float | None = None,
        meas_std: float | None = None,
        switch_prob: float = 0.05,
        learn_switch: bool = True,
        init_vel_std: float = 10.0,
        max_fit_windows: int = 1000,
        max_iter: int = 50,
        seed: int = 0,
        backend: str = "batched",
    ):
        self.accel_std_quiet = accel_std_quiet
        self.accel_std_manoeuvre = accel_std_manoeuvre
        self.meas_std = meas_std
        self.switch_prob = switch_prob
        self.learn_switch = learn_switch
        self.init_vel_std = init_vel_std
        self.max_fit_windows = max_fit_windows
        self.max_iter = max_iter
        self.seed = seed
        self.backend = backend

    def _fit(self, train: Windows, val: Windows | None) -> None:
        _check_backend(self.backend, self.name)
        for what in ("accel_std_quiet", "accel_std_manoeuvre", "meas_std"):
            _check_positive(getattr(self, what), what, self.name)
        if not (0.0 < float(self.switch_prob) < 1.0):
            raise ConfigError(f"{self.name}: switch_prob must lie in (0, 1), got {self.switch_prob!r}")
        _check_init_vel_std(self.init_vel_std, self.name)
        self.dt_ = float(train.dt)
        given = [self.accel_std_quiet, self.accel_std_manoeuvre, self.meas_std]
        if all(v is not None for v in given) and not self.learn_switch:
            self.accel_std_quiet_, self.accel_std_manoeuvre_, self.meas_std_ = (float(v) for v in given)
            self.switch_prob_ = float(self.switch_prob)
            self.noise_source_ = "given"
            self.fit_nll_ = None
            return
        idx = _subsample(len(train), int(self.max_fit_windows), int(self.seed))
        obs, future = train.obs[idx], train.future[idx]
        horizon = future.shape[1]
        cv = _cv_start(self, train, idx)
        q0 = self.accel_std_quiet if self.accel_std_quiet is not None else 0.5 * cv.accel_std_
        m0 = self.accel_std_manoeuvre if self.accel_std_manoeuvre is not None else 4.0 * max(cv.accel_std_, q0)
        r0 = self.meas_std if self.meas_std is not None else cv.meas_std_
        names, theta0, bounds = [], [], []
        if self.accel_std_quiet is None:
            names.append("log_quiet")
            theta0.append(math.log(max(q0, LEARN_BOUNDS_ACCEL[0])))
            bounds.append(tuple(np.log(LEARN_BOUNDS_ACCEL)))
        if self.accel_std_manoeuvre is None:
            names.append("log_ratio")
            theta0.append(math.log(max(m0 / max(q0, LEARN_BOUNDS_ACCEL[0]), 1.0)))
            bounds.append((0.0, math.log(1000.0)))
        if self.meas_std is None:
            names.append("log_meas")
            theta0.append(math.log(max(r0, LEARN_BOUNDS_MEAS[0])))
            bounds.append(tuple(np.log(LEARN_BOUNDS_MEAS)))
        if self.learn_switch:
            p = float(self.switch_prob)
            names.append("logit_switch")
            theta0.append(math.log(p / (1 - p)))
            bounds.append((math.log(1e-4 / (1 - 1e-4)), math.log(0.5 / 0.5)))

        def unpack(theta: np.ndarray) -> tuple[float, float, float, float]:
            v = dict(zip(names, theta))
            quiet = math.exp(v["log_quiet"]) if "log_quiet" in v else float(self.accel_std_quiet)
            if "log_ratio" in v:
                man = quiet * math.exp(v["log_ratio"])
            else:
                man = float(self.accel_std_manoeuvre)
            meas = math.exp(v["log_meas"]) if "log_meas" in v else float(self.meas_std)
            sw = 1.0 / (1.0 + math.exp(-v["logit_switch"])) if "logit_switch" in v else float(self.switch_prob)
            return quiet, man, meas, sw

        def objective(theta: np.ndarray) -> float:
            quiet, man, meas, sw = unpack(theta)
            mean, cov, _ = imm_forecast(obs, horizon, self.dt_, (quiet, man), meas, sw, self.init_vel_std)
            return float(np.mean(neg_log_density_pd(future - mean, clean_covariance(cov))))

        result = minimize(objective, np.asarray(theta0), method="L-BFGS-B", bounds=bounds,
                          options={"maxiter": int(self.max_iter), "ftol": 1e-6})
        q, m, r, sw = unpack(result.x)
        self.accel_std_quiet_, self.accel_std_manoeuvre_, self.meas_std_, self.switch_prob_ = q, m, r, sw
        self.noise_source_ = "learned"
        self.fit_nll_ = float(result.fun)
        log.info(
            "%s: learned accel_std quiet=%.4g manoeuvre=%.4g m/s^2, meas_std=%.4g m, switch=%.3g (NLL %.4f)",
            self.name, q, m, r, sw, self.fit_nll_,
        )

    def describe_fit(self) -> dict[str, Any]:
        """Fitted noise of both models, measurement noise, switch probability, training NLL."""
        if not getattr(self, "fitted_", False):
            return {}
        return {
            "accel_std_quiet": float(self.accel_std_quiet_),
            "accel_std_manoeuvre": float(self.accel_std_manoeuvre_),
            "meas_std": float(self.meas_std_),
            "switch_prob": float(self.switch_prob_),
            **_noise_fit(self),
        }

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        _check_backend(self.backend, self.name)
        fn = imm_forecast_filterpy if self.backend == "filterpy" else imm_forecast
        accel_stds = (float(self.accel_std_quiet_), float(self.accel_std_manoeuvre_))
        mean, cov, mode_probs, (mode_x, mode_P) = fn(
            obs.obs, horizon, float(obs.dt), accel_stds,
            float(self.meas_std_), float(self.switch_prob_), float(self.init_vel_std), modes=True,
        )
        cov = clean_covariance(cov)
        joint = imm_joint_covariance(mode_x, mode_P, mode_probs, float(obs.dt), accel_stds, float(self.meas_std_), cov)
        return Forecast(mean=mean, cov=cov, joint_cov=joint)
