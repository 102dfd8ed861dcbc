"""Displacement errors of the mean path."""

from __future__ import annotations

import numpy as np

from toolkit.forecast import Forecast
from toolkit.metrics._checks import check_truth

__all__ = ["displacement", "ade", "fde"]


def displacement(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Euclidean distance between mean and truth per step.

    Parameters
    ----------
    forecast : Forecast
        ``mean`` of shape ``(n, horizon, 2)``.
    truth : ndarray, shape (n, horizon, 2)

    Returns
    -------
    ndarray, shape (n, horizon)
        Metres.
    """
    truth = check_truth(forecast, truth)
    return np.linalg.norm(forecast.mean - truth, axis=-1)


def ade(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Average displacement error per window, shape ``(n,)``, metres."""
    return displacement(forecast, truth).mean(axis=1)


def fde(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Final displacement error per window (last step), shape ``(n,)``, metres."""
    return displacement(forecast, truth)[:, -1]
