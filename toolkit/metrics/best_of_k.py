"""Best-of-K displacement errors (``minADE_K`` and ``minFDE_K``).

Our rule (``selection="joint"``, the default): per window, the sample with the
smallest ADE among ``K`` is chosen, and that same sample gives both numbers,
so that ``min_fde_k`` is the final error of the best trajectory. Ties go to
the lowest sample index.

The other rule found in public code (``selection="independent"``) takes the
minimum ADE and the minimum FDE over samples separately; its ``min_fde_k``
is never larger than ours and may come from a different sample.

Sample forecasts use their first ``K`` samples (all of them when they hold
fewer); Gaussian forecasts use the first ``K`` of the
``max(K, SAMPLE_METRIC_SAMPLES)`` independent samples per window drawn with
the fixed seed :data:`~toolkit.metrics._sampling.SAMPLE_SEED` (see
:func:`~toolkit.metrics._sampling.iter_sample_chunks`), the draws every
sample-view metric shares (:func:`~toolkit.metrics._sampling.sample_statistics`).
Both are errors in metres, lower is better.
"""

from __future__ import annotations

import numpy as np

from toolkit.forecast import Forecast
from toolkit.metrics._sampling import (
    DEFAULT_K,
    SAMPLE_METRIC_SAMPLES,
    SAMPLE_SEED,
    SELECTIONS,
    sample_statistics,
)

__all__ = ["DEFAULT_K", "SELECTIONS", "best_of_k", "min_ade_k", "min_fde_k"]


def best_of_k(
    forecast: Forecast,
    truth: np.ndarray,
    k: int = DEFAULT_K,
    seed: int = SAMPLE_SEED,
    selection: str = "joint",
) -> tuple[np.ndarray, np.ndarray]:
    """Best-of-K ADE and FDE per window.

    Parameters
    ----------
    forecast : Forecast
        With samples, or a covariance to draw them from.
    truth : ndarray, shape (n, horizon, 2)
    k : int
        Samples considered.
    seed : int
        Seed of the draws of a Gaussian forecast.
    selection : {"joint", "independent"}
        See the module docstring.

    Returns
    -------
    min_ade : ndarray, shape (n,)
    min_fde : ndarray, shape (n,)
    """
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    stats = sample_statistics(
        forecast, truth, n_samples=max(int(k), SAMPLE_METRIC_SAMPLES), seed=int(seed), k=int(k)
    )
    return stats.best_of_k[selection]


def min_ade_k(
    forecast: Forecast, truth: np.ndarray, k: int = DEFAULT_K, seed: int = SAMPLE_SEED, selection: str = "joint"
) -> np.ndarray:
    """Best-of-K average displacement error per window, shape ``(n,)``, metres."""
    return best_of_k(forecast, truth, k, seed, selection)[0]


def min_fde_k(
    forecast: Forecast, truth: np.ndarray, k: int = DEFAULT_K, seed: int = SAMPLE_SEED, selection: str = "joint"
) -> np.ndarray:
    """Best-of-K final displacement error per window, shape ``(n,)``, metres (same sample as ADE by default)."""
    return best_of_k(forecast, truth, k, seed, selection)[1]
