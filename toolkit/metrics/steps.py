"""Per-step curves: metrics at each horizon step, for the ``<out>.steps.csv`` export.

Each curve function returns per-window values at each step, shape
``(n, horizon)``, whose mean over windows is the curve's value at that step
(calibration usually decays with the horizon). :func:`step_curves` applies
the table :data:`STEP_CURVES` to a forecast;
:func:`toolkit.results.step_rows.step_rows` turns the result into one row per
step with bootstrap intervals over pedestrians.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from toolkit.forecast import Forecast
from toolkit.metrics.calibration import ellipse_coverage_per_step
from toolkit.metrics.coverage import within_2sigma
from toolkit.metrics.displacement import displacement
from toolkit.metrics.scores import gaussian_nll_per_step

__all__ = ["StepCurve", "STEP_CURVES", "ade_per_step", "coverage_95_per_step", "cs_x_per_step",
           "cs_y_per_step", "nll_per_step", "step_curves"]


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
