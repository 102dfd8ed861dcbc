"""The sample engine: how metrics draw samples, and the one pass that every sample-view metric shares.

Metrics that need samples draw them from a Gaussian forecast with fixed seeds
(:data:`SAMPLE_SEED`), so that a run is reproducible: :func:`iter_sample_chunks`
draws :data:`SAMPLE_METRIC_SAMPLES` independent samples per window with
:meth:`~toolkit.forecast.Forecast.draw_samples` (whole paths from the joint
covariance when the forecast has one, else independent draws per step), in chunks of
:data:`SAMPLE_CHUNK` windows, chunk ``i`` with the seed
``SeedSequence([seed, i])`` (:func:`chunk_seed`). Sample forecasts give their
own first samples instead.

:func:`sample_statistics` computes, in one pass over those draws, the sample
coverage curves (:mod:`toolkit.metrics.calibration`), the energy score
(:mod:`toolkit.metrics.scores`) and the best-of-K errors
(:mod:`toolkit.metrics.best_of_k`), and keeps the result in :data:`MEMO`
while the forecast and the truth live, so that the leaderboard's columns
computed from it cost one pass and see the same draws.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from toolkit._memo import IdentityMemo
from toolkit.forecast import Forecast
from toolkit.gaussian import eigen_factor, symmetrise
from toolkit.metrics._checks import check_levels, check_truth
from toolkit.metrics._kde import gaussian_kde_logpdf

__all__ = [
    "SAMPLE_METRIC_SAMPLES",
    "SAMPLE_SEED",
    "SAMPLE_CHUNK",
    "DEFAULT_K",
    "SELECTIONS",
    "MEMO",
    "IdentityMemo",
    "chunk_seed",
    "iter_sample_chunks",
    "joint_eigen",
    "energy_from_samples",
    "window_blocks",
    "sample_errors",
    "best_of_k_from_errors",
    "SampleStatistics",
    "sample_statistics",
    "kept_sample_statistics",
    "shared_k",
]

#: Samples per window of the sample-view metrics other than the KDE NLL and the CRPS: the energy
#: score, the sample coverage curves and best-of-K (first ones of a sample forecast; draws of a
#: Gaussian one, shared by those metrics).
SAMPLE_METRIC_SAMPLES = 32
#: Default seed of every draw from a Gaussian forecast made by a metric.
SAMPLE_SEED = 0
#: Windows per chunk when metrics draw samples (the draws depend on it; see :func:`iter_sample_chunks`).
SAMPLE_CHUNK = 256
#: Number of samples of the best-of-K errors (the literature's 20).
DEFAULT_K = 20
#: Selection rules of the best-of-K errors (see :mod:`toolkit.metrics.best_of_k`).
SELECTIONS = ("joint", "independent")


# --------------------------------------------------------------- memoisation
#: The memo of :func:`sample_statistics` and the other one-pass summaries.
MEMO = IdentityMemo()
#: The draws of the last Gaussian forecasts (:func:`iter_sample_chunks`): every sample metric, the
#: scene metrics and the ranks see the same draws, drawn (and their covariances factored) once.
DRAWS = IdentityMemo(size=2)
#: Eigendecompositions of the last forecasts' joint covariances (:func:`joint_eigen`).
EIGEN = IdentityMemo(size=2)
#: Windows whose joint covariances :func:`joint_eigen` decomposes at once.
EIGEN_CHUNK = 1024


def joint_eigen(forecast: Forecast) -> tuple[np.ndarray, np.ndarray]:
    """``np.linalg.eigh(symmetrise(forecast.joint_cov))`` of every window, kept while the forecast lives.

    LAPACK decomposes each matrix on its own, so a window's eigenvalues and
    eigenvectors are those of any call on a batch holding it: the draws of
    whole paths (:func:`iter_sample_chunks`) and the path Mahalanobis
    distance (:func:`toolkit.metrics.trajectory.path_mahalanobis_sq`) share
    one decomposition. Read-only.

    Returns
    -------
    eigval : ndarray, shape (n, 2 horizon)
    eigvec : ndarray, shape (n, 2 horizon, 2 horizon)

    Raises
    ------
    ValueError
        For a forecast without a joint covariance.
    """
    if forecast.joint_cov is None:
        raise ValueError("joint_eigen needs a forecast with a joint covariance")
    return EIGEN.get((forecast,), (), lambda: _joint_eigen(forecast.joint_cov))


def _joint_eigen(joint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n, d = joint.shape[0], joint.shape[-1]
    eigval, eigvec = np.empty((n, d)), np.empty((n, d, d))
    for start in range(0, n, EIGEN_CHUNK):
        sl = slice(start, start + EIGEN_CHUNK)
        eigval[sl], eigvec[sl] = np.linalg.eigh(symmetrise(joint[sl]))
    eigval.setflags(write=False)
    eigvec.setflags(write=False)
    return eigval, eigvec


# ------------------------------------------------------------------ sampling
def chunk_seed(seed: int, chunk_index: int) -> int:
    """The seed of one chunk of windows: ``SeedSequence([seed, chunk_index])`` as an int."""
    return int(np.random.SeedSequence([int(seed), int(chunk_index)]).generate_state(1)[0])


def iter_sample_chunks(
    forecast: Forecast, truth: np.ndarray, n_samples: int, seed: int = SAMPLE_SEED, chunk: int = SAMPLE_CHUNK
) -> Iterator[tuple[slice, np.ndarray, np.ndarray]]:
    """Samples of a forecast, chunk by chunk of windows.

    A sample forecast gives its first ``n_samples`` samples (all of them when
    it holds fewer); a Gaussian forecast draws ``n_samples`` samples per
    window with :meth:`~toolkit.forecast.Forecast.draw_samples` (whole paths
    from its joint covariance when it has one, else independently per step),
    chunk ``i`` of
    ``chunk`` windows with the seed :func:`chunk_seed` ``(seed, i)``. The
    draws are kept (:data:`DRAWS`) while the forecast lives, read-only, and
    given again to the next caller with the same arguments.

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)
    n_samples : int
    seed : int
    chunk : int
        Windows per chunk.

    Yields
    ------
    window_slice : slice
    samples : ndarray, shape (c, n_samples, horizon, 2)
    truth : ndarray, shape (c, horizon, 2)

    Raises
    ------
    ValueError
        When ``n_samples < 1`` or the forecast is deterministic.
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    if forecast.samples is None and forecast.cov is None:
        raise ValueError("this metric needs a probabilistic forecast (cov or samples)")
    if forecast.samples is not None:
        for start in range(0, forecast.n, chunk):
            sl = slice(start, min(start + chunk, forecast.n))
            yield sl, forecast.samples[sl, :n_samples], truth[sl]
        return
    draws = DRAWS.get((forecast,), (int(n_samples), int(seed), int(chunk)),
                      lambda: list(_draw_chunks(forecast, n_samples, seed, chunk)))
    for sl, samples in draws:
        yield sl, samples, truth[sl]


def _draw_chunks(forecast: Forecast, n_samples: int, seed: int, chunk: int) -> Iterator[tuple[slice, np.ndarray]]:
    """The draws of a Gaussian forecast, chunk ``i`` with the seed :func:`chunk_seed` ``(seed, i)``."""
    eigen = None if forecast.joint_cov is None else joint_eigen(forecast)
    for i, start in enumerate(range(0, forecast.n, chunk)):
        sl = slice(start, min(start + chunk, forecast.n))
        part = Forecast(mean=forecast.mean[sl], cov=forecast.cov[sl])
        if eigen is None:
            samples = part.draw_samples(n_samples, chunk_seed(seed, i))
        else:  # the chunk's draw_samples, its joint covariances' factor taken from the shared decomposition
            samples = part.draw_paths(eigen_factor(eigen[0][sl], eigen[1][sl]), n_samples, chunk_seed(seed, i))
        samples.setflags(write=False)  # shared by every consumer of the memo
        yield sl, samples


# ------------------------------------------------------- kernels of the pass
#: Windows whose energy scores :func:`energy_from_samples` computes at once (so that its arrays stay in cache).
ENERGY_WINDOWS = 64


def window_blocks(n: int, size: int) -> Iterator[slice]:
    """Slices of ``size`` windows over ``0 .. n``, the last one longer rather than one of a single window.

    A computation done block by block gives each window the numbers it gets
    over the whole array only when no block's layout differs from the
    whole's: numpy drops an axis of length one, which can turn a reduction
    along a strided axis into one along a contiguous axis (another order of
    the sums), so a block of one window is only ever the whole.
    """
    size = max(int(size), 2)
    start = 0
    while start < n:
        stop = min(start + size, n)
        if n - stop == 1:
            stop = n
        yield slice(start, stop)
        start = stop


def energy_from_samples(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Fair energy score per step of sampled paths.

    The pair term runs over cyclic shifts of the sample index, in float32:
    shifts ``1 .. floor((m-1)/2)`` meet every unordered pair once, and for
    even ``m`` the shift ``m/2`` meets each of its pairs twice (weight 1/2).

    Parameters
    ----------
    samples : ndarray, shape (c, m, horizon, 2)
    truth : ndarray, shape (c, horizon, 2)

    Returns
    -------
    ndarray, shape (c, horizon)
    """
    out = np.empty(samples.shape[:1] + samples.shape[2:3])
    for sl in window_blocks(samples.shape[0], ENERGY_WINDOWS):  # the whole's sums, in cache
        out[sl] = _energy_block(samples[sl], truth[sl])
    return out


def _energy_block(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    x = np.moveaxis(samples, 1, -1)  # (c, horizon, 2, m)
    m = x.shape[-1]
    d0 = x[:, :, 0] - truth[:, :, 0, None]
    d1 = x[:, :, 1] - truth[:, :, 1, None]
    first = np.sqrt(d0 * d0 + d1 * d1).mean(axis=-1)
    if m < 2:
        return first
    x0 = np.ascontiguousarray(x[:, :, 0], dtype=np.float32)
    x1 = np.ascontiguousarray(x[:, :, 1], dtype=np.float32)
    xx0 = np.concatenate([x0, x0], axis=-1)
    xx1 = np.concatenate([x1, x1], axis=-1)
    pair_sum = np.zeros(first.shape)
    d0 = np.empty_like(x0)
    d1 = np.empty_like(x1)
    for shift in range(1, m // 2 + 1):
        np.subtract(xx0[..., shift : shift + m], x0, out=d0)
        np.subtract(xx1[..., shift : shift + m], x1, out=d1)
        np.multiply(d0, d0, out=d0)
        np.multiply(d1, d1, out=d1)
        d0 += d1
        np.sqrt(d0, out=d0)
        weight = 0.5 if 2 * shift == m else 1.0
        pair_sum += weight * d0.sum(axis=-1, dtype=np.float64)
    return first - pair_sum / (m * (m - 1))


def sample_errors(samples: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ADE and FDE of each sampled path.

    Parameters
    ----------
    samples : ndarray, shape (c, k, horizon, 2)
    truth : ndarray, shape (c, horizon, 2)

    Returns
    -------
    ade, fde : ndarray, shape (c, k)
    """
    dist = np.linalg.norm(samples - truth[:, None], axis=-1)  # (c, k, h)
    return dist.mean(axis=2), dist[:, :, -1]


def best_of_k_from_errors(ade: np.ndarray, fde: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Best-of-K errors under both selection rules of :data:`SELECTIONS`, from each path's errors.

    Parameters
    ----------
    ade, fde : ndarray, shape (c, k)
        Of the ``k`` paths considered (ties go to the lowest index).

    Returns
    -------
    dict
        Rule to ``(min_ade, min_fde)``, each ``(c,)``.
    """
    best = np.argmin(ade, axis=1)
    rows = np.arange(len(best))
    return {
        "joint": (ade[rows, best], fde[rows, best]),
        "independent": (ade.min(axis=1), fde.min(axis=1)),
    }


def _slot_coverage(lower: np.ndarray, upper: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Share of the rank slot ``[lower, upper]`` inside ``[lo, hi]`` (broadcast)."""
    overlap = np.clip(np.minimum(upper, hi) - np.maximum(lower, lo), 0.0, None)
    return overlap / (upper - lower)


def _axis_slots(samples: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rank slot of the truth among samples per axis; ``samples (c, h, m, 2)``, ``y (c, h, 2)``."""
    m = samples.shape[2]
    below = (samples < y[:, :, None, :]).sum(axis=2)
    ties = (samples == y[:, :, None, :]).sum(axis=2)
    return below / (m + 1.0), (below + ties + 1.0) / (m + 1.0)


def _region_slots(samples: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rank slot of the truth's KDE density among held-out samples; ``(c, h, m, 2)``, ``(c, h, 2)``."""
    m = samples.shape[2]
    if m >= 2:
        fit, rank = samples[:, :, 0::2], samples[:, :, 1::2]
    else:
        fit, rank = samples, samples
    points = np.concatenate([rank, y[:, :, None, :]], axis=2)
    log_density = gaussian_kde_logpdf(fit, points, dtype=np.float32)
    at_rank, at_truth = log_density[..., :-1], log_density[..., -1:]
    k = rank.shape[2]
    denser = (at_rank > at_truth).sum(axis=-1)
    ties = (at_rank == at_truth).sum(axis=-1)
    return denser / (k + 1.0), (denser + ties + 1.0) / (k + 1.0)


# ------------------------------------------------------------- the one pass
@dataclass(frozen=True)
class SampleStatistics:
    """Every sample-view statistic of a forecast, from one pass over its samples.

    Parameters
    ----------
    axis : ndarray, shape (n, 2, n_levels)
        Expected coverage of the sample-quantile intervals per axis at each
        level, mean over steps (see :mod:`toolkit.metrics.calibration`).
    region : ndarray, shape (n, n_levels)
        Expected coverage of the KDE highest-density regions, mean over steps.
    energy : ndarray, shape (n,)
        Fair energy score, mean over steps (metres).
    best_of_k : mapping or None
        Selection rule (:data:`SELECTIONS`) to ``(min_ade, min_fde)``, each
        ``(n,)``, over the first ``k`` samples; ``None`` when ``k`` was not asked.
    sample_errors : tuple of ndarray or None
        ADE and FDE ``(n, k')`` of each of the first ``k' = k`` samples (all
        of them when a sample forecast holds fewer), from which best-of-K of
        any ``K <= k`` follows (:func:`best_of_k_from_errors` on the first
        ``K`` columns); ``None`` when ``k`` was not asked.
    """

    axis: np.ndarray
    region: np.ndarray
    energy: np.ndarray
    best_of_k: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None
    sample_errors: tuple[np.ndarray, np.ndarray] | None = None


def shared_k(n_samples: int) -> int | None:
    """The ``k`` of the leaderboard's shared pass: :data:`DEFAULT_K` when ``n_samples`` allows it, else ``None``.

    The coverage curves and the energy score ask :func:`sample_statistics`
    for the best-of-K errors too, so that one pass serves every column.
    """
    return DEFAULT_K if n_samples >= DEFAULT_K else None


def sample_statistics(
    forecast: Forecast,
    truth: np.ndarray,
    *,
    levels: np.ndarray | None = None,
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
    k: int | None = None,
) -> SampleStatistics:
    """Every sample-view statistic from one pass over the samples.

    The sample curves, the energy score and the best-of-K errors of a
    Gaussian forecast all use the same draws (the first ``k`` of the
    ``n_samples`` drawn per window for best-of-K), drawn once; the result is
    kept while ``forecast`` and ``truth`` live (:data:`MEMO`), so that the
    leaderboard's columns computed from it cost one pass.

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)
    levels : ndarray, shape (n_levels,), optional
        Default :data:`~toolkit.metrics._checks.NOMINAL_LEVELS`.
    n_samples : int
        Samples per window (first ones of a sample forecast; draws of a Gaussian one).
    seed : int
    k : int, optional
        Samples of the best-of-K errors; ``None`` skips them; at most ``n_samples``.

    Returns
    -------
    SampleStatistics

    Raises
    ------
    ValueError
        For bad ``levels``, ``k`` outside ``1..n_samples``, a truth of the
        wrong shape or a deterministic forecast.
    """
    lv = check_levels(levels)
    if k is not None and not 1 <= k <= n_samples:
        raise ValueError(f"k must lie in 1..n_samples={n_samples}, got {k}")
    return MEMO.get((forecast, truth), _statistics_key(lv, n_samples, seed, k),
                    lambda: _sample_statistics(forecast, truth, lv, int(n_samples), int(seed), k))


def kept_sample_statistics(
    forecast: Forecast,
    truth: np.ndarray,
    *,
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
    k: int | None = None,
) -> SampleStatistics | None:
    """:func:`sample_statistics` (at the nominal levels) when it is kept for these live objects, else ``None``.

    For a metric that needs only a part of the pass (each sampled path's
    errors): it reads them from the pass when the leaderboard made it, and
    otherwise computes its part alone rather than the whole pass.
    """
    return MEMO.peek((forecast, truth), _statistics_key(check_levels(None), n_samples, seed, k))


def _statistics_key(levels: np.ndarray, n_samples: int, seed: int, k: int | None) -> tuple:
    return ("sample_statistics", tuple(levels.tolist()), int(n_samples), int(seed), k)


def _sample_statistics(
    forecast: Forecast, truth: np.ndarray, levels: np.ndarray, n_samples: int, seed: int, k: int | None
) -> SampleStatistics:
    truth = check_truth(forecast, truth)
    n, L = forecast.n, levels.size
    axis_cov = np.empty((n, 2, L))
    region_cov = np.empty((n, L))
    energy = np.empty(n)
    width = min(k or 0, n_samples if forecast.samples is None else forecast.samples.shape[1])
    errors = (np.empty((n, width)), np.empty((n, width)))
    lo, hi = (1.0 - levels) / 2.0, (1.0 + levels) / 2.0
    for sl, samples, y in iter_sample_chunks(forecast, truth, n_samples, seed):
        energy[sl] = energy_from_samples(samples, y).mean(axis=1)
        if k is not None:
            errors[0][sl], errors[1][sl] = sample_errors(samples[:, :k], y)
        x = np.moveaxis(samples, 1, 2)  # (c, h, m, 2)
        a, b = _axis_slots(x, y)
        ax = _slot_coverage(a[..., None], b[..., None], lo, hi)  # (c, h, 2, L)
        a, b = _region_slots(x, y)
        rg = np.clip((levels - a[..., None]) / (b - a)[..., None], 0.0, 1.0)  # (c, h, L)
        axis_cov[sl], region_cov[sl] = ax.mean(axis=1), rg.mean(axis=1)
    if k is None:
        return SampleStatistics(axis=axis_cov, region=region_cov, energy=energy)
    return SampleStatistics(axis=axis_cov, region=region_cov, energy=energy,
                            best_of_k=best_of_k_from_errors(*errors), sample_errors=errors)
