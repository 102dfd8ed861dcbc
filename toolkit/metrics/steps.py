"""Per-step curves: metrics at each horizon step, for the ``<out>.steps.csv`` export.

Each curve function returns per-window values at each step, shape
``(n, horizon)``, whose mean over windows is the curve's value at that step
(calibration usually decays with the horizon). :func:`step_curves` applies
the table :data:`STEP_CURVES` to a forecast; :func:`step_rows` turns the
result into one row per step with bootstrap intervals over pedestrians.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from toolkit.forecast import Forecast
from toolkit.metrics.calibration import ellipse_coverage_per_step
from toolkit.metrics.coverage import within_2sigma
from toolkit.metrics.errors import displacement
from toolkit.metrics.scores import gaussian_nll_per_step

__all__ = ["StepCurve", "STEP_CURVES", "ade_per_step", "coverage_95_per_step", "cs_x_per_step",
           "cs_y_per_step", "nll_per_step", "step_curves", "step_columns", "step_rows"]


def ade_per_step(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Displacement of the mean at each step, shape ``(n, horizon)``, metres (its mean is the ADE curve)."""
    return displacement(forecast, truth)


def coverage_95_per_step(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """100 where the truth lies in the 95 % Gaussian ellipse, else 0; shape ``(n, horizon)``, percent."""
    return 100.0 * ellipse_coverage_per_step(forecast, truth, 0.95)


def cs_x_per_step(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """100 where ``|x - mu_x| < 2 sigma_x``, else 0; shape ``(n, horizon)``, percent (the CS_x curve)."""
    return 100.0 * within_2sigma(forecast, truth, 0).astype(np.float64)


def cs_y_per_step(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """100 where ``|y - mu_y| < 2 sigma_y``, else 0; shape ``(n, horizon)``, percent (the CS_y curve)."""
    return 100.0 * within_2sigma(forecast, truth, 1).astype(np.float64)


def nll_per_step(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Bivariate Gaussian negative log-likelihood at each step, shape ``(n, horizon)``, nats."""
    return gaussian_nll_per_step(forecast, truth)


@dataclass(frozen=True)
class StepCurve:
    """One per-step curve.

    Parameters
    ----------
    key : str
        Column of the steps CSV.
    unit : str
    probabilistic : bool
        Needs a covariance; empty for deterministic forecasts.
    fn : callable
        ``fn(forecast, truth) -> ndarray (n, horizon)``.
    """

    key: str
    unit: str
    probabilistic: bool
    fn: Callable[[Forecast, np.ndarray], np.ndarray]


STEP_CURVES: list[StepCurve] = [
    StepCurve("ade", "m", False, ade_per_step),
    StepCurve("coverage_95", "%", True, coverage_95_per_step),
    StepCurve("cs_x", "%", True, cs_x_per_step),
    StepCurve("cs_y", "%", True, cs_y_per_step),
    StepCurve("nll", "nats", True, nll_per_step),
]


def step_curves(forecast: Forecast, truth: np.ndarray) -> dict[str, np.ndarray | None]:
    """Every curve of :data:`STEP_CURVES` for a forecast.

    Returns
    -------
    dict
        Key to ``(n, horizon)`` values; ``None`` for probabilistic curves of a
        deterministic forecast.
    """
    out: dict[str, np.ndarray | None] = {}
    for curve in STEP_CURVES:
        if curve.probabilistic and not forecast.is_probabilistic:
            out[curve.key] = None
        else:
            out[curve.key] = np.asarray(curve.fn(forecast, truth), dtype=np.float64)
    return out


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
    n_resamples: int = 1000,
    level: float = 0.95,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """One row per horizon step: the mean of each curve and its bootstrap interval.

    Parameters
    ----------
    curves : dict
        Output of :func:`step_curves`, values ``(n, horizon)`` or ``None``.
    groups : ndarray of str, shape (n,)
        Pedestrian of each window; whole pedestrians are resampled.
    dt : float
        Seconds per step (for the ``time_s`` column: ``step * dt``).
    n_resamples, level, seed
        See :func:`toolkit.evaluation.bootstrap.bootstrap_interval`; ``n_resamples=0``
        leaves the interval columns empty.

    Returns
    -------
    list of dict
        Keys of :func:`step_columns`; missing values are ``None``.
    """
    from toolkit.evaluation.bootstrap import bootstrap_replicates

    present = {k: v for k, v in curves.items() if v is not None}
    horizon = next(iter(present.values())).shape[1] if present else 0
    rows = [{"step": t + 1, "time_s": round((t + 1) * dt, 10)} for t in range(horizon)]
    alpha = (1.0 - level) / 2.0
    for curve in STEP_CURVES:
        values = curves.get(curve.key)
        if values is None or values.shape[0] == 0:
            for row in rows:
                row.update({curve.key: None, f"{curve.key}_lo": None, f"{curve.key}_hi": None})
            continue
        mean = values.mean(axis=0)
        if n_resamples > 0:
            reps = bootstrap_replicates(values, groups, n_resamples=n_resamples, seed=seed)  # (R, horizon)
            lo, hi = np.quantile(reps, [alpha, 1.0 - alpha], axis=0)
        else:
            lo = hi = np.full(horizon, np.nan)
        for t, row in enumerate(rows):
            row[curve.key] = float(mean[t])
            row[f"{curve.key}_lo"] = None if np.isnan(lo[t]) else float(lo[t])
            row[f"{curve.key}_hi"] = None if np.isnan(hi[t]) else float(hi[t])
    return rows
