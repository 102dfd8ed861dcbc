"""The paper's confidence scores and coverage of Gaussian regions."""

from __future__ import annotations

import numpy as np

from toolkit import gaussian
from toolkit.forecast import Forecast
from toolkit.metrics._checks import check_truth, require_cov

__all__ = ["confidence_score", "cs_x", "cs_y", "within_2sigma", "mahalanobis_sq", "coverage_2d"]


def within_2sigma(forecast: Forecast, truth: np.ndarray, axis: int) -> np.ndarray:
    """Whether ``|truth - mu| < 2 sigma`` along one axis, per step.

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)
    axis : int
        0 for x, 1 for y.

    Returns
    -------
    ndarray of bool, shape (n, horizon)
    """
    truth = check_truth(forecast, truth)
    sigma = gaussian.marginal_std(require_cov(forecast), axis)
    return np.abs(truth[..., axis] - forecast.mean[..., axis]) < 2.0 * sigma


def confidence_score(forecast: Forecast, truth: np.ndarray, axis: int) -> np.ndarray:
    """The paper's confidence score along one axis, per window.

    The percentage of the ``horizon`` future steps where
    ``|truth - mu| < 2 sigma`` along that axis.

    Returns
    -------
    ndarray, shape (n,)
        Percent, 0 to 100.
    """
    return 100.0 * within_2sigma(forecast, truth, axis).mean(axis=1)


def cs_x(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Confidence score along x, percent per window, shape ``(n,)``."""
    return confidence_score(forecast, truth, 0)


def cs_y(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Confidence score along y, percent per window, shape ``(n,)``."""
    return confidence_score(forecast, truth, 1)


def mahalanobis_sq(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of the truth under ``N(mean, cov)`` per step.

    Singular covariances are regularised as in
    :func:`toolkit.gaussian.regularised_terms` (a tiny variance added to the
    diagonal).

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)

    Returns
    -------
    ndarray, shape (n, horizon)
    """
    truth = check_truth(forecast, truth)
    cov = require_cov(forecast)
    return gaussian.mahalanobis_sq(truth - forecast.mean, cov)


def coverage_2d(forecast: Forecast, truth: np.ndarray, level: float = 0.95) -> np.ndarray:
    """Share of steps whose truth lies in the central ``level`` ellipse, per window.

    The ellipse is ``{z : (z - mu)^T cov^-1 (z - mu) <= q}`` with ``q`` the
    ``level`` quantile of chi-square with 2 degrees of freedom,
    ``q = -2 ln(1 - level)``.

    Returns
    -------
    ndarray, shape (n,)
        Fraction, 0 to 1.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    q = -2.0 * np.log1p(-level)
    return (mahalanobis_sq(forecast, truth) <= q).mean(axis=1)
