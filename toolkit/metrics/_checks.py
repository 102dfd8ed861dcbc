"""Input checks shared by every metric family: the truth's shape, the covariance, the nominal levels."""

from __future__ import annotations

import numpy as np

from toolkit.forecast import Forecast

__all__ = ["NOMINAL_LEVELS", "check_truth", "require_cov", "check_levels"]

#: Nominal levels of every coverage curve: 0.05, 0.10, ..., 0.95 and 0.99.
NOMINAL_LEVELS = np.round(np.concatenate([np.arange(1, 20) * 0.05, [0.99]]), 10)


def check_truth(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """The truth as float64, checked against the forecast's shape.

    Parameters
    ----------
    forecast : Forecast
        ``mean`` of shape ``(n, horizon, 2)``.
    truth : array-like, shape (n, horizon, 2)

    Returns
    -------
    ndarray, shape (n, horizon, 2)

    Raises
    ------
    ValueError
        When ``truth`` does not have the forecast's shape.
    """
    truth = np.asarray(truth, dtype=np.float64)
    if truth.shape != forecast.mean.shape:
        raise ValueError(f"truth must have the forecast's shape {forecast.mean.shape}, got {truth.shape}")
    return truth


def require_cov(forecast: Forecast) -> np.ndarray:
    """The forecast's covariance, ``(n, horizon, 2, 2)``.

    Raises
    ------
    ValueError
        For a deterministic forecast (neither ``cov`` nor ``samples``).
    """
    if forecast.cov is None:
        raise ValueError("this metric needs a probabilistic forecast (cov or samples)")
    return forecast.cov


def check_levels(levels: np.ndarray | float | None) -> np.ndarray:
    """Nominal levels as a 1-D float array; ``None`` gives :data:`NOMINAL_LEVELS`.

    Parameters
    ----------
    levels : array-like, shape (n_levels,), or float, or None

    Returns
    -------
    ndarray, shape (n_levels,)

    Raises
    ------
    ValueError
        When ``levels`` is empty, not 1-D, or has a value outside ``(0, 1)``.
    """
    lv = NOMINAL_LEVELS if levels is None else np.atleast_1d(np.asarray(levels, dtype=np.float64))
    if lv.ndim != 1 or lv.size == 0 or np.any((lv <= 0) | (lv >= 1)):
        raise ValueError(f"levels must be a non-empty 1-D array of values in (0, 1), got {levels!r}")
    return lv
