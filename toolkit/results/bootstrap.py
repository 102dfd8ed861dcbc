"""Bootstrap intervals that resample pedestrians, not windows.

Windows of one pedestrian overlap in time and their errors are correlated,
so resampling windows would give intervals that are too narrow. Here each
resample draws whole groups (pedestrians) with replacement, as many as there
are groups, and the statistic is the mean over all windows of the drawn
groups (a group drawn twice counts twice). Groups of very different sizes are
handled exactly: the resampled mean is ``sum(counts * group_sums) /
sum(counts * group_sizes)``, computed for all resamples at once as two matrix
products, so no window-level index array is ever built.

Intervals are percentile intervals of the resampled statistic
(:func:`percentile_interval`, the one place they are cut), widened where
needed to contain their estimate: a percentile interval need not contain the
statistic of the whole sample (a skewed statistic, or round-off of one ulp
when every resample agrees), and a row whose interval excludes its own value
would read as a contradiction. Every function is seeded; the same seed gives
the same resamples for every metric and both sides of a paired comparison.

Resample counts too small for the level asked are refused
(:func:`check_resamples`, :func:`min_resamples`): the lower end of a
percentile interval lies at position ``(1 - level) / 2 * (R - 1)`` of the
``R`` sorted replicates, and fewer than ``1 + 2 / (1 - level)`` resamples
(41 at 95 %) put it below the second smallest, i.e. the interval's ends are
the one or two most extreme resamples, or (``R = 1``) the single resample
itself, an interval of width zero that declares every difference significant.

The resamples need no more of a metric than its sum over each pedestrian's
windows, the pedestrians' window counts and the mean over all windows
(:class:`PedestrianSums`, :func:`pedestrian_sums`): every function here takes
such sums in place of the per-window values (the labels of ``groups`` are
then those of the sums) and gives exactly the numbers the per-window values
give, because they are the very operands of the same matrix products. The
reference bundle (:mod:`toolkit.results.reference`) keeps them so.

Metrics that are not means (calibration summaries) pass ``statistic``: it
maps resampled mean curves ``(R, ...)`` to values ``(R,)``
(:attr:`toolkit.metrics.table.MetricSpec.reduce`).

A leaderboard resamples the same windows many times: every metric of a row
(and of each of its strata) with the same pedestrians and the same seed, and
several calibration summaries from one shared coverage curve. What they share
is computed once and kept while its inputs live (keyed on the identity of the
label and value arrays, never on their contents): the pedestrians' codes,
sort order and window counts (:func:`group_index`), the resample counts, the
resampled window counts ``counts @ sizes``, and the resampled means of an
array. Each number is still the result of exactly the same floating-point
operations on the same operands as when computed alone (one matrix product
per value array, of the same shapes: a product over several arrays at once
would round differently), so sharing changes no digit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from toolkit._memo import IdentityMemo
from toolkit.errors import ConfigError

__all__ = [
    "DEFAULT_RESAMPLES",
    "DEFAULT_LEVEL",
    "min_resamples",
    "check_resamples",
    "percentile_interval",
    "PairedDifference",
    "group_codes",
    "GroupIndex",
    "group_index",
    "clear_memos",
    "resample_counts",
    "bootstrap_replicates",
    "bootstrap_interval",
    "paired_difference",
    "mean_over_parts_interval",
    "PedestrianSums",
    "pedestrian_sums",
]

#: Default number of bootstrap resamples.
DEFAULT_RESAMPLES = 1000
#: Default coverage of the intervals.
DEFAULT_LEVEL = 0.95


def min_resamples(level: float = DEFAULT_LEVEL) -> int:
    """Fewest resamples for a percentile interval of coverage ``level``: ``ceil(1 + 2 / (1 - level))``.

    With ``R`` sorted replicates the lower end lies at position
    ``(1 - level) / 2 * (R - 1)``; this many put it at or beyond the second
    smallest (and the upper end symmetrically), so that no end is a single
    extreme resample. 41 at 95 %, 201 at 99 %.

    Raises
    ------
    ConfigError
        ``level`` outside ``(0, 1)``.
    """
    if not (isinstance(level, (int, float)) and 0.0 < level < 1.0):
        raise ConfigError(f"the interval level must lie in (0, 1), got {level!r}")
    return math.ceil(1.0 + 2.0 / (1.0 - level) - 1e-9)


def check_resamples(n_resamples: int, level: float = DEFAULT_LEVEL, what: str = "--bootstrap") -> None:
    """Raise ``ConfigError`` unless ``n_resamples`` is 0 (no intervals) or at least :func:`min_resamples`.

    Parameters
    ----------
    n_resamples : int
    level : float
        Coverage of the intervals asked.
    what : str
        How the message names the option.
    """
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)):
        raise ConfigError(f"{what} must be a whole number of resamples, got {n_resamples!r}")
    least = min_resamples(level)
    if n_resamples < 0:
        raise ConfigError(f"{what} must be 0 (no intervals) or at least {least}, got {n_resamples}")
    if n_resamples != 0 and n_resamples < least:
        raise ConfigError(
            f"{what} {n_resamples} is too few resamples for a {level:.0%} interval: use 0 (no intervals) or at "
            f"least {least} (each end must lie beyond the most extreme resample)"
        )


def percentile_interval(replicates: np.ndarray, level: float, estimate: float | np.ndarray | None = None):
    """The percentile interval of replicates, widened to contain the estimate: the one place intervals are cut.

    Parameters
    ----------
    replicates : ndarray, shape (R,) or (R, ...)
        The statistic on each resample; intervals are taken along axis 0.
    level : float
        Coverage (0.95: the 2.5 % and 97.5 % percentiles).
    estimate : float or ndarray of shape (...), optional
        The statistic on the whole sample, as reported beside the interval;
        ``lo = min(lo, estimate)`` and ``hi = max(hi, estimate)``.

    Returns
    -------
    lo, hi : float, or ndarrays of shape (...)
    """
    check_resamples(int(np.shape(replicates)[0]), level, "the number of replicates")
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(replicates, [alpha, 1.0 - alpha], axis=0)
    if estimate is not None:
        lo, hi = np.minimum(lo, estimate), np.maximum(hi, estimate)
    if np.ndim(lo) == 0:
        return float(lo), float(hi)
    return lo, hi


class PairedDifference(NamedTuple):
    """A paired difference ``a - b`` with its bootstrap interval.

    Attributes
    ----------
    diff : float
        Statistic of ``a`` minus that of ``b`` on all windows.
    lo, hi : float
        Percentile interval of the resampled differences.
    """

    diff: float
    lo: float
    hi: float

    @property
    def excludes_zero(self) -> bool:
        """Whether the interval lies entirely above or below zero."""
        return bool(self.lo > 0.0 or self.hi < 0.0)


def group_codes(groups: np.ndarray) -> tuple[np.ndarray, int]:
    """Integer codes of group labels.

    Parameters
    ----------
    groups : ndarray, shape (n,)
        Labels (strings or numbers).

    Returns
    -------
    codes : ndarray of int, shape (n,)
    n_groups : int
    """
    groups = np.asarray(groups)
    if groups.ndim != 1:
        raise ValueError(f"groups must have shape (n,), got {groups.shape}")
    _, codes = np.unique(groups, return_inverse=True)
    codes = codes.reshape(-1)
    return codes, int(codes.max()) + 1 if codes.size else 0


def _keys_frozen(objects: tuple) -> bool:
    """Whether these objects may key a memo: none of them can change (an array that may still change never is)."""
    return all(_frozen(o) for o in objects)


def _frozen(obj: Any) -> bool:
    """Whether an object cannot change: an array not writeable, nor any array it views; any other object."""
    while isinstance(obj, np.ndarray):
        if obj.flags.writeable:
            return False
        obj = obj.base
    return True


@dataclass(frozen=True, eq=False)
class GroupIndex:
    """The groups of windows, as the resampling needs them.

    Attributes
    ----------
    codes : ndarray of int, shape (n,)
        Group of each window (:func:`group_codes`: sorted labels).
    n_groups : int
    order : ndarray of int, shape (n,)
        The windows sorted by group, in their order within a group (a stable sort).
    starts : ndarray of int, shape (n_groups,)
        Where each group's windows start in ``order``.
    sizes : ndarray of float, shape (n_groups,)
        Windows per group.
    """

    codes: np.ndarray
    n_groups: int
    order: np.ndarray
    starts: np.ndarray
    sizes: np.ndarray


@dataclass(frozen=True, eq=False)
class PedestrianSums:
    """Per-window values of one metric reduced to what the pedestrian bootstrap needs.

    Attributes
    ----------
    labels : ndarray of str, shape (n_groups,)
        The pedestrians, sorted (as :func:`group_codes` orders them).
    sizes : ndarray of int32, shape (n_groups,)
        Windows per pedestrian.
    sums : ndarray of float64, shape (n_groups, ...)
        Sum of each pedestrian's per-window values (curves: per level), added
        in the windows' order as the bootstrap adds them.
    mean : ndarray of float64, shape (...)
        The mean over all windows, ``values.mean(axis=0)`` (not the ratio of
        the sums, which may differ in its last digit).
    """

    labels: np.ndarray
    sizes: np.ndarray
    sums: np.ndarray
    mean: np.ndarray

    def __post_init__(self) -> None:
        g = self.labels.shape[0]
        if self.labels.ndim != 1 or self.sizes.shape != (g,) or self.sums.shape[:1] != (g,):
            raise ValueError(f"pedestrian sums of mismatched shapes: labels {self.labels.shape}, sizes "
                             f"{self.sizes.shape}, sums {self.sums.shape}")
        if self.mean.shape != self.sums.shape[1:]:
            raise ValueError(f"the mean {self.mean.shape} is not of one window's shape {self.sums.shape[1:]}")

    @property
    def n_windows(self) -> int:
        return int(self.sizes.sum())

    def __len__(self) -> int:
        return self.n_windows

    def same_pedestrians(self, other: PedestrianSums) -> bool:
        """Whether ``other`` has the same pedestrians with the same window counts."""
        return bool(np.array_equal(self.labels, other.labels) and np.array_equal(self.sizes, other.sizes))


def pedestrian_sums(values: np.ndarray, groups: np.ndarray) -> PedestrianSums:
    """The :class:`PedestrianSums` of per-window values ``(n, ...)`` of pedestrians ``groups`` ``(n,)`` (n > 0)."""
    values = _check_values(values, groups)
    if values.shape[0] == 0:
        raise ValueError("no pedestrian sums of zero windows")
    index = group_index(groups)
    labels = np.unique(np.asarray(groups))
    sums = _group_sums(values, index).reshape((index.n_groups,) + values.shape[1:])
    return PedestrianSums(labels, index.sizes.astype(np.int32), sums, np.asarray(values.mean(axis=0)))


def _sums_index(sums: PedestrianSums) -> GroupIndex:
    """The :class:`GroupIndex` of pedestrian sums (no windows: only the group count and sizes are used)."""
    def compute() -> GroupIndex:
        sizes = sums.sizes.astype(np.float64)
        sizes.setflags(write=False)
        empty = np.zeros(0, dtype=np.intp)
        return GroupIndex(empty, int(sums.labels.shape[0]), empty, empty, sizes)

    return _INDICES.get((sums,), (), compute)


def _index_of(values: Any, groups: np.ndarray | None) -> GroupIndex:
    return _sums_index(values) if isinstance(values, PedestrianSums) else group_index(groups)


def _n_rows(values: Any) -> int:
    return len(values) if isinstance(values, PedestrianSums) else int(np.asarray(values).shape[0])


def _whole_mean(values: Any, groups: np.ndarray | None) -> np.ndarray:
    """The mean over all windows, as the per-window values give it."""
    if isinstance(values, PedestrianSums):
        return values.mean
    return _check_values(values, groups).mean(axis=0)


#: Group indices, resampled window counts and resampled means of the last arrays seen.
_INDICES = IdentityMemo(64, usable=_keys_frozen)
_DENOMINATORS = IdentityMemo(64, usable=_keys_frozen)
_MEANS = IdentityMemo(128, usable=_keys_frozen)


def group_index(groups: np.ndarray) -> GroupIndex:
    """The :class:`GroupIndex` of group labels ``(n,)``; kept while a read-only labels array lives."""
    groups = np.asarray(groups)
    return _INDICES.get((groups,), (), lambda: _group_index(groups))


def _group_index(groups: np.ndarray) -> GroupIndex:
    codes, n_groups = group_codes(groups)
    order = np.argsort(codes, kind="stable")
    sizes = np.bincount(codes, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    for a in (codes, order, sizes, starts):
        a.setflags(write=False)
    sizes = sizes.astype(np.float64)
    sizes.setflags(write=False)
    return GroupIndex(codes, n_groups, order, starts, sizes)


def clear_memos() -> None:
    """Forget the shared group indices, counts and resampled means (they are also dropped with their arrays)."""
    for memo in (_INDICES, _DENOMINATORS, _MEANS):
        memo.clear()
    _resample_counts.cache_clear()


def resample_counts(n_groups: int, n_resamples: int, seed: int) -> np.ndarray:
    """How often each group is drawn in each resample.

    ``n_groups`` draws with replacement per resample, i.e. a multinomial
    with equal probabilities.

    The draws of the last few ``(n_groups, n_resamples, seed)`` are kept
    (every metric of a leaderboard row is resampled alike), read-only.

    Returns
    -------
    ndarray of float, shape (n_resamples, n_groups)
    """
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    return _resample_counts(int(n_groups), int(n_resamples), int(seed))


@lru_cache(maxsize=8)
def _resample_counts(n_groups: int, n_resamples: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(n_groups, np.full(n_groups, 1.0 / n_groups), size=n_resamples).astype(np.float64)
    counts.setflags(write=False)
    return counts


def _check_values(values: np.ndarray, groups: np.ndarray, name: str = "values") -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    groups = np.asarray(groups)
    if values.ndim < 1 or values.shape[0] != groups.shape[0]:
        raise ValueError(f"{name} must have one row per group label: got {values.shape} and {groups.shape} labels")
    if not np.all(np.isfinite(values)):
        bad = int(np.argwhere(~np.isfinite(values.reshape(len(values), -1)))[0][0])
        raise ValueError(f"{name} must be finite (first non-finite value in window {bad})")
    return values


def _group_sums(values: np.ndarray, index: GroupIndex) -> np.ndarray:
    flat = values.reshape(values.shape[0], -1)
    return np.add.reduceat(flat[index.order], index.starts, axis=0)  # every group has at least one window


def _resampled_means(values: np.ndarray | PedestrianSums, index: GroupIndex, counts: np.ndarray) -> np.ndarray:
    """Resampled means ``(R, ...)`` of ``values`` ``(n, ...)`` or of their pedestrian sums (kept while read-only
    ``values`` lives)."""
    def compute() -> np.ndarray:
        if isinstance(values, PedestrianSums):  # the operands the per-window values would give, in their layout
            shape = values.sums.shape[1:]
            sums = np.ascontiguousarray(values.sums.reshape(index.n_groups, -1), dtype=np.float64)
        else:
            shape = values.shape[1:]
            sums = _group_sums(values, index)
        denominators = _DENOMINATORS.get((index, counts), (), lambda: counts @ index.sizes)
        means = ((counts @ sums) / denominators[:, None]).reshape((counts.shape[0],) + shape)
        means.setflags(write=False)
        return means

    return _MEANS.get((values, index, counts), (), compute)


def _apply(statistic: Callable[[np.ndarray], np.ndarray] | None, means: np.ndarray) -> np.ndarray:
    return means if statistic is None else np.asarray(statistic(means), dtype=np.float64)


def bootstrap_replicates(
    values: np.ndarray,
    groups: np.ndarray,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = 0,
    statistic: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """The statistic on each resample of whole groups.

    Parameters
    ----------
    values : ndarray, shape (n,) or (n, ...)
        Per-window values (finite).
    groups : ndarray, shape (n,)
        Group (pedestrian) of each window.
    n_resamples : int
    seed : int
    statistic : callable, optional
        Maps resampled means ``(R, ...)`` to ``(R,)`` (or any shape); default
        the means themselves.

    Returns
    -------
    ndarray, shape (n_resamples, ...)
    """
    if not isinstance(values, PedestrianSums):
        values = _check_values(values, groups)
    if _n_rows(values) == 0:
        raise ValueError("cannot bootstrap zero windows")
    index = _index_of(values, groups)
    counts = resample_counts(index.n_groups, n_resamples, seed)
    return _apply(statistic, _resampled_means(values, index, counts))


def bootstrap_interval(
    values: np.ndarray,
    groups: np.ndarray,
    n_resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = 0,
    statistic: Callable[[np.ndarray], np.ndarray] | None = None,
    *,
    estimate: float | None = None,
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (or ``statistic`` of the mean) over windows.

    Parameters
    ----------
    values : ndarray, shape (n,) or (n, ...)
        Per-window values; with trailing dimensions, ``statistic`` must
        reduce the resampled mean ``(R, ...)`` to ``(R,)``.
    groups : ndarray, shape (n,)
        Pedestrian of each window.
    n_resamples : int
    level : float
        Coverage of the interval (0.95: the 2.5 % and 97.5 % percentiles).
    seed : int
    statistic : callable, optional
    estimate : float, optional
        The value reported beside the interval, which the interval is widened
        to contain (:func:`percentile_interval`); default the statistic of the
        mean over all windows.

    Returns
    -------
    lo, hi : float
        NaN for zero windows.

    Raises
    ------
    ConfigError
        Fewer than :func:`min_resamples` resamples.
    """
    check_resamples(n_resamples, level, "n_resamples")
    if _n_rows(values) == 0:
        return float("nan"), float("nan")
    reps = bootstrap_replicates(values, groups, n_resamples, seed, statistic)
    if reps.ndim != 1:
        raise ValueError(f"the statistic must give one value per resample, got shape {reps.shape}")
    if estimate is None:
        estimate = float(_apply(statistic, _whole_mean(values, groups)[None])[0])
    return percentile_interval(reps, level, estimate)


def paired_difference(
    values_a: np.ndarray,
    values_b: np.ndarray,
    groups: np.ndarray,
    n_resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = 0,
    statistic: Callable[[np.ndarray], np.ndarray] | None = None,
) -> PairedDifference:
    """Difference ``a - b`` of two predictors scored on the same windows, with its interval.

    Both are resampled with the same groups in each resample, so the
    interval reflects only the variation of the difference.

    Parameters
    ----------
    values_a, values_b : ndarray, shape (n,) or (n, ...)
        Per-window values of the two predictors, windows in the same order.
    groups : ndarray, shape (n,)
    n_resamples, level, seed, statistic
        As in :func:`bootstrap_interval`.

    Returns
    -------
    PairedDifference
        ``(diff, lo, hi)``; ``excludes_zero`` says whether the interval excludes 0; the interval contains
        ``diff``.
    """
    check_resamples(n_resamples, level, "n_resamples")
    if isinstance(values_a, PedestrianSums) or isinstance(values_b, PedestrianSums):
        return _paired_sums(values_a, values_b, groups, n_resamples, level, seed, statistic)
    a = _check_values(values_a, groups, "values_a")
    b = _check_values(values_b, groups, "values_b")
    if a.shape != b.shape:
        raise ValueError(f"paired values must have equal shapes, got {a.shape} and {b.shape}")
    if a.shape[0] == 0:
        return PairedDifference(float("nan"), float("nan"), float("nan"))
    diff = float(_apply(statistic, a.mean(axis=0)[None])[0] - _apply(statistic, b.mean(axis=0)[None])[0])
    index = group_index(groups)
    counts = resample_counts(index.n_groups, n_resamples, seed)
    reps = _apply(statistic, _resampled_means(a, index, counts)) - _apply(statistic, _resampled_means(b, index, counts))
    lo, hi = percentile_interval(reps, level, diff)
    return PairedDifference(diff, lo, hi)


def _paired_sums(values_a: Any, values_b: Any, groups: np.ndarray | None, n_resamples: int, level: float,
                 seed: int, statistic: Callable[[np.ndarray], np.ndarray] | None) -> PairedDifference:
    """:func:`paired_difference` where either side (or both) is given by its pedestrian sums."""
    a = values_a if isinstance(values_a, PedestrianSums) else pedestrian_sums(values_a, groups)
    b = values_b if isinstance(values_b, PedestrianSums) else pedestrian_sums(values_b, groups)
    if a.sums.shape != b.sums.shape or not a.same_pedestrians(b):
        raise ValueError("paired values must be of the same pedestrians with the same window counts")
    diff = float(_apply(statistic, a.mean[None])[0] - _apply(statistic, b.mean[None])[0])
    index = _sums_index(a)
    counts = resample_counts(index.n_groups, n_resamples, seed)
    reps = _apply(statistic, _resampled_means(a, index, counts)) - _apply(statistic, _resampled_means(b, index, counts))
    lo, hi = percentile_interval(reps, level, diff)
    return PairedDifference(diff, lo, hi)


def mean_over_parts_interval(
    parts: list[tuple[np.ndarray, np.ndarray]],
    n_resamples: int = DEFAULT_RESAMPLES,
    level: float = DEFAULT_LEVEL,
    seed: int = 0,
    statistic: Callable[[np.ndarray], np.ndarray] | None = None,
    *,
    estimate: float | None = None,
) -> tuple[float, float]:
    """Interval of the unweighted mean over datasets of a per-dataset statistic.

    The leaderboard's ``dataset="mean"`` row averages each metric over
    datasets; its interval resamples the pedestrians of every dataset
    independently (dataset ``i`` with seed ``SeedSequence([seed, i])``) and
    averages the resampled statistics.

    Parameters
    ----------
    parts : list of (values, groups)
        Per dataset: per-window values ``(n_i, ...)`` and pedestrians ``(n_i,)``.
    n_resamples, level, seed, statistic, estimate
        As in :func:`bootstrap_interval` (the default estimate: the mean over
        datasets of each one's statistic).

    Returns
    -------
    lo, hi : float
    """
    check_resamples(n_resamples, level, "n_resamples")
    if not parts:
        return float("nan"), float("nan")
    total = np.zeros(n_resamples)
    for i, (values, groups) in enumerate(parts):
        part_seed = int(np.random.SeedSequence([int(seed), i]).generate_state(1)[0])
        reps = bootstrap_replicates(values, groups, n_resamples, part_seed, statistic)
        if reps.ndim != 1:
            raise ValueError(f"the statistic must give one value per resample, got shape {reps.shape}")
        total += reps
    if estimate is None:
        estimate = float(np.mean([_apply(statistic, _whole_mean(v, g)[None])[0] for v, g in parts]))
    return percentile_interval(total / len(parts), level, estimate)
