"""Calibration: coverage curves at nominal levels and their summaries.

A forecast is calibrated when its central regions of nominal level ``p``
contain the truth a fraction ``p`` of the time, at every ``p``. The curves
here give, per window, the fraction of steps whose truth lies in the region
of each level of :data:`NOMINAL_LEVELS` (0.05, 0.10, ..., 0.95 and 0.99),
as arrays of shape ``(n, n_levels)``; the leaderboard averages them over
windows and summarises the mean curve against the diagonal.

Four curves, two views:

* Gaussian view (``forecast.cov``; the moment-matched Gaussian for sample
  forecasts):

  - :func:`gaussian_axis_coverage` -- central intervals per axis,
    ``|y - mu| <= z_{(1+p)/2} sigma``;
  - :func:`gaussian_ellipse_coverage` -- the Mahalanobis ellipse
    ``d^2 <= chi2_2^{-1}(p) = -2 ln(1 - p)``.

* Sample view (the forecast's own samples; draws for Gaussian forecasts):

  - :func:`sample_axis_coverage` -- the interval between the empirical
    ``(1-p)/2`` and ``(1+p)/2`` quantiles of the samples per axis;
  - :func:`sample_region_coverage` -- a highest-density region of a kernel
    density estimate of the samples.

Both sample curves use ranks (randomised probability integral transform): the
truth's rank among ``m`` samples falls in one of ``m + 1`` slots, each of
probability ``1 / (m + 1)`` when the forecast is calibrated; a region of
level ``p`` is the set of slots of total probability ``p``, and a window's
value is the *expected* coverage of its slot (a fraction where a level cuts
a slot). This makes the expected coverage of a calibrated sample forecast
exactly nominal at any sample count, where plain sample quantiles of 20
samples would cover too little. (The sample quantiles are themselves noisy, so
with few samples the curve of a *miscalibrated* forecast lies somewhat nearer
the diagonal than its exact curve; more samples bring it closer.) For the highest-density region, the samples
are split in two halves: a KDE is fitted on the first half (even indices),
and the truth is ranked by that density among the second half (odd
indices), which makes the rank exact whatever the quality of the KDE.

Summaries of a mean curve ``c(p)`` (fractions, not percent):
:func:`mean_absolute_calibration_error`, :func:`rms_calibration_error`,
:func:`miscalibration_area` and :func:`signed_calibration_error` (positive:
regions too wide, the forecaster is under-confident; negative:
over-confident).
"""

from __future__ import annotations

import math

import numpy as np

from toolkit import gaussian
from toolkit.forecast import Forecast
from toolkit.metrics._checks import (
    NOMINAL_LEVELS,
    check_levels,
    check_truth,
    require_cov,
)
from toolkit.metrics._sampling import (
    SAMPLE_METRIC_SAMPLES,
    SAMPLE_SEED,
    SampleStatistics,
    sample_statistics,
    shared_k,
)

__all__ = [
    "NOMINAL_LEVELS",
    "axis_pit",
    "ellipse_pit",
    "gaussian_axis_coverage",
    "gaussian_ellipse_coverage",
    "ellipse_coverage_per_step",
    "sample_axis_coverage",
    "sample_region_coverage",
    "SampleStatistics",
    "sample_statistics",
    "expected_coverage_curve",
    "mean_absolute_calibration_error",
    "rms_calibration_error",
    "miscalibration_area",
    "signed_calibration_error",
    "CALIBRATION_SUMMARIES",
]


# ------------------------------------------------------------- Gaussian view
def axis_pit(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Level of the smallest central Gaussian interval holding the truth, per step and axis.

    ``erf(|y - mu| / (sigma sqrt 2))``: the truth lies in the central
    interval of level ``p`` exactly when this is ``<= p``; uniform on
    ``[0, 1]`` for a calibrated forecast.

    Returns
    -------
    ndarray, shape (n, horizon, 2)
    """
    truth = check_truth(forecast, truth)
    sigma = gaussian.floored_marginal_std(require_cov(forecast))
    # imported where it is used: listing predictors (every toolkit import) does not load scipy
    from scipy.special import erf

    return erf(np.abs(truth - forecast.mean) / (sigma * math.sqrt(2.0)))


def ellipse_pit(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Level of the smallest central Gaussian ellipse holding the truth, per step.

    ``1 - exp(-d^2 / 2)``, the chi-square (2 degrees of freedom) CDF of the
    squared Mahalanobis distance; uniform on ``[0, 1]`` when calibrated.

    Returns
    -------
    ndarray, shape (n, horizon)
    """
    truth = check_truth(forecast, truth)
    cov = require_cov(forecast)
    return -np.expm1(-0.5 * gaussian.mahalanobis_sq(truth - forecast.mean, cov))


def gaussian_axis_coverage(
    forecast: Forecast, truth: np.ndarray, levels: np.ndarray | None = None, axis: int | None = None
) -> np.ndarray:
    """Coverage of central Gaussian intervals per axis at each level, per window.

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)
    levels : ndarray, shape (n_levels,), optional
        Default :data:`NOMINAL_LEVELS`.
    axis : int, optional
        0 (x) or 1 (y); default both, pooled (the mean over steps and axes).

    Returns
    -------
    ndarray, shape (n, n_levels)
        Fraction of steps (and axes) covered.
    """
    lv = check_levels(levels)
    u = axis_pit(forecast, truth)
    if axis is not None:
        u = u[..., axis : axis + 1]
    return (u[..., None] <= lv).mean(axis=(1, 2))


def gaussian_ellipse_coverage(forecast: Forecast, truth: np.ndarray, levels: np.ndarray | None = None) -> np.ndarray:
    """Coverage of central Gaussian ellipses (chi-square, 2 dof) at each level, per window.

    Returns
    -------
    ndarray, shape (n, n_levels)
        Fraction of steps whose truth lies in ``d^2 <= -2 ln(1 - p)``.
    """
    lv = check_levels(levels)
    return (ellipse_pit(forecast, truth)[..., None] <= lv).mean(axis=1)


def ellipse_coverage_per_step(forecast: Forecast, truth: np.ndarray, level: float = 0.95) -> np.ndarray:
    """Whether the truth lies in the central ``level`` ellipse, per step, shape ``(n, horizon)`` (0 or 1)."""
    (lv,) = check_levels(level)
    return (ellipse_pit(forecast, truth) <= lv).astype(np.float64)


# --------------------------------------------------------------- sample view
def _sample_curves(
    forecast: Forecast, truth: np.ndarray, levels: np.ndarray | None, n_samples: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    stats = sample_statistics(forecast, truth, levels=levels, n_samples=n_samples, seed=seed, k=shared_k(n_samples))
    return stats.axis, stats.region


def sample_axis_coverage(
    forecast: Forecast,
    truth: np.ndarray,
    levels: np.ndarray | None = None,
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
    axis: int | None = None,
) -> np.ndarray:
    """Coverage of intervals between empirical sample quantiles per axis, per window.

    The truth's rank among the first ``n_samples`` samples of each axis and
    step defines its slot; the interval of level ``p`` holds the slots
    between the ``(1-p)/2`` and ``(1+p)/2`` quantiles of the rank
    distribution (see the module docstring). Gaussian forecasts are sampled
    (``n_samples`` draws, seed ``seed``).

    Returns
    -------
    ndarray, shape (n, n_levels)
        Expected fraction of steps (and axes) covered.
    """
    axis_cov, _ = _sample_curves(forecast, truth, levels, n_samples, seed)
    return axis_cov.mean(axis=1) if axis is None else axis_cov[:, axis]


def sample_region_coverage(
    forecast: Forecast,
    truth: np.ndarray,
    levels: np.ndarray | None = None,
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
) -> np.ndarray:
    """Coverage of KDE highest-density regions of the samples at each level, per window.

    At each step a Gaussian KDE (Scott's bandwidth) is fitted on the even
    samples; the truth is ranked by that density among the odd samples; the
    region of level ``p`` is the set of the densest slots of total probability
    ``p``. With one sample, both halves are that sample.

    Returns
    -------
    ndarray, shape (n, n_levels)
        Expected fraction of steps covered.
    """
    _, region_cov = _sample_curves(forecast, truth, levels, n_samples, seed)
    return region_cov


# ---------------------------------------------------------------- summaries
def expected_coverage_curve(scale: float, levels: np.ndarray | None = None, kind: str = "ellipse") -> np.ndarray:
    """Coverage of a calibrated Gaussian forecast whose covariance was multiplied by ``scale``.

    The truth's squared distance to the scaled ellipses is ``d^2 / scale``, so
    ``ellipse``: ``P(chi2_2 <= scale q_p) = 1 - (1 - p) ** scale``;
    ``axis``: ``2 Phi(sqrt(scale) z_{(1+p)/2}) - 1``.

    Returns
    -------
    ndarray, shape (n_levels,)
    """
    lv = check_levels(levels)
    if not scale > 0:
        raise ValueError(f"scale must be positive, got {scale}")
    if kind == "ellipse":
        return 1.0 - (1.0 - lv) ** scale
    if kind == "axis":
        from scipy.special import erf, ndtri

        return erf(ndtri((1.0 + lv) / 2.0) * math.sqrt(scale) / math.sqrt(2.0))
    raise ValueError(f"kind must be 'ellipse' or 'axis', got {kind!r}")


def _gap(curve: np.ndarray, levels: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    lv = check_levels(levels)
    curve = np.asarray(curve, dtype=np.float64)
    if curve.shape[-1] != lv.size:
        raise ValueError(f"curve must end with {lv.size} levels, got shape {curve.shape}")
    return curve - lv, lv


def mean_absolute_calibration_error(curve: np.ndarray, levels: np.ndarray | None = None) -> np.ndarray:
    """Mean over levels of ``|c(p) - p|``.

    Parameters
    ----------
    curve : ndarray, shape (..., n_levels)
        Coverage fractions (typically the mean over windows of a curve).
    levels : ndarray, shape (n_levels,), optional

    Returns
    -------
    ndarray, shape (...)
    """
    gap, _ = _gap(curve, levels)
    return np.abs(gap).mean(axis=-1)


def rms_calibration_error(curve: np.ndarray, levels: np.ndarray | None = None) -> np.ndarray:
    """Root of the mean over levels of ``(c(p) - p)^2``; ``(..., n_levels) -> (...)``."""
    gap, _ = _gap(curve, levels)
    return np.sqrt((gap**2).mean(axis=-1))


def miscalibration_area(curve: np.ndarray, levels: np.ndarray | None = None) -> np.ndarray:
    """Area between the coverage curve and the diagonal over ``[0, 1]``.

    The curve is linear between the levels, with ``c(0) = 0`` and
    ``c(1) = 1`` added; the area of ``|c(p) - p|`` is exact for it: a
    segment that stays on one side of the diagonal is a trapezoid, and one
    that crosses it is split at the crossing into two triangles (as
    uncertainty-toolbox does), with area ``dx (g0^2 + g1^2) / (2 (|g0| + |g1|))``
    for gaps ``g0``, ``g1`` of opposite signs at its ends. ``(..., n_levels) -> (...)``.
    """
    gap, lv = _gap(curve, levels)
    order = np.argsort(lv)
    x = np.concatenate([[0.0], lv[order], [1.0]])
    zeros = np.zeros(gap.shape[:-1] + (1,))
    g = np.concatenate([zeros, gap[..., order], zeros], axis=-1)
    g0, g1, dx = g[..., :-1], g[..., 1:], np.diff(x)
    a0, a1 = np.abs(g0), np.abs(g1)
    crossing = g0 * g1 < 0
    split = (g0**2 + g1**2) / (2.0 * np.where(crossing, a0 + a1, 1.0))
    return (np.where(crossing, split, 0.5 * (a0 + a1)) * dx).sum(axis=-1)


def signed_calibration_error(curve: np.ndarray, levels: np.ndarray | None = None) -> np.ndarray:
    """Mean over levels of ``c(p) - p``: positive under-confident, negative over-confident."""
    gap, _ = _gap(curve, levels)
    return gap.mean(axis=-1)


#: Summary name to function, in leaderboard order.
CALIBRATION_SUMMARIES = {
    "mace": mean_absolute_calibration_error,
    "rmsce": rms_calibration_error,
    "area": miscalibration_area,
    "signed": signed_calibration_error,
}
