"""Trajectory-level metrics: scores and coverage of the whole future path.

The per-step metrics elsewhere look at one future position at a time and so
cannot tell a forecast that knows how its steps move together from one that
does not. The metrics here treat a window's future as one vector of
``2 horizon`` components, step-major ``[x_1, y_1, x_2, y_2, ...]`` (the
ordering of :attr:`toolkit.forecast.Forecast.joint_cov`):

* :func:`path_coverage` -- whether the whole true path lies in the forecast's
  central region of level 0.95 (per window, a fraction; the leaderboard
  shows percent);
* :func:`path_energy_score` -- the energy score of the path vector (metres);
* :func:`variogram_score` -- the variogram score of order ``p`` over the
  path's components (Scheibler & Schlather 2015), sensitive to the
  dependence between steps and axes;
* :func:`multivariate_rank_histogram` -- counts of the truth's multivariate
  rank among sampled paths (average-rank or band-depth pre-rank,
  Thorarinsdottir et al. 2016); flat when calibrated. Not a leaderboard
  column: a diagnostic with a figure
  (:func:`toolkit.reporting.plots.rank_histogram`).

Gaussian forecasts and sample forecasts
---------------------------------------
:func:`path_coverage` of a Gaussian forecast is exact: the truth's squared
Mahalanobis distance under the path covariance
(:meth:`~toolkit.forecast.Forecast.path_cov`: the joint covariance, or the
block-diagonal one of independent steps when the forecast has per-step
covariances only) against the chi-square quantile with ``2 horizon``
degrees of freedom. A sample forecast has no density to threshold, so its
region is a highest-density region by rank, with a *distance-based*
pre-rank: the samples are split in two halves (even and odd indices); each
path of the second half, and the truth, is scored by its mean Euclidean
distance (over the ``2 horizon`` vector) to the paths of the first half,
smaller meaning more central; the truth's rank among the second half's scores
falls in a slot, and the window's value is the expected coverage of that
slot by the central slots of total probability 0.95 (as for
:func:`~toolkit.metrics.calibration.sample_region_coverage`). Conditional on
the first half, the truth and the second half are exchangeable when the
forecast is calibrated, so the coverage is exactly nominal in expectation
whatever the number of samples; a kernel density estimate in 24 dimensions
from 16 paths would give no better ordering.

The energy and variogram scores use samples for every forecast: the
forecast's own, or :data:`~toolkit.metrics._sampling.SAMPLE_METRIC_SAMPLES`
draws of a Gaussian one with the fixed seed
:data:`~toolkit.metrics._sampling.SAMPLE_SEED` (whole paths from the joint
covariance, or independent steps; the same draws as the other sample-view
metrics, see :func:`~toolkit.metrics._sampling.iter_sample_chunks`). All of
them come from one pass, :func:`path_statistics`.
"""

from __future__ import annotations

import numpy as np

from toolkit.forecast import Forecast
from toolkit.gaussian import block_diagonal_joint, symmetrise
from toolkit.metrics._checks import check_truth
from toolkit.metrics._sampling import (
    MEMO,
    SAMPLE_METRIC_SAMPLES,
    SAMPLE_SEED,
    iter_sample_chunks,
    joint_eigen,
    window_blocks,
)

__all__ = [
    "PATH_LEVEL",
    "VARIOGRAM_ORDER",
    "PRE_RANKS",
    "path_mahalanobis_sq",
    "path_coverage",
    "path_energy_score",
    "variogram_score",
    "path_statistics",
    "multivariate_ranks",
    "multivariate_rank_histogram",
]

#: Nominal level of :func:`path_coverage`.
PATH_LEVEL = 0.95
#: Default order ``p`` of :func:`variogram_score`.
VARIOGRAM_ORDER = 0.5
#: Pre-rank functions of :func:`multivariate_ranks`.
PRE_RANKS = ("average", "band_depth")
#: Eigenvalue floor (m^2) of path covariances when inverting them.
PATH_VARIANCE_FLOOR = 1e-12


def _flat(paths: np.ndarray) -> np.ndarray:
    """``(..., horizon, 2)`` paths as ``(..., 2 horizon)`` step-major vectors."""
    return paths.reshape(paths.shape[:-2] + (-1,))


# ---------------------------------------------------------------- Gaussian
def path_mahalanobis_sq(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of the true path under the path covariance, per window.

    ``r^T C^-1 r`` with ``r`` the step-major residual ``(2 horizon,)`` and
    ``C`` :meth:`~toolkit.forecast.Forecast.path_cov`; eigenvalues of ``C``
    below :data:`PATH_VARIANCE_FLOOR` are raised to it.

    Parameters
    ----------
    forecast : Forecast
        With a covariance.
    truth : ndarray, shape (n, horizon, 2)

    Returns
    -------
    ndarray, shape (n,)
    """
    truth = check_truth(forecast, truth)
    if forecast.cov is None:
        raise ValueError("path_mahalanobis_sq needs a probabilistic forecast (cov or samples)")
    residual = _flat(truth - forecast.mean)
    out = np.empty(forecast.n)
    step = 1024
    for start in range(0, forecast.n, step):
        sl = slice(start, start + step)
        if forecast.joint_cov is not None:  # the decomposition the draws share
            eigval, eigvec = (a[sl] for a in joint_eigen(forecast))
        else:
            eigval, eigvec = np.linalg.eigh(symmetrise(block_diagonal_joint(forecast.cov[sl])))
        proj = np.einsum("nij,ni->nj", eigvec, residual[sl])
        out[sl] = (proj**2 / np.maximum(eigval, PATH_VARIANCE_FLOOR)).sum(axis=1)
    return out


# ------------------------------------------------------------ sample view
#: Windows whose variogram terms are computed at once (32 sample paths of 24 components: 2.3 MB, in cache).
_VARIO_WINDOWS = 32


def _pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances ``(c, p, q)`` between rows of ``a (c, p, d)`` and ``b (c, q, d)``."""
    d2 = (a**2).sum(-1)[:, :, None] + (b**2).sum(-1)[:, None, :] - 2.0 * a @ np.swapaxes(b, -1, -2)
    return np.sqrt(np.clip(d2, 0.0, None))


def _energy(paths: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fair energy score of ``(c, m, d)`` sample vectors at ``(c, d)``; ``(c,)``."""
    m = paths.shape[1]
    first = np.linalg.norm(paths - y[:, None], axis=-1).mean(axis=1)
    if m < 2:
        return first
    centred = paths - paths.mean(axis=1, keepdims=True)  # distances are shift-invariant; fewer cancellations
    pairs = _pairwise_distances(centred, centred).sum(axis=(1, 2))
    return first - pairs / (2.0 * m * (m - 1))


def _variogram(paths: np.ndarray, y: np.ndarray, p: float) -> np.ndarray:
    """Variogram score of order ``p`` of ``(c, m, d)`` sample vectors at ``(c, d)``; ``(c,)``.

    The sum over ordered pairs is twice the sum over the pairs ``i < j`` (a
    pair and its mirror score alike; ``i == j`` scores 0), which is what is computed.
    """
    def vario(v: np.ndarray) -> np.ndarray:
        gaps = _pair_gaps(v)
        return np.sqrt(gaps) if p == 0.5 else gaps ** p

    out = np.empty(paths.shape[0])
    for sl in window_blocks(paths.shape[0], _VARIO_WINDOWS):  # the whole's sums, in cache
        out[sl] = 2.0 * ((vario(paths[sl]).mean(axis=1) - vario(y[sl])) ** 2).sum(axis=1)
    return out


def _pair_gaps(v: np.ndarray) -> np.ndarray:
    """``|v_i - v_j|`` over the pairs ``i < j`` of the last axis, in the order of ``np.triu_indices``: ``(..., P)``.

    Computed row by row of the pairs over contiguous copies of the coordinates
    (three times faster than gathering both ends of every pair), and laid out
    pairs outermost, as ``v[..., first] - v[..., second]`` lays out its result,
    so that the means and sums over it add the same numbers in the same order.
    """
    d = v.shape[-1]
    rows = np.ascontiguousarray(np.moveaxis(v, -1, 0)).reshape(d, -1)
    gaps = np.empty((d * (d - 1) // 2, rows.shape[1]))
    at = 0
    for i in range(d - 1):
        np.subtract(rows[i], rows[i + 1:], out=gaps[at: at + d - 1 - i])
        at += d - 1 - i
    np.abs(gaps, out=gaps)
    return np.moveaxis(gaps.reshape(gaps.shape[0], *v.shape[:-1]), 0, -1)


def _central_slots(paths: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rank slot ``[lower, upper]`` ``(c,)`` of the truth's distance-based pre-rank (see the module docstring)."""
    m = paths.shape[1]
    fit, rank = (paths[:, 0::2], paths[:, 1::2]) if m >= 2 else (paths, paths)
    points = np.concatenate([rank, y[:, None]], axis=1)
    score = _pairwise_distances(points, fit).mean(axis=2)  # (c, k + 1)
    at_rank, at_truth = score[:, :-1], score[:, -1:]
    k = rank.shape[1]
    closer = (at_rank < at_truth).sum(axis=1)
    ties = (at_rank == at_truth).sum(axis=1)
    return closer / (k + 1.0), (closer + ties + 1.0) / (k + 1.0)


def path_statistics(
    forecast: Forecast,
    truth: np.ndarray,
    *,
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
    p: float = VARIOGRAM_ORDER,
    level: float = PATH_LEVEL,
) -> dict[str, np.ndarray]:
    """Every sample-based trajectory statistic from one pass over the sample paths.

    Kept while ``forecast`` and ``truth`` live, so that the columns computed
    from it cost one pass.

    Parameters
    ----------
    forecast : Forecast
        Probabilistic.
    truth : ndarray, shape (n, horizon, 2)
    n_samples : int
        Samples per window (first ones of a sample forecast; draws of a Gaussian one).
    seed : int
    p : float
        Order of the variogram score, ``> 0``.
    level : float
        Level of the sample coverage, in ``(0, 1)``.

    Returns
    -------
    dict
        ``energy`` ``(n,)`` (m), ``variogram`` ``(n,)``, ``sample_coverage``
        ``(n,)`` (expected coverage of the distance-ranked region of ``level``).
    """
    if not p > 0:
        raise ValueError(f"variogram order p must be positive, got {p!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    key = ("path_statistics", int(n_samples), int(seed), float(p), float(level))
    return MEMO.get((forecast, truth), key, lambda: _path_statistics(forecast, truth, n_samples, seed, p, level))


def _path_statistics(
    forecast: Forecast, truth: np.ndarray, n_samples: int, seed: int, p: float, level: float
) -> dict[str, np.ndarray]:
    truth = check_truth(forecast, truth)
    n = forecast.n
    out = {name: np.empty(n) for name in ("energy", "variogram", "sample_coverage")}
    for sl, samples, y in iter_sample_chunks(forecast, truth, int(n_samples), int(seed)):
        paths, target = _flat(samples), _flat(y)
        out["energy"][sl] = _energy(paths, target)
        out["variogram"][sl] = _variogram(paths, target, p)
        lower, upper = _central_slots(paths, target)
        out["sample_coverage"][sl] = np.clip((level - lower) / (upper - lower), 0.0, 1.0)
    return out


def path_coverage(
    forecast: Forecast,
    truth: np.ndarray,
    level: float = PATH_LEVEL,
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
) -> np.ndarray:
    """Whether the whole true path lies in the forecast's central region of ``level``, per window.

    Gaussian forecasts: ``d^2 <= chi2_{2 horizon}^{-1}(level)`` with ``d^2``
    from :func:`path_mahalanobis_sq` (0 or 1). Sample forecasts: the expected
    coverage of the distance-ranked region (see the module docstring), in
    ``[0, 1]``.

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)
    level : float
    n_samples, seed : int
        Samples of a sample forecast used.

    Returns
    -------
    ndarray, shape (n,)
        Fractions; the mean over windows is the coverage.
    """
    if forecast.samples is not None:
        return path_statistics(forecast, truth, n_samples=n_samples, seed=seed, level=level)["sample_coverage"]
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    # the chi-square quantile with 2 horizon dof, through scipy.special (scipy.stats costs 0.4 s to import),
    # imported here: listing predictors (every toolkit import) does not load scipy
    from scipy.special import gammaincinv

    threshold = 2.0 * gammaincinv(forecast.horizon, level)
    return (path_mahalanobis_sq(forecast, truth) <= threshold).astype(np.float64)


def path_energy_score(
    forecast: Forecast, truth: np.ndarray, n_samples: int = SAMPLE_METRIC_SAMPLES, seed: int = SAMPLE_SEED
) -> np.ndarray:
    """Energy score of the whole path, fair estimator, per window, shape ``(n,)``, metres.

    ``mean_i ||x_i - y|| - sum_{i != j} ||x_i - x_j|| / (2 m (m - 1))`` with
    ``||.||`` the Euclidean norm over the ``2 horizon`` components of the path
    (unlike :func:`~toolkit.metrics.scores.energy_score`, which scores each
    step's 2-D position separately and so sees only the per-step marginals).
    """
    return path_statistics(forecast, truth, n_samples=n_samples, seed=seed)["energy"]


def variogram_score(
    forecast: Forecast,
    truth: np.ndarray,
    p: float = VARIOGRAM_ORDER,
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
) -> np.ndarray:
    """Variogram score of order ``p`` over the path's components, per window, shape ``(n,)``.

    ``sum_{i, j} (|y_i - y_j|^p - mean_m |x_{m,i} - x_{m,j}|^p)^2`` over all
    ordered pairs of the ``2 horizon`` components (unit weights; as
    ``scoringrules.variogram_score``), with the expectation estimated from
    the sample paths. Units m^(2p) (m for the default ``p = 0.5``); lower is
    better.
    """
    return path_statistics(forecast, truth, n_samples=n_samples, seed=seed, p=p)["variogram"]


# ---------------------------------------------------------- rank histogram
def _pre_ranks(vectors: np.ndarray, kind: str) -> np.ndarray:
    """Pre-rank of each of ``(c, m + 1, d)`` vectors among the ``m + 1`` of its window; ``(c, m + 1)``.

    With ``M = m + 1`` vectors and ``r`` a vector's rank (1 .. M) in one
    component: ``average``, the mean of ``r`` over components;
    ``band_depth``, the mean of ``(M - r)(r - 1)`` over components (the
    share of pairs of vectors whose band contains it; large for central
    vectors). Ties of components are broken by order (continuous values
    have none).
    """
    # sorted along the last axis of a copy with the vectors last: each component's values in the same order, so
    # the same sort and the same tie-breaking; the means over components sum integers, exact in any order
    order = np.ascontiguousarray(np.swapaxes(vectors, 1, 2)).argsort(axis=-1)  # (c, d, M)
    ranks = np.empty(order.shape, dtype=np.float64)  # the inverse permutation, 1-based: argsort of ``order``
    np.put_along_axis(ranks, order, np.arange(1.0, order.shape[-1] + 1.0)[None, None, :], axis=-1)
    if kind == "average":
        return ranks.mean(axis=1)
    size = vectors.shape[1]
    return ((size - ranks) * (ranks - 1.0)).mean(axis=1)


def multivariate_ranks(
    forecast: Forecast,
    truth: np.ndarray,
    pre_rank: str = "average",
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
) -> np.ndarray:
    """Multivariate rank of the true path among the sample paths, per window.

    The truth and the ``m`` sample paths (``2 horizon`` components each) get
    a pre-rank (:data:`PRE_RANKS`); the truth's rank is one plus the number
    of sample paths with a smaller pre-rank, ties broken uniformly at random
    (seeded with ``seed``). When the forecast is calibrated the rank is
    uniform on ``1 .. m + 1``.

    Parameters
    ----------
    forecast : Forecast
        Probabilistic (samples, or a covariance to draw them from).
    truth : ndarray, shape (n, horizon, 2)
    pre_rank : {"average", "band_depth"}
    n_samples, seed : int
        As for the other sample-view metrics.

    Returns
    -------
    ndarray of int, shape (n,)
        In ``1 .. m + 1``.
    """
    if pre_rank not in PRE_RANKS:
        raise ValueError(f"pre_rank must be one of {PRE_RANKS}, got {pre_rank!r}")
    truth = check_truth(forecast, truth)
    rng = np.random.default_rng([int(seed), 1])
    out = np.empty(forecast.n, dtype=np.int64)
    for sl, samples, y in iter_sample_chunks(forecast, truth, int(n_samples), int(seed)):
        vectors = np.concatenate([_flat(y)[:, None], _flat(samples)], axis=1)  # truth first
        pre = _pre_ranks(vectors, pre_rank)
        below = (pre[:, 1:] < pre[:, :1]).sum(axis=1)
        ties = (pre[:, 1:] == pre[:, :1]).sum(axis=1)
        out[sl] = 1 + below + rng.integers(0, ties + 1)
    return out


def multivariate_rank_histogram(
    forecast: Forecast,
    truth: np.ndarray,
    pre_rank: str = "average",
    n_samples: int = SAMPLE_METRIC_SAMPLES,
    seed: int = SAMPLE_SEED,
) -> np.ndarray:
    """Counts of the multivariate ranks of :func:`multivariate_ranks` over windows.

    Returns
    -------
    ndarray of int, shape (m + 1,)
        ``counts[r - 1]`` windows have rank ``r``; ``m`` is the number of
        sample paths used (``n_samples``, or fewer when a sample forecast holds
        fewer). Flat when calibrated. Average-rank pre-rank: U-shaped when
        the forecast is too narrow, hump-shaped when too wide. Band-depth
        pre-rank: too many low ranks (the truth outlying) when too narrow or
        when the correlation between components is too weak, too many high
        ranks when too wide or the correlation too strong.
    """
    ranks = multivariate_ranks(forecast, truth, pre_rank, n_samples, seed)
    m = int(n_samples) if forecast.samples is None else min(int(n_samples), forecast.samples.shape[1])
    return np.bincount(ranks - 1, minlength=m + 1)
