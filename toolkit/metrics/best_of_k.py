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
``max(K, SAMPLE_METRIC_SAMPLES)`` samples per window drawn with the fixed
seed :data:`~toolkit.metrics._sampling.SAMPLE_SEED` (see
:func:`~toolkit.metrics._sampling.iter_sample_chunks`): whole paths from the
joint covariance when the forecast has one, else independent draws per step.
These are the draws every sample-view metric shares
(:func:`~toolkit.metrics._sampling.sample_statistics`), and every ``K`` of
:data:`BEST_OF_K` takes the first ``K`` of the same paths. Both are errors in
metres, lower is better; ``K = 1`` is the error of one random path.
"""

from __future__ import annotations

import numpy as np

from toolkit.forecast import Forecast
from toolkit.metrics._sampling import (
    DEFAULT_K,
    SAMPLE_METRIC_SAMPLES,
    SAMPLE_SEED,
    SELECTIONS,
    best_of_k_from_errors,
    sample_statistics,
)

__all__ = ["DEFAULT_K", "BEST_OF_K", "SELECTIONS", "best_of_k", "min_ade_k", "min_fde_k"]

#: The ``K`` of the leaderboard's best-of-K columns (``min_ade_1``, ``min_fde_1``, ``min_ade_5``, ...).
BEST_OF_K = (1, 5, DEFAULT_K)


def best_of_k(
    forecast: Forecast,
    truth: np.ndarray,
    k: int = DEFAULT_K,
    seed: int = SAMPLE_SEED,
    selection: str = "joint",
) -> tuple[np.ndarray, np.ndarray]:
    """Best-of-K ADE and FDE per window.

    Every ``K <= DEFAULT_K`` is read from the errors of the first
    ``DEFAULT_K`` paths of the pass the leaderboard's columns share.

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
    kept = max(int(k), DEFAULT_K)
    stats = sample_statistics(forecast, truth, n_samples=max(kept, SAMPLE_METRIC_SAMPLES), seed=int(seed), k=kept)
    ade, fde = stats.sample_errors
    return best_of_k_from_errors(ade[:, : int(k)], fde[:, : int(k)])[selection]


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
