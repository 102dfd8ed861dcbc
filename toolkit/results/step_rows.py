"""Per-step rows: the mean of each per-step curve at each horizon step, with bootstrap intervals.

The curves themselves (``(n, horizon)`` per-window values at each step) are
metrics, computed by :func:`toolkit.metrics.steps.step_curves`; this module
summarises them for the ``<out>.steps.csv`` export, resampling whole
pedestrians as :mod:`toolkit.results.bootstrap` does for every interval.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from toolkit.metrics.steps import STEP_CURVES
from toolkit.results.bootstrap import DEFAULT_RESAMPLES, bootstrap_replicates, percentile_interval

__all__ = ["step_columns", "step_rows"]


def step_columns() -> list[str]:
    """Columns of :func:`step_rows`: ``step``, ``time_s``, then ``<key>, <key>_lo, <key>_hi`` per curve."""
    cols = ["step", "time_s"]
    for curve in STEP_CURVES:
        cols += [curve.key, f"{curve.key}_lo", f"{curve.key}_hi"]
    return cols


def step_rows(
    curves: dict[str, np.ndarray | None],
    groups: np.ndarray,
    *,
    dt: float = 0.4,
    n_resamples: int = DEFAULT_RESAMPLES,
    level: float = 0.95,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """One row per horizon step: the mean of each curve and its bootstrap interval.

    Parameters
    ----------
    curves : dict
        Curve key (of :data:`toolkit.metrics.steps.STEP_CURVES`) to per-window
        values ``(n, horizon)``; missing or ``None`` where the curve does not apply.
        NaN where a window has no such step (a future cut short): each step
        is summarised over the windows that reach it.
    groups : ndarray of str, shape (n,)
        Pedestrian of each window; whole pedestrians are resampled.
    dt : float
        Seconds per step (for the ``time_s`` column: ``step * dt``).
    n_resamples, level, seed
        See :func:`toolkit.results.bootstrap.bootstrap_interval`; ``n_resamples=0``
        leaves the interval columns empty.

    Returns
    -------
    list of dict
        Keys of :func:`step_columns`; missing values are ``None``.
    """
    present = {k: v for k, v in curves.items() if v is not None}
    horizon = next(iter(present.values())).shape[1] if present else 0
    rows = [{"step": t + 1, "time_s": round((t + 1) * dt, 10)} for t in range(horizon)]
    for curve in STEP_CURVES:
        values = curves.get(curve.key)
        if values is None or values.shape[0] == 0:
            for row in rows:
                row.update({curve.key: None, f"{curve.key}_lo": None, f"{curve.key}_hi": None})
            continue
        if np.isnan(values).any():
            mean, lo, hi = _per_step_over_present(values, groups, n_resamples, level, seed)
        else:
            mean = values.mean(axis=0)
            if n_resamples > 0:
                reps = bootstrap_replicates(values, groups, n_resamples=n_resamples, seed=seed)  # (R, horizon)
                lo, hi = percentile_interval(reps, level, mean)
            else:
                lo = hi = np.full(horizon, np.nan)
        for t, row in enumerate(rows):
            row[curve.key] = None if np.isnan(mean[t]) else float(mean[t])
            row[f"{curve.key}_lo"] = None if np.isnan(lo[t]) else float(lo[t])
            row[f"{curve.key}_hi"] = None if np.isnan(hi[t]) else float(hi[t])
    return rows


def _per_step_over_present(
    values: np.ndarray, groups: np.ndarray, n_resamples: int, level: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and bootstrap interval of each step over the windows whose value there is not NaN.

    Parameters
    ----------
    values : ndarray, shape (n, horizon)
    groups : ndarray of str, shape (n,)

    Returns
    -------
    mean, lo, hi : ndarray, shape (horizon,)
        NaN at a step no window reaches (and for the interval when ``n_resamples`` is 0).
    """
    horizon = values.shape[1]
    mean, lo, hi = (np.full(horizon, np.nan) for _ in range(3))
    for t in range(horizon):
        present = ~np.isnan(values[:, t])
        if not present.any():
            continue
        column = values[present, t]
        mean[t] = column.mean()
        if n_resamples > 0:
            reps = bootstrap_replicates(column, groups[present], n_resamples=n_resamples, seed=seed)
            lo[t], hi[t] = percentile_interval(reps, level, mean[t])
    return mean, lo, hi
