"""Observed walking speed of windows, and the speed units of speed-equivariant forecasters.

One home for "how fast does this window walk": the mean over the observed
steps of the step length ``|z_t - z_{t-1}|`` divided by the window step
``dt`` (m/s; observed positions only, nothing of the future). The
recalibration by speed bins, the adaptive Kalman filter and the
speed-normalised forecasters all read it from here.

Speed units (``speed_norm``)
    A speed-normalised forecaster (the networks of :mod:`bayes` and
    ``gp-regression`` with ``speed_norm=True``) divides each window's
    positions relative to its last observation by that window's *speed
    scale*: its mean observed step length in metres,
    ``max(observed_speed, SPEED_FLOOR) * dt``, so one unit is "one mean
    observed step". It learns and predicts in those units; the forecast's
    means are multiplied back by the scale (plus the last observation) and
    its covariances (per step, joint) by its square; sample paths and MC
    passes map like means. A window of walkers twice as fast then gets twice
    the offsets and four times the covariances from the same model: the
    forecast is equivariant to speed above the floor.

    The scale is per window (one number for all its steps), not per step:
    per-step scales would divide every step by a different number and change
    the shape of the path, not only its size.

The floor
    Standing pedestrians have a speed near zero (annotation jitter, or none:
    many standing tracks of the ETH/UCY copies repeat one position exactly),
    and dividing by it would blow their offsets up without limit.
    :data:`SPEED_FLOOR` = 0.2 m/s is where future motion stops scaling with
    observed speed on the benchmark's windows. Over the 36 497 windows of the
    five scenes' whole files (Social-GAN rule, 8 observed + 12 future steps
    at 0.4 s), the median ratio of future to observed mean speed is
    0.93-1.04 for observed speeds from 0.3 m/s up, 1.12 at 0.2-0.3 m/s, 1.19
    at 0.15-0.2, 1.47 at 0.10-0.15 and 1.88 at 0.05-0.10 m/s, and the 90th
    percentile of the future speed is 0.54-0.63 m/s for every observed speed
    of 0.05-0.2 m/s: people who shuffle or start walking do not move in
    proportion to their observed speed (those below 0.05 m/s mostly stay
    where they are). The 29 809 training windows of ETH's leave-one-out split
    give the same picture (ratios 1.08 at 0.3-0.4, 1.14 at 0.2-0.3, 1.25 at
    0.15-0.2 and 1.56 at 0.10-0.15 m/s). The floor is about a third of the
    median observed speed of those training windows (0.57 m/s); a fixed
    speed rather than a fraction of each training set's median gives every
    split the same floor, so models trained on different splits share their
    units and the cache key holds one constant. Below the floor every window gets
    the floor's scale, so a standing window's offsets are in units of
    ``0.2 m/s * dt`` (8 cm at 0.4 s) and stay finite; 28 % of the whole
    files' windows and 27 % of those training windows are below it.
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import ConfigError

__all__ = ["SPEED_FLOOR", "observed_speed", "speed_scale"]

#: Speed (m/s) below which a window's speed scale is floored (see the module docstring).
SPEED_FLOOR = 0.2


def observed_speed(obs: np.ndarray, dt: float) -> np.ndarray:
    """Mean speed of each window over its observed steps.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
        Observed positions (m), ``obs_len >= 2``.
    dt : float
        Seconds per step.

    Returns
    -------
    ndarray, shape (n,)
        ``mean_t |z_t - z_{t-1}| / dt`` in m/s.
    """
    obs = np.asarray(obs, dtype=np.float64)
    if obs.ndim != 3 or obs.shape[2] != 2 or obs.shape[1] < 2:
        raise ValueError(f"observed positions must have shape (n, obs_len>=2, 2), got {obs.shape}")
    steps = np.linalg.norm(np.diff(obs, axis=1), axis=-1)
    return steps.mean(axis=1) / float(dt)


def speed_scale(obs: np.ndarray, dt: float, floor: float = SPEED_FLOOR) -> np.ndarray:
    """Speed scale of each window: its mean observed step length, floored, in metres.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
        Observed positions (m), ``obs_len >= 2``.
    dt : float
        Seconds per step (positive).
    floor : float
        Lowest speed (m/s, positive) a window is scaled by.

    Returns
    -------
    ndarray, shape (n,)
        ``max(observed_speed, floor) * dt`` (m): one speed unit of each window.

    Raises
    ------
    ConfigError
        ``dt`` or ``floor`` is not a positive finite number.
    """
    if not (np.isfinite(dt) and float(dt) > 0):
        raise ConfigError(f"speed scale: dt must be a positive number of seconds, got {dt!r}")
    if not (np.isfinite(floor) and float(floor) > 0):
        raise ConfigError(f"speed scale: the speed floor must be a positive speed (m/s), got {floor!r}")
    return np.maximum(observed_speed(obs, dt), float(floor)) * float(dt)
