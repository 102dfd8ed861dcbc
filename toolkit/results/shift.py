"""Calibration under shift: the worst dataset's coverage and the rolling coverage along the test stream.

The leaderboard's row summaries (:data:`toolkit.metrics.table.ROW_SUMMARIES`)
say what a mean over every test window hides.

``coverage_95_worst``
    In a ``dataset="mean"`` row, the lowest ``coverage_95`` among its
    datasets' rows; in a dataset's row, its own ``coverage_95`` (a dataset is
    its own worst), so that the column sorts and compares across every row.
``coverage_95_rolling_min``, ``coverage_95_rolling_max``
    The test windows of a job in time order (:func:`stream_order`: by source
    file, then by the frame of their last observed step, ties by pedestrian
    id as text), then ``coverage_95`` over every run of
    :data:`~toolkit.metrics.table.ROLLING_WINDOWS` consecutive windows (the
    mean of their per-window values, which is the share of their steps
    covered, as every window has the same horizon): the lowest and the
    highest of those values (:func:`rolling_extremes`). A scene with several
    files is one stream, file after file, as ``+aci`` sees it. A job with
    fewer windows than that gets its whole stream's value (min = max =
    ``coverage_95``): one window of all it has. Over seeds: the mean of the
    seeds' values, as for every metric; a ``dataset="mean"`` row: the lowest
    of its datasets' minima and the highest of their maxima. Rows per stratum
    (``--by``) roll over the stratum's windows, in the same time order.

No bootstrap interval
    Each is an extreme (over datasets, or over ~n positions of the stream),
    not a mean of per-window values: the bootstrap of a minimum or maximum is
    not consistent (a resample can never go below the smallest value it
    draws from, so intervals come out too narrow and biased inwards), and
    resampling pedestrians would tear apart the time order that defines the
    rolling windows. The worst dataset's own ``coverage_95`` interval is in
    that dataset's row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.metrics.table import ROLLING_WINDOWS
from toolkit.results.result import JobResult, metric_values, stream_times

__all__ = ["ROLLING_WINDOWS", "ROLLING_METRIC", "stream_order", "rolling_values", "rolling_extremes",
           "job_rolling", "RollingCurve", "rolling_curve", "worst"]

#: The metric whose rolling extremes the leaderboard shows.
ROLLING_METRIC = "coverage_95"


def stream_order(files: np.ndarray, frames: np.ndarray, agents: np.ndarray) -> np.ndarray:
    """Window indices in time order: by file rank, then frame of the last observed step, then pedestrian id.

    Parameters
    ----------
    files : ndarray of int, shape (n,)
    frames : ndarray of float, shape (n,)
    agents : ndarray of str, shape (n,)

    Returns
    -------
    ndarray of int, shape (n,)
        Independent of the order the windows are given in (but for windows
        equal in all three, which a split never holds).
    """
    return np.lexsort((np.asarray(agents).astype(str), np.asarray(frames, dtype=np.float64),
                       np.asarray(files, dtype=np.int64)))


def rolling_values(values: np.ndarray, order: np.ndarray, size: int = ROLLING_WINDOWS) -> np.ndarray:
    """Mean of ``values`` over each run of ``size`` consecutive windows of ``order``.

    Parameters
    ----------
    values : ndarray, shape (n,)
        Per-window values (e.g. ``coverage_95``, in percent).
    order : ndarray of int, shape (n,)
        The windows in time order (:func:`stream_order`).
    size : int
        Windows per run, at least 1.

    Returns
    -------
    ndarray, shape (max(n - size + 1, 1),)
        One value per position; a stream shorter than ``size`` gives its mean
        (one position); no windows, an empty array.
    """
    if size < 1:
        raise ValueError(f"rolling windows must hold at least one test window, got {size}")
    v = np.asarray(values, dtype=np.float64)[np.asarray(order, dtype=np.int64)]
    if v.shape[0] == 0:
        return np.zeros(0)
    if v.shape[0] < size:
        return np.array([v.mean()])
    return np.lib.stride_tricks.sliding_window_view(v, size).mean(axis=1)


def rolling_extremes(values: np.ndarray, order: np.ndarray, size: int = ROLLING_WINDOWS
                     ) -> tuple[float, float] | None:
    """``(min, max)`` of :func:`rolling_values`; ``None`` without windows."""
    rolled = rolling_values(values, order, size)
    return None if rolled.size == 0 else (float(rolled.min()), float(rolled.max()))


def job_rolling(job: JobResult, size: int = ROLLING_WINDOWS) -> tuple[float, float] | None:
    """Rolling extremes of :data:`ROLLING_METRIC` over one job's test windows in time order.

    ``None`` when the job has no such values (a deterministic forecast) or no
    forecast times (a record made without them).
    """
    values, times = metric_values(job, ROLLING_METRIC), stream_times(job)
    if values is None or times is None or len(values) == 0:
        return None
    return rolling_extremes(values, stream_order(times[0], times[1], job.agents), size)


@dataclass(frozen=True)
class RollingCurve:
    """The rolling coverage of one job along its test stream, as the figure draws it.

    Attributes
    ----------
    end : ndarray of int, shape (m,)
        For each value, the position (1-based, in time order) of the last
        test window of its run: ``size, size + 1, ..., n``; a stream shorter
        than ``size`` has one value, at ``n``.
    values : ndarray, shape (m,)
        :func:`rolling_values` of :data:`ROLLING_METRIC` (percent).
    file_starts : ndarray of int
        Positions (1-based, in time order) of the first window of each source
        file after the first: where the stream moves on to another recording.
    size : int
        Windows per run.
    """

    end: np.ndarray
    values: np.ndarray
    file_starts: np.ndarray
    size: int


def rolling_curve(job: JobResult, size: int = ROLLING_WINDOWS) -> RollingCurve | None:
    """The rolling :data:`ROLLING_METRIC` of one job in time order; ``None`` as for :func:`job_rolling`."""
    values, times = metric_values(job, ROLLING_METRIC), stream_times(job)
    if values is None or times is None or len(values) == 0:
        return None
    order = stream_order(times[0], times[1], job.agents)
    rolled = rolling_values(values, order, size)
    n = len(values)
    end = np.arange(size, n + 1) if n >= size else np.array([n])
    files = np.asarray(times[0])[order]
    return RollingCurve(end, rolled, np.flatnonzero(np.diff(files) != 0) + 2, size)


def worst(values: list[float | None]) -> float | None:
    """The lowest of the datasets' values; ``None`` when any is missing."""
    return None if not values or any(v is None for v in values) else float(min(values))
