"""Adaptive conformal inference (ACI) on a stream of test windows, with delayed feedback.

The pure machinery behind the ``+aci`` wrapper
(:class:`toolkit.predictors.recalibration.AdaptiveConformalRegions`); it
knows nothing of predictors or forecasts, only of scores and times.

The update (Gibbs & Candes 2021, "Adaptive conformal inference under
distribution shift")
    ``alpha_{t+1} = clip(alpha_t + gamma * (alpha - err_t), 0, 1)``, where
    ``err_t`` is 1 when the truth fell outside the region of level
    ``1 - alpha_t`` and 0 otherwise. The clip to ``[0, 1]`` is MAPIE's
    (``TimeSeriesRegressor.adapt_conformal_inference``); the threshold of a
    level is the conformal quantile of the scores known then
    (:func:`conformal_quantile`, MAPIE's finite-sample formula).

Delayed feedback (the horizon-lagged form used for pedestrians, Dixit et
al. 2023, "Adaptive conformal prediction for motion planning among dynamic
agents")
    A window is forecast at the frame of its last observed step and its truth
    is known only at the frame of its last future step. Windows are processed
    source file by source file (in sorted order), and within a file by the
    frame of their last observed step; a window's scores (every step of it)
    update the thresholds only once its last future frame lies at or before
    the last observed frame of the window being forecast (or once its file is
    over). This is stricter than step by step (step ``h`` is known
    ``pred_len - h`` steps earlier) and is what makes the forecasts provably
    blind to truths after their own time. Windows forecast at the same frame
    share the thresholds of that frame. Released feedback updates the
    thresholds in the order of its arrival frame, then of forecasting.

Each horizon step has its own ``alpha_t`` and its own set of known scores:
at first a window of calibration scores (validation windows) whose
threshold at the target level is the split-conformal one
(:func:`initial_known_scores`); each released test score of that step then
replaces the oldest known score (MAPIE's ``update``), so the set keeps its
size and, after as many test windows, holds test scores only.
A level whose conformal quantile does not exist (too few scores for it,
``alpha_t`` near 0) gives the largest known score rather than an infinite
region, so that an ellipse can still be drawn.

Frames: the windows carry the frame of their first observed step
(``start_frame``) but not the frame increment of one step; it is taken per
file as the smallest gap between two distinct start frames of the windows
(consecutive sequences of the windowing), which is never smaller than the
true increment, so the rule can only be stricter than stated. A file whose
windows all start at one frame releases none of its own feedback.
"""

from __future__ import annotations

import bisect
import collections
import heapq
import math

import numpy as np

from toolkit.errors import ConfigError
from toolkit.windows import Windows

__all__ = [
    "DEFAULT_GAMMA",
    "DEFAULT_WINDOW",
    "aci_update",
    "conformal_quantile",
    "check_learning_rate",
    "UPDATES",
    "check_update",
    "StreamSchedule",
    "stream_schedule",
    "delayed_aci_thresholds",
    "initial_known_scores",
]

#: Default learning rate of ACI: twice Gibbs & Candes' 0.005, as a scene's test stream is short (~10^3
#: windows, against their ~10^4 points) and the sliding set of known scores already follows a shift. On the
#: doubled-noise stream of the tests (12-frame feedback delay) 0.005 to 0.02 all cover within a point of
#: nominal after the change, while 0.1 under-covers by 2-3 points (each late miss overshoots).
DEFAULT_GAMMA = 0.01
#: Default number of scores known at once per step: the 95 % threshold needs 19 scores and a level
#: ``alpha_t`` of 0.01 needs 99, while a scene's test stream (181 windows for ETH under LOO) must take
#: over from thousands of validation scores within its first hundred windows. On ETH under LOO
#: (kalman-cv, gamma 0.01) windows of 50, 100, 200, 500 and all 5349 validation scores give coverage_95
#: of 93.2, 92.4, 91.3, 90.0 and 87.4 % (nominal 95; split conformal alone: 71.3).
DEFAULT_WINDOW = 100


def check_learning_rate(gamma: float) -> float:
    """``gamma`` as a float in ``(0, 1)``; ``ConfigError`` naming it otherwise."""
    try:
        value = float(gamma)
    except (TypeError, ValueError):
        raise ConfigError(f"gamma (the ACI learning rate) must be a number in (0, 1), got {gamma!r}") from None
    if not 0.0 < value < 1.0:
        raise ConfigError(f"gamma (the ACI learning rate) must lie in (0, 1), got {gamma!r}")
    return value


#: How often ACI steps (:func:`delayed_aci_thresholds`): once per released window, or once per arrival frame.
UPDATES = ("window", "frame")


def check_update(update: str) -> str:
    """``update`` if it is one of :data:`UPDATES`; ``ConfigError`` naming it otherwise."""
    if update not in UPDATES:
        raise ConfigError(f"update (when ACI steps) must be one of {', '.join(UPDATES)}, got {update!r}")
    return update


def aci_update(alpha_t: float | np.ndarray, miss: float | np.ndarray, alpha: float, gamma: float) -> np.ndarray:
    """One ACI step: ``clip(alpha_t + gamma * (alpha - miss), 0, 1)``.

    Parameters
    ----------
    alpha_t : float or ndarray, shape (k,)
        Current miscoverage level(s).
    miss : float or ndarray of {0, 1}, shape (k,)
        Whether the truth fell outside the region built at ``alpha_t``.
    alpha : float
        Target miscoverage ``1 - coverage``.
    gamma : float
        Learning rate.

    Returns
    -------
    ndarray, shape (k,) (0-d for scalars)
    """
    return np.clip(np.asarray(alpha_t, dtype=np.float64) + gamma * (alpha - np.asarray(miss, dtype=np.float64)),
                   0.0, 1.0)


def conformal_quantile(scores: np.ndarray, alpha_t: float) -> float:
    """The split-conformal threshold of level ``1 - alpha_t``: the ``ceil((n + 1)(1 - alpha_t))``-th smallest score.

    Computed as MAPIE does (``np.quantile`` at ``ceil((1 - alpha_t)(n + 1)) / n``,
    ``method="lower"``); ``inf`` when that level exceeds 1.

    Parameters
    ----------
    scores : ndarray, shape (n,)
        Known scores, ``n >= 1``.
    alpha_t : float
        In ``[0, 1]``.
    """
    n = scores.shape[0]
    level = np.ceil((1 - alpha_t) * (n + 1)) / n
    if level > 1.0:
        return math.inf
    return float(np.quantile(scores, level, method="lower"))


class StreamSchedule:
    """When each test window is forecast and when its truth is known, on one axis across files.

    Attributes
    ----------
    forecast_time : ndarray of float, shape (n,)
        Frame of the last observed step.
    feedback_time : ndarray of float, shape (n,)
        Frame of the last future step (``inf`` when it can never be known within its file).
    file_rank : ndarray of int, shape (n,)
        Rank of each window's source file (sorted names); times compare as
        ``(file_rank, frame)`` pairs, every frame of a file before any of the next.
    """

    def __init__(self, file_rank: np.ndarray, forecast_time: np.ndarray, feedback_time: np.ndarray):
        self.file_rank = file_rank
        self.forecast_time = forecast_time
        self.feedback_time = feedback_time

    def __len__(self) -> int:
        return self.file_rank.shape[0]

    def forecast_order(self) -> np.ndarray:
        """Window indices in the order they are forecast (file, then frame, then index), shape ``(n,)``."""
        return np.lexsort((np.arange(len(self)), self.forecast_time, self.file_rank))

    def n_with_feedback(self) -> int:
        """Windows whose truth is known before the last forecast of their file (their feedback is used)."""
        last = {}
        for rank, t in zip(self.file_rank.tolist(), self.forecast_time.tolist()):
            last[rank] = max(last.get(rank, -math.inf), t)
        later_files = self.file_rank < self.file_rank.max() if len(self) else np.zeros(0, dtype=bool)
        within = np.array([fb <= last[r] for r, fb in zip(self.file_rank.tolist(), self.feedback_time.tolist())],
                          dtype=bool)
        return int(np.count_nonzero(within | later_files))


def stream_schedule(windows: Windows) -> StreamSchedule:
    """The :class:`StreamSchedule` of test windows (see the module docstring for frames).

    Parameters
    ----------
    windows : Windows
        ``n`` windows; only ``start_frame``, ``source``, ``obs_len`` and
        ``pred_len`` are read (``pred_len`` needs the futures' shape).
    """
    if windows.future is None:
        raise ConfigError("the online stream needs the test windows with their futures")
    sources = np.asarray(windows.source).astype(str)
    names, file_rank = np.unique(sources, return_inverse=True)
    start = np.asarray(windows.start_frame, dtype=np.float64)
    forecast_time = np.empty_like(start)
    feedback_time = np.empty_like(start)
    for rank in range(names.size):
        mine = file_rank == rank
        frames = np.unique(start[mine])
        gaps = np.diff(frames)
        step = float(gaps.min()) if gaps.size else math.inf
        forecast_time[mine] = start[mine] + (windows.obs_len - 1) * (step if math.isfinite(step) else 0.0)
        feedback_time[mine] = (start[mine] + (windows.obs_len + windows.pred_len - 1) * step
                               if math.isfinite(step) else math.inf)
    return StreamSchedule(file_rank.astype(np.int64), forecast_time, feedback_time)


def delayed_aci_thresholds(
    scores: np.ndarray,
    calibration_scores: np.ndarray,
    schedule: StreamSchedule,
    *,
    coverage: float,
    gamma: float,
    window: int | None = None,
    unbounded: bool = False,
    update: str = "window",
) -> tuple[np.ndarray, np.ndarray]:
    """Per-step ACI thresholds of a stream of windows with delayed feedback.

    Parameters
    ----------
    scores : ndarray, shape (n, horizon)
        Nonconformity score of each window and step (revealed only when its feedback arrives).
    calibration_scores : ndarray, shape (n_cal, horizon)
        Scores of the calibration windows, known from the start (``n_cal >= 1``).
    schedule : StreamSchedule
        Of the ``n`` windows.
    coverage : float
        Target ``1 - alpha``.
    gamma : float
        Learning rate, in ``(0, 1)``.
    window : int, optional
        Scores known at once per step (see :func:`initial_known_scores`);
        each arriving test score replaces the oldest (MAPIE's ``update``).
        ``None``: every calibration score.
    unbounded : bool
        Gibbs & Candes' update as they state it: ``alpha_t`` is not clipped to
        ``[0, 1]``, and a level finer than the known scores resolve (``alpha_t``
        below ``1 / (n_known + 1)``, negative ones included) gives the whole
        plane (threshold ``inf``). Then the long-run miss rate is within
        ``(1 + gamma) / (gamma T)`` of ``alpha`` whatever the scores, which
        the default does not promise: there, a miss at ``alpha_t = 0`` (the
        largest known score) leaves ``alpha_t`` at 0 and is never made up
        for. Default ``False``: every region finite, as the forecasts need
        (an infinite covariance has no density); ``bench/aci_bounds.py``
        measures what the bound costs.
    update : {"window", "frame"}
        ``"window"`` (default): one ACI step per released window, in order.
        ``"frame"``: one step per frame at which feedback arrives, with
        ``err_t`` the share of that frame's released windows that missed
        (per step). On a busy scene the truths of tens of windows forecast at
        one frame arrive together; stepping once per window, a frame of
        misses drives ``alpha_t`` to 0 and the misses there are lost to the
        clip, while one step per frame moves it by at most ``gamma``. The
        long-run bound then holds for the frames' miss rates (each frame
        weighted alike), not the windows'.

    Returns
    -------
    thresholds : ndarray, shape (n, horizon)
        The threshold each window was forecast with (``inf`` only with ``unbounded``).
    alphas : ndarray, shape (n, horizon)
        The level ``alpha_t`` each window was forecast with.
    """
    check_update(update)
    scores = np.asarray(scores, dtype=np.float64)
    n, horizon = scores.shape
    alpha = 1.0 - float(coverage)
    known, arrivals = initial_known_scores(np.asarray(calibration_scores, dtype=np.float64), window, coverage)
    size = len(arrivals[0])
    alpha_t = np.full(horizon, alpha)
    thresholds = np.empty((n, horizon))
    alphas = np.empty((n, horizon))
    order = schedule.forecast_order()
    pending: list[tuple[int, float, int, int]] = []  # (file rank, feedback time, forecast position, window)
    position = 0
    while position < n:
        first = order[position]
        rank, now = int(schedule.file_rank[first]), float(schedule.forecast_time[first])
        group_end = position
        while (group_end < n and schedule.file_rank[order[group_end]] == rank
               and schedule.forecast_time[order[group_end]] == now):
            group_end += 1
        # release the feedback that has arrived by now: earlier files entirely, this file up to now
        batch: list[int] = []
        while pending and (pending[0][0] < rank or (pending[0][0] == rank and pending[0][1] <= now)):
            arrival, j = pending[0][:2], heapq.heappop(pending)[3]
            batch.append(j)
            if update == "frame" and pending and pending[0][:2] == arrival:
                continue  # more feedback of the same arrival frame (so released too): one step for all of it
            miss = np.mean([scores[k] > thresholds[k] for k in batch], axis=0)
            if unbounded:
                alpha_t = alpha_t + gamma * (alpha - miss)
            else:
                alpha_t = aci_update(alpha_t, miss, alpha, gamma)
            for k in batch:
                _learn(known, arrivals, scores[k], size)
            batch = []
        current = np.array([_known_quantile(known[h], float(alpha_t[h]), whole_plane=unbounded)
                            for h in range(horizon)])
        for p in range(position, group_end):
            i = order[p]
            thresholds[i] = current
            alphas[i] = alpha_t
            heapq.heappush(pending, (int(schedule.file_rank[i]), float(schedule.feedback_time[i]), p, int(i)))
        position = group_end
    return thresholds, alphas


def _learn(known: list[list[float]], arrivals: list[collections.deque], score: np.ndarray, size: int) -> None:
    """One released window's scores join the known ones of each step; the oldest leave beyond ``size``."""
    for h in range(len(known)):
        new = float(score[h])
        bisect.insort(known[h], new)
        arrivals[h].append(new)
        if len(arrivals[h]) > size:  # the oldest known score leaves
            old = arrivals[h].popleft()
            del known[h][bisect.bisect_left(known[h], old)]


def initial_known_scores(
    calibration_scores: np.ndarray, window: int | None = None, coverage: float = 0.95,
) -> tuple[list[list[float]], list[collections.deque]]:
    """The known scores per step before any test feedback: sorted, and in the order they will leave.

    With ``window`` of ``None`` (or at least ``n_cal``), every calibration
    score, leaving in calibration order. With a smaller ``window``, ``window``
    calibration scores at evenly spaced ranks, chosen so that their conformal
    threshold at ``coverage`` *is* the split-conformal threshold of all of
    them (the rank it takes among the ``window`` holds that score; the others
    spread evenly below and above it), leaving in a fixed shuffled order
    (seed 0) so that the known distribution thins evenly as test scores arrive.

    Parameters
    ----------
    calibration_scores : ndarray, shape (n_cal, horizon)
    window : int, optional
        At least the rank of ``coverage`` among ``window`` scores
        (``window >= coverage / (1 - coverage)``).
    coverage : float

    Returns
    -------
    known : list of sorted lists, one per step
    arrivals : list of deques, one per step, oldest first
    """
    n_cal, horizon = calibration_scores.shape
    if window is None or window >= n_cal:
        columns = [calibration_scores[:, h].tolist() for h in range(horizon)]
    else:
        target = min(int(np.ceil((n_cal + 1) * coverage)), n_cal) - 1  # index of the split-conformal score
        place = min(int(np.ceil((window + 1) * coverage)), window) - 1  # its index among the window
        below = np.floor((np.arange(place) + 0.5) * target / max(place, 1)).astype(np.int64)
        above = target + 1 + np.floor((np.arange(window - place - 1) + 0.5) * (n_cal - target - 1)
                                      / max(window - place - 1, 1)).astype(np.int64)
        ranks = np.concatenate([below, [target], above])
        leaving = np.random.default_rng(0).permutation(window)
        ordered = np.sort(calibration_scores, axis=0)[ranks][leaving]
        columns = [ordered[:, h].tolist() for h in range(horizon)]
    return [sorted(c) for c in columns], [collections.deque(c) for c in columns]


def _known_quantile(known: list[float], alpha_t: float, *, whole_plane: bool = False) -> float:
    """:func:`conformal_quantile` of a sorted list (the same order statistic); for ``inf``, its largest value
    (``inf`` itself with ``whole_plane``)."""
    n = len(known)
    rank = np.ceil((1 - alpha_t) * (n + 1))
    if rank / n > 1.0:
        return math.inf if whole_plane else known[-1]
    return known[max(int(rank), 1) - 1]
