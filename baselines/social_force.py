"""Interaction-aware baselines: a social-force model and constant velocity with collision avoidance.

Three predictors are registered:

``social-force``
    Helbing and Molnar's social-force model (Phys. Rev. E 51, 1995), one
    pedestrian moving among neighbours who keep walking at their last
    observed velocity (deterministic).
``social-force-gauss``
    The same mean with a Gaussian spread per future step learned from
    training residuals (maximum likelihood).
``cv-avoid``
    Constant velocity that turns or slows down, as little as it can, when
    its straight path would come too close to a neighbour's.

All three read the neighbours' **observed** positions only
(:attr:`toolkit.windows.Windows.neighbours` after ``observed()``); when the
windows carry no neighbours, or none is present at the last observed step,
they forecast without interaction (``social-force`` then relaxes to the
desired velocity, ``cv-avoid`` is plain constant velocity).

The social force
----------------
The pedestrian's acceleration is

``dv/dt = (v0 - v) / tau + sum_j w_j * strength * exp(-d_j / repulsion_range) * n_j``

where ``v0`` is the desired velocity (the mean velocity over the observed
steps, ``(x_last - x_first) / ((obs_len - 1) dt)``: no goal is known, so the
pedestrian keeps heading where it was heading), ``v`` starts at the last
observed (backward-difference) velocity, ``d_j`` and ``n_j`` are the
distance to neighbour ``j`` and the unit vector from it to the pedestrian,
and ``w_j = anisotropy + (1 - anisotropy) (1 + cos phi_j) / 2`` weighs
neighbours in front (``phi_j`` the angle between the heading and the
direction to ``j``) more than those behind. Neighbours present at the last
observed step move on at their last observed velocity (zero when seen at
that step only). The equation is integrated with ``substeps`` Euler steps
per frame step, the speed capped at ``1.3 |v0| + 0.5`` m/s.

Fitting: the parameters left ``None`` are fitted by Nelder-Mead over their
logarithms (the logit of ``anisotropy``) to minimise the ADE of the mean on
a seeded subsample of at most ``max_fit_windows`` training windows, from
Helbing and Molnar's values. Without neighbours in the training windows only
``tau`` is fitted (the others keep their start values; ``describe_fit`` says
so).

Spread (``social-force-gauss``): per future step ``k`` the covariance
``S_k = mean_i R_i^T r_ik r_ik^T R_i`` of the training residuals
``r_ik = truth - mean`` in each window's heading frame ``R_i`` (x along the
last observed velocity), which maximises the likelihood of a zero-mean
Gaussian per step; a forecast rotates ``S_k`` into its own heading frame.
Steps beyond the trained horizon scale the last ``S_k`` by ``(k / K)^2``.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from scipy.optimize import minimize

from baselines.kalman import _subsample
from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.gaussian import symmetrise
from toolkit.metrics.social import segment_min_distance
from toolkit.predictors.base import BasePredictor
from toolkit.windows import Windows

__all__ = [
    "SocialForce",
    "SocialForceGauss",
    "CVAvoid",
    "social_force_rollout",
    "neighbour_extrapolation",
    "cv_avoid_forecast",
]

log = logging.getLogger(__name__)

#: Helbing and Molnar's values (start values of fitting): relaxation time (s),
#: strength (m/s^2), range (m), anisotropy.
DEFAULT_TAU, DEFAULT_STRENGTH, DEFAULT_RANGE, DEFAULT_ANISOTROPY = 0.5, 7.0, 0.3, 0.35
#: Smallest variance (m^2) of the learned spread.
VARIANCE_FLOOR = 1e-6
_CHUNK = 512


# ------------------------------------------------------------------ helpers
def neighbour_extrapolation(obs: Windows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neighbours' last observed positions and velocities, and which of them count.

    Parameters
    ----------
    obs : Windows
        Observed windows, with or without neighbours.

    Returns
    -------
    position : ndarray, shape (n, K, 2)
        At the last observed step (0 where not present).
    velocity : ndarray, shape (n, K, 2)
        Backward difference at the last observed step (m/s), 0 when the
        neighbour was absent the step before.
    present : ndarray of bool, shape (n, K)
        Present at the last observed step; ``K = 0`` without neighbours.
    """
    n = len(obs)
    nb = obs.neighbours
    if nb is None:
        return np.zeros((n, 0, 2)), np.zeros((n, 0, 2)), np.zeros((n, 0), dtype=bool)
    mask = nb.obs_mask
    present = mask[:, :, -1]
    pos = np.where(present[..., None], np.nan_to_num(nb.obs[:, :, -1]), 0.0)
    before = mask[:, :, -2] & present
    vel = np.where(before[..., None], (np.nan_to_num(nb.obs[:, :, -1]) - np.nan_to_num(nb.obs[:, :, -2])) / obs.dt, 0.0)
    return pos, vel, present


def _velocities(xy: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Last backward-difference velocity and mean observed velocity, each ``(n, 2)``."""
    last = (xy[:, -1] - xy[:, -2]) / dt
    mean = (xy[:, -1] - xy[:, 0]) / ((xy.shape[1] - 1) * dt)
    return last, mean


def social_force_rollout(
    obs: Windows,
    horizon: int,
    *,
    tau: float,
    strength: float,
    repulsion_range: float,
    anisotropy: float,
    substeps: int = 4,
) -> np.ndarray:
    """Mean paths of the social-force model (see the module docstring).

    Parameters
    ----------
    obs : Windows
        Observed windows ``(n, obs_len, 2)``, neighbours optional.
    horizon : int
    tau, strength, repulsion_range, anisotropy : float
        Relaxation time (s), repulsion strength (m/s^2) and range (m), anisotropy in ``[0, 1]``.
    substeps : int
        Euler steps per frame step.

    Returns
    -------
    ndarray, shape (n, horizon, 2)
    """
    xy = obs.obs
    dt = float(obs.dt)
    v, v0 = _velocities(xy, dt)
    vmax = 1.3 * np.linalg.norm(v0, axis=-1, keepdims=True) + 0.5
    x = xy[:, -1].copy()
    q, u, present = neighbour_extrapolation(obs)
    h = dt / int(substeps)
    out = np.empty((len(obs), horizon, 2))
    for step in range(horizon):
        for sub in range(int(substeps)):
            t = (step * int(substeps) + sub) * h
            acc = (v0 - v) / tau
            if present.shape[1]:
                rel = x[:, None] - (q + u * t)  # (n, K, 2) from neighbour to pedestrian
                d = np.maximum(np.linalg.norm(rel, axis=-1), 1e-6)
                nvec = rel / d[..., None]
                speed = np.linalg.norm(v, axis=-1, keepdims=True)
                heading = np.where(speed > 1e-9, v / np.maximum(speed, 1e-9), 0.0)
                cos_phi = -np.einsum("nki,ni->nk", nvec, heading)
                w = anisotropy + (1.0 - anisotropy) * 0.5 * (1.0 + cos_phi)
                mag = np.where(present, w * strength * np.exp(-d / repulsion_range), 0.0)
                acc = acc + np.einsum("nk,nki->ni", mag, nvec)
            v = v + h * acc
            speed = np.linalg.norm(v, axis=-1, keepdims=True)
            v = np.where(speed > vmax, v * vmax / np.maximum(speed, 1e-12), v)
            x = x + h * v
        out[:, step] = x
    return out


def _heading_frames(xy: np.ndarray, dt: float) -> np.ndarray:
    """Rotations ``(n, 2, 2)`` whose first column is the last observed direction of motion (x-axis if still)."""
    v = (xy[:, -1] - xy[:, -2]) / dt
    speed = np.linalg.norm(v, axis=-1)
    c = np.where(speed > 1e-9, v[:, 0] / np.maximum(speed, 1e-12), 1.0)
    s = np.where(speed > 1e-9, v[:, 1] / np.maximum(speed, 1e-12), 0.0)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


# --------------------------------------------------------------- social force
class SocialForce(BasePredictor):
    """Social-force model (deterministic); see :mod:`baselines.social_force`.

    Parameters
    ----------
    tau : float, optional
        Relaxation time (s); ``None``: fitted.
    strength : float, optional
        Repulsion strength (m/s^2); ``None``: fitted.
    repulsion_range : float, optional
        Repulsion range (m); ``None``: fitted.
    anisotropy : float, optional
        Weight of neighbours behind, in ``[0, 1]``; ``None``: fitted.
    substeps : int
        Euler steps per frame step.
    max_fit_windows : int
        Training windows used by fitting.
    max_iter : int
        Nelder-Mead iterations.
    seed : int
        Seed of the subsample.
    """

    probabilistic = False
    stochastic = False
    cost = "medium"
    quick_params: dict[str, Any] = {"max_fit_windows": 500, "max_iter": 60}
    tiny_params: dict[str, Any] = {"max_fit_windows": 100, "max_iter": 10}

    def __init__(
        self,
        tau: float | None = None,
        strength: float | None = None,
        repulsion_range: float | None = None,
        anisotropy: float | None = None,
        substeps: int = 4,
        max_fit_windows: int = 1000,
        max_iter: int = 100,
        seed: int = 0,
    ):
        self.tau = tau
        self.strength = strength
        self.repulsion_range = repulsion_range
        self.anisotropy = anisotropy
        self.substeps = substeps
        self.max_fit_windows = max_fit_windows
        self.max_iter = max_iter
        self.seed = seed

    def _check(self) -> None:
        for what in ("tau", "strength", "repulsion_range"):
            value = getattr(self, what)
            if value is not None and not (math.isfinite(float(value)) and float(value) > 0):
                raise ConfigError(f"{self.name}: {what} must be a positive number, got {value!r}")
        if self.anisotropy is not None and not (0.0 <= float(self.anisotropy) <= 1.0):
            raise ConfigError(f"{self.name}: anisotropy must lie in [0, 1], got {self.anisotropy!r}")
        if int(self.substeps) < 1:
            raise ConfigError(f"{self.name}: substeps must be >= 1, got {self.substeps!r}")

    def _params(self) -> dict[str, float]:
        return {"tau": float(self.tau_), "strength": float(self.strength_),
                "repulsion_range": float(self.repulsion_range_), "anisotropy": float(self.anisotropy_)}

    def _fit(self, train: Windows, val: Windows | None) -> None:
        self._check()
        idx = _subsample(len(train), int(self.max_fit_windows), int(self.seed))
        part = train.subset(idx)
        obs, future = part.observed(), part.future
        horizon = future.shape[1]
        has_neighbours = obs.neighbours is not None and bool(neighbour_extrapolation(obs)[2].any())
        given = {"tau": self.tau, "strength": self.strength, "repulsion_range": self.repulsion_range,
                 "anisotropy": self.anisotropy}
        start = {"tau": DEFAULT_TAU, "strength": DEFAULT_STRENGTH, "repulsion_range": DEFAULT_RANGE,
                 "anisotropy": DEFAULT_ANISOTROPY}
        free = [k for k, v in given.items() if v is None and (k == "tau" or has_neighbours)]
        values = {k: float(v) if v is not None else start[k] for k, v in given.items()}

        def encode(k: str, v: float) -> float:
            if k == "anisotropy":
                v = min(max(v, 1e-4), 1 - 1e-4)
                return math.log(v / (1 - v))
            return math.log(v)

        def decode(k: str, z: float) -> float:
            z = float(np.clip(z, -20.0, 20.0))
            return 1.0 / (1.0 + math.exp(-z)) if k == "anisotropy" else math.exp(z)

        def unpack(theta: np.ndarray) -> dict[str, float]:
            out = dict(values)
            out.update({k: decode(k, z) for k, z in zip(free, theta)})
            return out

        def objective(theta: np.ndarray) -> float:
            mean = social_force_rollout(obs, horizon, substeps=int(self.substeps), **unpack(theta))
            return float(np.linalg.norm(mean - future, axis=-1).mean())

        if free and len(part):
            theta0 = np.array([encode(k, values[k]) for k in free])
            result = minimize(objective, theta0, method="Nelder-Mead",
                              options={"maxiter": int(self.max_iter), "xatol": 1e-3, "fatol": 1e-5})
            values = unpack(result.x)
            self.fit_ade_ = float(result.fun)
        else:
            self.fit_ade_ = float(objective(np.zeros(0))) if len(part) else None
        self.tau_, self.strength_ = values["tau"], values["strength"]
        self.repulsion_range_, self.anisotropy_ = values["repulsion_range"], values["anisotropy"]
        self.fitted_params_ = ",".join(free)
        self.interaction_fitted_ = bool(has_neighbours)
        log.info("%s: tau=%.3g s, strength=%.3g m/s^2, range=%.3g m, anisotropy=%.3g (fitted: %s; ADE %s)",
                 self.name, self.tau_, self.strength_, self.repulsion_range_, self.anisotropy_,
                 self.fitted_params_ or "none", self.fit_ade_)
        self._fit_spread(part, obs)

    def _fit_spread(self, part: Windows, obs: Windows) -> None:
        """Nothing to learn for the deterministic model."""

    def describe_fit(self) -> dict[str, Any]:
        """Fitted parameters, which of them were fitted, whether neighbours informed them, training ADE."""
        if not getattr(self, "fitted_", False):
            return {}
        return {**self._params(), "fitted": self.fitted_params_, "interaction_fitted": self.interaction_fitted_,
                "fit_ade": self.fit_ade_}

    def _mean(self, obs: Windows, horizon: int) -> np.ndarray:
        return social_force_rollout(obs, horizon, substeps=int(self.substeps), **self._params())

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        return Forecast(mean=self._mean(obs, horizon))


class SocialForceGauss(SocialForce):
    """Social-force mean with a per-step Gaussian spread in the heading frame; see :mod:`baselines.social_force`."""

    probabilistic = True

    def _fit_spread(self, part: Windows, obs: Windows) -> None:
        resid = part.future - self._mean(obs, part.future.shape[1])  # (m, K, 2)
        frames = _heading_frames(obs.obs, float(obs.dt))  # (m, 2, 2)
        local = np.einsum("mji,mkj->mki", frames, resid)  # R^T r
        spread = np.einsum("mki,mkj->kij", local, local) / max(len(part), 1)
        self.spread_ = spread + VARIANCE_FLOOR * np.eye(2)

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        mean = self._mean(obs, horizon)
        spread = np.asarray(self.spread_, dtype=np.float64)
        trained = spread.shape[0]
        steps = np.arange(1, horizon + 1)
        local = spread[np.minimum(steps, trained) - 1] * np.maximum(steps / trained, 1.0)[:, None, None] ** 2
        frames = _heading_frames(obs.obs, float(obs.dt))
        cov = symmetrise(np.einsum("nij,hjk,nlk->nhil", frames, local, frames))
        return Forecast(mean=mean, cov=cov)


# ----------------------------------------------------- cv with avoidance
def _candidates(max_turn: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Turn angles (rad), speed factors and costs of the candidate velocities, cheapest first."""
    turns = np.deg2rad(np.array([0.0, 10.0, -10.0, 20.0, -20.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0]))
    turns = turns[np.abs(turns) <= np.deg2rad(max_turn) + 1e-12]
    scales = np.array([1.0, 0.75, 0.5, 0.25])
    a, s = np.meshgrid(turns, scales, indexing="ij")
    a, s = a.ravel(), s.ravel()
    cost = np.abs(a) / np.deg2rad(45.0) + (1.0 - s)
    order = np.argsort(cost, kind="stable")
    return a[order], s[order], cost[order]


def cv_avoid_forecast(
    obs: Windows, horizon: int, *, safety_distance: float, max_turn: float = 60.0
) -> np.ndarray:
    """Constant-velocity paths that keep ``safety_distance`` from neighbours walking on, where they can.

    Candidates turn the last observed velocity by up to ``max_turn`` degrees
    and scale it by 1, 0.75, 0.5 or 0.25; the cheapest (turn / 45 degrees +
    slow-down) whose straight path stays at least ``safety_distance`` from
    every neighbour's extrapolated path (exact minimum over each step's
    segment, from the last observed position on; from a neighbour already
    closer than that, at least the current distance) is taken, else the one
    with the largest margin. Without neighbours: constant velocity.

    Parameters
    ----------
    obs : Windows
    horizon : int
    safety_distance : float
        Metres.
    max_turn : float
        Degrees.

    Returns
    -------
    ndarray, shape (n, horizon, 2)
    """
    xy = obs.obs
    dt = float(obs.dt)
    v = (xy[:, -1] - xy[:, -2]) / dt
    ts = np.arange(0, horizon + 1) * dt  # includes the last observed position
    q, u, present = neighbour_extrapolation(obs)
    angles, scales, _ = _candidates(max_turn)
    c, s = np.cos(angles), np.sin(angles)
    out = xy[:, -1][:, None] + v[:, None] * ts[None, 1:, None]
    if not present.any():
        return out
    # only windows whose straight path is not clear need the candidates
    todo = np.flatnonzero(~_clear(np.concatenate([xy[:, -1:], out], axis=1)[:, None], q, u, present, ts,
                                  safety_distance)[:, 0])
    for lo in range(0, todo.size, _CHUNK):
        sl = todo[lo:lo + _CHUNK]
        vx, vy = v[sl, 0:1], v[sl, 1:2]
        cand_v = np.stack([(c * vx - s * vy) * scales, (s * vx + c * vy) * scales], axis=-1)  # (m, C, 2)
        paths = xy[sl, -1][:, None, None] + cand_v[:, :, None] * ts[None, None, :, None]  # (m, C, H+1, 2)
        margin = _margin(paths, q[sl], u[sl], present[sl], ts, safety_distance)
        ok = margin >= -1e-9
        choice = np.where(ok.any(axis=1), np.argmax(ok, axis=1), np.argmax(margin, axis=1))
        out[sl] = paths[np.arange(paths.shape[0]), choice, 1:]
    return out


def _margin(paths, q, u, present, ts, safety_distance) -> np.ndarray:
    """Smallest clearance minus what is needed, over neighbours, per candidate path ``(m, C)``.

    ``paths`` ``(m, C, H + 1, 2)`` start at the last observed position; neighbours ``q``, ``u``
    ``(m, K, 2)`` walk on; a neighbour needs ``safety_distance``, or the current distance
    when it is already closer (walking beside someone is fine).
    """
    others = q[:, :, None] + u[:, :, None] * ts[None, None, :, None]  # (m, K, H+1, 2)
    seg = segment_min_distance(paths[:, :, None], others[:, None], inter_parts=None).min(axis=-1)  # (m, C, K)
    need = np.minimum(safety_distance, np.linalg.norm(paths[:, 0, None, 0] - others[:, :, 0], axis=-1))  # (m, K)
    return np.where(present[:, None], seg - need[:, None], np.inf).min(axis=-1)


def _clear(paths, q, u, present, ts, safety_distance) -> np.ndarray:
    """Whether each candidate path ``(m, C, H + 1, 2)`` keeps clear of every neighbour, ``(m, C)``, chunked."""
    out = np.empty(paths.shape[:2], dtype=bool)
    for lo in range(0, paths.shape[0], _CHUNK):
        sl = slice(lo, lo + _CHUNK)
        out[sl] = _margin(paths[sl], q[sl], u[sl], present[sl], ts, safety_distance) >= -1e-9
    return out


class CVAvoid(BasePredictor):
    """Constant velocity with simple collision avoidance; see :func:`cv_avoid_forecast`.

    Parameters
    ----------
    safety_distance : float
        Distance (m) to keep from every neighbour's extrapolated path.
    max_turn : float
        Largest turn (degrees) considered.
    """

    probabilistic = False
    stochastic = False
    cost = "light"

    def __init__(self, safety_distance: float = 0.5, max_turn: float = 60.0):
        self.safety_distance = safety_distance
        self.max_turn = max_turn

    def _fit(self, train: Windows, val: Windows | None) -> None:
        if not (float(self.safety_distance) >= 0.0 and math.isfinite(float(self.safety_distance))):
            raise ConfigError(
                f"{self.name}: safety_distance must be a finite number >= 0, got {self.safety_distance!r}"
            )
        if not (0.0 <= float(self.max_turn) <= 180.0):
            raise ConfigError(f"{self.name}: max_turn must lie in [0, 180] degrees, got {self.max_turn!r}")

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        mean = cv_avoid_forecast(obs, horizon, safety_distance=float(self.safety_distance),
                                 max_turn=float(self.max_turn))
        return Forecast(mean=mean)
