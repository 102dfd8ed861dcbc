"""Scene metrics: collisions with other pedestrians and joint errors over a scene.

These metrics need more than the primary's true future: they take the test
:class:`~toolkit.windows.Windows` themselves as ``truth`` (with futures,
:class:`~toolkit.windows.Neighbours` and :attr:`~toolkit.windows.Windows.scene_id`),
keeping the argument order ``(forecast, truth)``. Each returns one value per
window.

Collisions (as in Trajnet++)
----------------------------
Two pedestrians collide when the distance between their centres comes
within ``2 * person_radius``; Trajnet++ uses ``person_radius = 0.1`` m, so
0.2 m. Paths are compared segment by segment over the predicted steps: the
segment between future steps ``t`` and ``t + 1`` of both pedestrians, each
moving linearly and in step (both at the same fraction of the segment at
the same time). ``inter_parts = 2`` (Trajnet++'s default) checks the
distance at ``inter_parts + 1`` equally spaced points of the segment (both
ends and the middle); ``inter_parts = None`` takes the exact minimum of the
distance over the segment (closed form), which also finds a collision
between two of those points. A segment counts only when the neighbour is
present at both of its ends; with a horizon of one step the single
positions are compared. The segment from the last observed to the first
predicted position is not checked (nor is it in Trajnet++).

- ``col_ii`` ("ground-truth collision", Col-II in Trajnet++): the primary's
  predicted mean path against the neighbours' **true** futures. 1 when it
  collides with any neighbour, else 0; the mean over windows is the
  collision rate.
- ``col_i`` ("prediction collision", Col-I): the primary's predicted mean
  path against the neighbours' **predicted** mean paths. Only neighbours that
  are themselves forecast in the same batch count, i.e. neighbours that
  have a window of the same scene sequence
  (:func:`toolkit.data.neighbours.neighbour_window_index`); under the
  Social-GAN windowing that is every neighbour present throughout the
  sequence. Others are ignored (a window without any counts as no
  collision).
- ``col_ii_samples`` and ``col_i_samples``: the share of ``n_samples``
  sampled paths of the primary that collide (against the neighbours' true
  futures, respectively against the sample of the same index of each
  forecast neighbour). Sample forecasts use their first ``n_samples``;
  Gaussian forecasts use the first ``n_samples`` of the draws every
  sample-view metric shares (:func:`~toolkit.metrics._sampling.iter_sample_chunks`
  with ``max(n_samples, SAMPLE_METRIC_SAMPLES)`` draws and the seed
  :data:`~toolkit.metrics._sampling.SAMPLE_SEED`, as ``min_ade_k``): whole
  paths from a joint covariance over the horizon when the forecast has one,
  else independent draws per step, whose paths zig-zag and collide more
  often than a smooth path with the same marginals.

Joint errors over a scene
-------------------------
A scene is the set of windows sharing a ``scene_id``. For sample index
``s`` (shared by every agent of the scene) the scene error is the mean over
its agents of each agent's ADE (FDE) of sample ``s``; ``jade`` is its minimum
over ``s`` (Weng et al., "Joint metrics matter", 2023; the "joint" best of K),
``jfde`` the scene FDE of that same sample (``selection="joint"``, our rule
for ``min_ade_k``/``min_fde_k`` too) or its own minimum
(``selection="independent"``). The per-agent best of K
(:func:`toolkit.metrics.best_of_k.best_of_k`) lets each agent pick its own
sample, so it is never larger. Each window carries its scene's value, so the
mean over windows weighs scenes by their number of agents exactly as the
mean of ``min_ade_k`` does, and the two columns differ only by the
convention. A scene of one agent has ``jade == min_ade_k``; a deterministic
forecast (its mean as the only sample) has ``jade`` equal to the scene mean
of ADE. Sample ``s`` of different agents is one joint draw only when the
forecaster samples the scene jointly; for per-agent forecasters the pairing
by index is arbitrary (and that is what the joint metric then measures).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from toolkit._memo import IdentityMemo
from toolkit.data.neighbours import neighbour_window_index
from toolkit.forecast import Forecast
from toolkit.metrics._sampling import (
    DEFAULT_K,
    SAMPLE_METRIC_SAMPLES,
    SAMPLE_SEED,
    SELECTIONS,
    iter_sample_chunks,
    kept_sample_statistics,
    shared_k,
)
from toolkit.windows import Windows

__all__ = [
    "PERSON_RADIUS",
    "INTER_PARTS",
    "PARTS",
    "segment_min_distance",
    "path_collisions",
    "col_i",
    "col_ii",
    "col_i_samples",
    "col_ii_samples",
    "scene_index",
    "joint_errors",
    "jade",
    "jfde",
]

#: Radius of a pedestrian (m): two collide within twice this distance (Trajnet++).
PERSON_RADIUS = 0.1
#: Points per segment minus one checked for collisions (Trajnet++); ``None``: exact minimum.
INTER_PARTS: int | None = 2
#: Windows per chunk of the sampled collision checks.
_CHUNK = 256
#: Parts of a path whose bounding boxes leave out pairs the boxes of the whole paths keep (see :func:`_part_boxes`).
PARTS = 3
#: Bounding boxes of the paths every predictor of a split is checked against (the neighbours' true
#: futures), and of a forecast's mean paths and sampled paths, kept while those arrays live.
_BOXES = IdentityMemo(size=4)


def _sample_chunks(forecast: Forecast, truth: np.ndarray, k: int, seed: int):
    """The first ``k`` of the shared sample draws, chunk by chunk: ``(slice, (c, k, horizon, 2))``."""
    if k < 1:
        raise ValueError(f"n_samples must be >= 1, got {k}")
    for sl, samples, _ in iter_sample_chunks(forecast, truth, max(int(k), SAMPLE_METRIC_SAMPLES), int(seed)):
        yield sl, samples[:, : int(k)]


# ------------------------------------------------------------- geometry
def segment_min_distance(a: np.ndarray, b: np.ndarray, inter_parts: int | None = INTER_PARTS) -> np.ndarray:
    """Smallest distance between two synchronous paths on each segment between steps.

    Parameters
    ----------
    a, b : ndarray, shape (..., horizon, 2)
        Positions at the same times; broadcastable.
    inter_parts : int or None
        Check ``inter_parts + 1`` equally spaced points per segment (Trajnet++: 2);
        ``None``: the exact minimum over the segment.

    Returns
    -------
    ndarray, shape (..., horizon - 1)
        Metres; segment ``t`` joins steps ``t`` and ``t + 1``.
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d0, e = d[..., :-1, :], d[..., 1:, :] - d[..., :-1, :]
    if inter_parts is None:
        ee = np.einsum("...i,...i->...", e, e)
        s = np.where(ee > 0, -np.einsum("...i,...i->...", d0, e) / np.where(ee > 0, ee, 1.0), 0.0)
        s = np.clip(s, 0.0, 1.0)
        return np.linalg.norm(d0 + s[..., None] * e, axis=-1)
    if int(inter_parts) < 1:
        raise ValueError(f"inter_parts must be >= 1 or None, got {inter_parts!r}")
    # the smallest squared distance over the points, one point at a time (no array of all points), then its
    # root; the segment's ends are the steps themselves, whose squared distances are computed once
    at_steps = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    nearest = np.minimum(at_steps[..., :-1], at_steps[..., 1:])
    for fraction in np.linspace(0.0, 1.0, int(inter_parts) + 1)[1:-1]:
        point = d0 + fraction * e
        nearest = np.minimum(nearest, point[..., 0] * point[..., 0] + point[..., 1] * point[..., 1])
    return np.sqrt(nearest)


def path_collisions(
    primary: np.ndarray,
    others: np.ndarray,
    present: np.ndarray,
    *,
    person_radius: float = PERSON_RADIUS,
    inter_parts: int | None = INTER_PARTS,
) -> np.ndarray:
    """Whether a path collides with any of several others (see the module docstring).

    Only the pairs of paths whose bounding boxes come within the collision
    distance are compared segment by segment (:func:`_near_pairs`); the others
    cannot collide, so the answer is that of comparing every pair.

    Parameters
    ----------
    primary : ndarray, shape (..., horizon, 2)
    others : ndarray, shape (..., K, horizon, 2)
        ``NaN`` allowed where ``present`` is ``False``.
    present : ndarray of bool, shape (..., K, horizon)
    person_radius : float
        Metres; collision within ``2 * person_radius``.
    inter_parts : int or None

    Returns
    -------
    ndarray of bool, shape (...)
    """
    _check_collision_args(person_radius, inter_parts)
    present = np.asarray(present, dtype=bool)
    others = np.asarray(others, dtype=np.float64)
    primary = np.asarray(primary, dtype=np.float64)[..., None, :, :]
    return _collisions(primary, _path_boxes(primary), others, present, _path_boxes(others, present),
                       2.0 * float(person_radius), inter_parts)


def _collisions(primary: np.ndarray, primary_boxes: _Boxes, others: np.ndarray, present: np.ndarray,
                others_boxes: _Boxes, limit: float, inter_parts: int | None) -> np.ndarray:
    """:func:`path_collisions` of ``primary (..., 1, horizon, 2)`` with the paths' boxes given
    (:func:`_path_boxes` of ``primary`` and of ``others`` where ``present``): the pairs whose whole paths'
    boxes come close, then those whose boxes of some part come close, are checked segment by segment."""
    pairs = np.broadcast_shapes(primary.shape[:-2], others.shape[:-2], present.shape[:-1])  # (..., K)
    horizon = others.shape[-2]
    scale = max(_largest_finite(primary_boxes.lo, primary_boxes.hi), _largest_finite(others_boxes.lo, others_boxes.hi))
    near = np.broadcast_to(_near_pairs(primary_boxes.lo, primary_boxes.hi, others_boxes.lo, others_boxes.hi, limit,
                                       scale), pairs)
    hits = np.zeros(pairs, dtype=bool)
    at = np.nonzero(near)
    if len(at[0]) and primary_boxes.part_lo is not None and others_boxes.part_lo is not None:
        shape = (*pairs, primary_boxes.part_lo.shape[-2], 2)
        at = _near_in_a_part(at, *(np.broadcast_to(a, shape)[at] for a in (
            primary_boxes.part_lo, primary_boxes.part_hi, others_boxes.part_lo, others_boxes.part_hi)), limit, scale)
    if len(at[0]):
        hits[at] = _pair_collisions(np.broadcast_to(primary, (*pairs, horizon, 2))[at],
                                    np.broadcast_to(others, (*pairs, horizon, 2))[at],
                                    np.broadcast_to(present, (*pairs, horizon))[at], limit, inter_parts)
    return hits.any(axis=-1)


def _check_collision_args(person_radius: float, inter_parts: int | None) -> None:
    if not (person_radius > 0):
        raise ValueError(f"person_radius must be positive, got {person_radius!r}")
    if inter_parts is not None and int(inter_parts) < 1:
        raise ValueError(f"inter_parts must be >= 1 or None, got {inter_parts!r}")


def _boxes(paths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding boxes ``(lo, hi)``, each ``(..., 2)``, of paths ``(..., horizon, 2)`` over their non-NaN points
    (``+inf``, ``-inf`` for a path without any)."""
    lo, hi = paths[..., 0, :].copy(), paths[..., 0, :].copy()
    for t in range(1, paths.shape[-2]):  # step by step: a reduction over the middle axis is several times slower
        np.fmin(lo, paths[..., t, :], out=lo)
        np.fmax(hi, paths[..., t, :], out=hi)
    empty = np.isnan(lo)
    lo[empty], hi[empty] = np.inf, -np.inf
    return lo, hi


def _step_parts(horizon: int) -> list[tuple[int, int]]:
    """Steps ``[first, last]`` of the parts of a horizon: :data:`PARTS` runs of whole segments, each part
    holding both ends of its segments (neighbouring parts share a step)."""
    if horizon < 3:
        return []
    runs = np.array_split(np.arange(horizon - 1), min(PARTS, horizon - 1))
    return [(int(r[0]), int(r[-1]) + 1) for r in runs]


def _part_boxes(paths: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Bounding boxes ``(..., parts, 2)`` of each part of paths ``(..., horizon, 2)`` (:func:`_step_parts`), over
    their non-NaN points; ``None`` for a horizon of fewer than three steps.

    A segment is checked only when the neighbour is present at both of its
    ends, and both lie in its part: two paths whose boxes of every part are
    farther apart than the collision distance cannot collide, even when
    the boxes of the whole paths come closer."""
    parts = _step_parts(paths.shape[-2])
    if not parts:
        return None
    boxes = [_boxes(paths[..., first : last + 1, :]) for first, last in parts]
    return np.stack([b[0] for b in boxes], axis=-2), np.stack([b[1] for b in boxes], axis=-2)


class _Boxes(NamedTuple):
    """The bounding boxes of paths: of each whole path ``(..., 2)`` and of its parts ``(..., parts, 2)``
    (``None`` for a horizon of fewer than three steps)."""

    lo: np.ndarray
    hi: np.ndarray
    part_lo: np.ndarray | None
    part_hi: np.ndarray | None

    def index(self, where: Any) -> _Boxes:
        """The boxes of ``paths[where]``, ``where`` an index of the paths' leading axes."""
        parts = (None, None) if self.part_lo is None else (self.part_lo[where], self.part_hi[where])
        return _Boxes(self.lo[where], self.hi[where], *parts)


def _path_boxes(paths: np.ndarray, present: np.ndarray | None = None) -> _Boxes:
    """:func:`_boxes` and :func:`_part_boxes` of paths ``(..., horizon, 2)`` over their points where ``present``
    ``(..., horizon)``; the whole paths' boxes are those of their parts combined (the parts cover every step)."""
    if present is not None:
        paths = np.where(present[..., None], paths, np.nan)
    parts = _part_boxes(paths)
    if parts is None:
        return _Boxes(*_boxes(paths), None, None)
    return _Boxes(parts[0].min(axis=-2), parts[1].max(axis=-2), *parts)


def _near_in_a_part(at: tuple[np.ndarray, ...], p_lo: np.ndarray, p_hi: np.ndarray, o_lo: np.ndarray,
                    o_hi: np.ndarray, limit: float, scale: float) -> tuple[np.ndarray, ...]:
    """The pairs ``at`` whose boxes of some part ``(N, parts, 2)`` come within ``limit`` (:func:`_near_pairs`)."""
    keep = _near_pairs(p_lo, p_hi, o_lo, o_hi, limit, scale).any(axis=-1)
    return tuple(a[keep] for a in at)


def _truth_boxes(truth: Windows) -> _Boxes:
    """:func:`_path_boxes` of the neighbours' true futures, computed once for every forecast of the split
    (kept while the neighbours' arrays live; their presence is a view made anew at each access)."""
    nb = truth.neighbours
    return _BOXES.get((nb.future, nb.mask), ("truth",), lambda: _path_boxes(nb.future, nb.future_mask))


def _mean_boxes(forecast: Forecast) -> _Boxes:
    """:func:`_path_boxes` of a forecast's mean paths ``(n, ...)``, shared by Col-I and Col-II."""
    return _BOXES.get((forecast.mean,), ("mean",), lambda: _path_boxes(np.asarray(forecast.mean, dtype=np.float64)))


def _sample_boxes(forecast: Forecast, k: int, seed: int) -> _Boxes:
    """:func:`_path_boxes` ``(n, k, ...)`` of the first ``k`` shared sampled paths of each window
    (:func:`_sample_chunks`), chunk by chunk."""
    def compute() -> _Boxes:
        chunks = [_path_boxes(np.asarray(samples, dtype=np.float64))
                  for _, samples in _sample_chunks(forecast, forecast.mean, k, seed)]
        return _Boxes(*(None if chunks[0][i] is None else np.concatenate([c[i] for c in chunks]) for i in range(4)))
    return _BOXES.get((forecast,), ("samples", int(k), int(seed)), compute)


def _near_pairs(p_lo: np.ndarray, p_hi: np.ndarray, o_lo: np.ndarray, o_hi: np.ndarray, limit: float,
                scale: float | None = None) -> np.ndarray:
    """Pairs of paths whose bounding boxes ``(..., 2)`` come within ``limit`` of each other (broadcast).

    Each point :func:`segment_min_distance` checks is the difference of a
    point of each path's segment, which lies in that path's box, so the
    distance it finds is at least the boxes' gap along either axis: pairs
    farther apart than ``limit`` (by a margin far above the rounding of
    those distances) cannot collide. ``scale``: the largest finite absolute
    coordinate of the boxes (found when not given), which sets that margin.
    """
    if scale is None:
        scale = max(_largest_finite(p_lo, p_hi), _largest_finite(o_lo, o_hi))
    with np.errstate(invalid="ignore"):
        gap = np.maximum(o_lo - p_hi, p_lo - o_hi)
        gap = np.maximum(gap[..., 0], gap[..., 1])
    return gap <= limit + 1e-9 * (1.0 + scale)


def _largest_finite(lo: np.ndarray, hi: np.ndarray) -> float:
    """The largest finite absolute value among the boxes' corners (0 when there is none)."""
    corners = np.abs(np.concatenate([np.ravel(lo), np.ravel(hi)]))
    corners = corners[np.isfinite(corners)]
    return float(corners.max()) if corners.size else 0.0


def _pair_collisions(primary: np.ndarray, other: np.ndarray, present: np.ndarray, limit: float,
                     inter_parts: int | None) -> np.ndarray:
    """Whether each pair of paths ``(m, horizon, 2)`` comes within ``limit`` where ``other`` is present
    ``(m, horizon)``: on a segment present at both ends, or at the one step of a horizon of one."""
    other = np.where(present[..., None], other, 0.0)
    if other.shape[-2] == 1:
        close = np.linalg.norm(primary - other, axis=-1) <= limit
        return (close & present).any(axis=-1)
    dist = segment_min_distance(primary, other, inter_parts)
    valid = present[..., :-1] & present[..., 1:]
    return ((dist <= limit) & valid).any(axis=-1)


# ------------------------------------------------------------ helpers
def _scene_truth(truth: Windows, forecast: Forecast) -> tuple[np.ndarray, np.ndarray]:
    """Neighbours' true futures ``(n, K, horizon, 2)`` and presence ``(n, K, horizon)``."""
    if not isinstance(truth, Windows):
        raise TypeError(f"truth must be the test Windows (with neighbours), got {type(truth).__name__}")
    nb = truth.neighbours
    if nb is None or nb.future is None:
        raise ValueError("truth windows carry no neighbours' futures (build them with neighbours=True)")
    if len(truth) != forecast.n or nb.future.shape[2] != forecast.horizon:
        raise ValueError(
            f"truth windows hold {len(truth)} windows of {nb.future.shape[2]} future steps, "
            f"the forecast {forecast.n} of {forecast.horizon}"
        )
    return nb.future, nb.future_mask


def _forecast_neighbours(truth: Windows, forecast: Forecast) -> tuple[np.ndarray, np.ndarray]:
    """Index ``(n, K)`` of each neighbour's own forecast (-1: none) and whether it exists."""
    if not isinstance(truth, Windows):
        raise TypeError(f"truth must be the test Windows (with neighbours), got {type(truth).__name__}")
    if len(truth) != forecast.n:
        raise ValueError(f"truth windows hold {len(truth)} windows, the forecast {forecast.n}")
    idx = neighbour_window_index(truth)
    return np.where(idx >= 0, idx, 0), idx >= 0


# ---------------------------------------------------------- collisions
def col_ii(
    forecast: Forecast, truth: Windows, person_radius: float = PERSON_RADIUS, inter_parts: int | None = INTER_PARTS
) -> np.ndarray:
    """Collision of the predicted mean path with a neighbour's true future (Col-II), per window.

    Parameters
    ----------
    forecast : Forecast
        ``mean`` of shape ``(n, horizon, 2)``.
    truth : Windows
        The ``n`` test windows with neighbours and their futures ``(n, K, horizon, 2)``.
    person_radius : float
        Metres (Trajnet++: 0.1; collision within twice it).
    inter_parts : int or None
        See :func:`segment_min_distance`.

    Returns
    -------
    ndarray, shape (n,)
        1.0 for a collision, else 0.0.
    """
    _check_collision_args(person_radius, inter_parts)
    fut, present = _scene_truth(truth, forecast)
    hit = _collisions(np.asarray(forecast.mean, dtype=np.float64)[:, None], _mean_boxes(forecast).index(
        (slice(None), None)), np.asarray(fut, dtype=np.float64), np.asarray(present, dtype=bool),
        _truth_boxes(truth), 2.0 * float(person_radius), inter_parts)
    return hit.astype(np.float64)


def col_i(
    forecast: Forecast, truth: Windows, person_radius: float = PERSON_RADIUS, inter_parts: int | None = INTER_PARTS
) -> np.ndarray:
    """Collision of the predicted mean path with a forecast neighbour's predicted mean path (Col-I).

    Parameters
    ----------
    forecast : Forecast
        ``mean`` of shape ``(n, horizon, 2)``, for all windows of the scenes.
    truth : Windows
        The ``n`` test windows with neighbours.
    person_radius : float
    inter_parts : int or None

    Returns
    -------
    ndarray, shape (n,)
        1.0 for a collision, else 0.0 (also when no neighbour is forecast).
    """
    _check_collision_args(person_radius, inter_parts)
    idx, has = _forecast_neighbours(truth, forecast)
    mean = np.asarray(forecast.mean, dtype=np.float64)
    boxes = _mean_boxes(forecast)
    lo, hi = boxes.lo, boxes.hi
    # the neighbours' boxes are their own mean paths' boxes; a neighbour not forecast has none
    there = has[..., None]
    o_lo, o_hi = np.where(there, lo[idx], np.inf), np.where(there, hi[idx], -np.inf)
    limit = 2.0 * float(person_radius)
    scale = max(_largest_finite(lo, hi), _largest_finite(o_lo, o_hi))
    near = _near_pairs(lo[:, None], hi[:, None], o_lo, o_hi, limit, scale)
    hits = np.zeros(near.shape, dtype=bool)
    w, k = np.nonzero(near)
    if len(w) and boxes.part_lo is not None:  # a neighbour's parts are those of its own mean path
        w, k = _near_in_a_part((w, k), boxes.part_lo[w], boxes.part_hi[w], boxes.part_lo[idx[w, k]],
                               boxes.part_hi[idx[w, k]], limit, scale)
    if len(w):
        hits[w, k] = _pair_collisions(mean[w], mean[idx[w, k]], np.ones((len(w), mean.shape[1]), dtype=bool),
                                      limit, inter_parts)
    return hits.any(axis=-1).astype(np.float64)


def col_ii_samples(
    forecast: Forecast,
    truth: Windows,
    n_samples: int = DEFAULT_K,
    seed: int = SAMPLE_SEED,
    person_radius: float = PERSON_RADIUS,
    inter_parts: int | None = INTER_PARTS,
) -> np.ndarray:
    """Share of sampled paths colliding with a neighbour's true future, per window.

    Parameters
    ----------
    forecast : Forecast
        With samples, or a covariance to draw them from.
    truth : Windows
    n_samples : int
    seed : int
        Seed of the draws of a Gaussian forecast.
    person_radius : float
    inter_parts : int or None

    Returns
    -------
    ndarray, shape (n,)
        In ``[0, 1]``.
    """
    _check_collision_args(person_radius, inter_parts)
    fut, present = _scene_truth(truth, forecast)
    fut, present = np.asarray(fut, dtype=np.float64), np.asarray(present, dtype=bool)
    truth_boxes, sample_boxes = _truth_boxes(truth), _sample_boxes(forecast, n_samples, seed)
    out = np.empty(forecast.n)
    for sl, samples in _sample_chunks(forecast, forecast.mean, n_samples, seed):
        hit = _collisions(np.asarray(samples, dtype=np.float64)[..., None, :, :],
                          sample_boxes.index((sl, slice(None), None)), fut[sl][:, None], present[sl][:, None],
                          truth_boxes.index((sl, None)), 2.0 * float(person_radius), inter_parts)
        out[sl] = hit.mean(axis=1)
    return out


def col_i_samples(
    forecast: Forecast,
    truth: Windows,
    n_samples: int = DEFAULT_K,
    seed: int = SAMPLE_SEED,
    person_radius: float = PERSON_RADIUS,
    inter_parts: int | None = INTER_PARTS,
) -> np.ndarray:
    """Share of sample indices ``s`` at which the primary's sample ``s`` collides with a forecast
    neighbour's sample ``s``, per window.

    Parameters
    ----------
    forecast : Forecast
    truth : Windows
    n_samples : int
    seed : int
    person_radius : float
    inter_parts : int or None

    Returns
    -------
    ndarray, shape (n,)
        In ``[0, 1]``; 0 when no neighbour is forecast.
    """
    _check_collision_args(person_radius, inter_parts)
    idx, has = _forecast_neighbours(truth, forecast)
    samples = np.concatenate([c for _, c in _sample_chunks(forecast, forecast.mean, n_samples, seed)])
    limit = 2.0 * float(person_radius)
    boxes = _sample_boxes(forecast, n_samples, seed)  # (n, S, ...): each sampled path's, as primary and neighbour
    lo, hi = boxes.lo, boxes.hi
    scale = _largest_finite(lo, hi)
    out = np.empty(forecast.n)
    for start in range(0, forecast.n, _CHUNK):
        sl = slice(start, start + _CHUNK)
        # pairs (window, sample s, neighbour): the primary's sample s and the neighbour's sample s
        there = has[sl][..., None, None]  # the neighbours' boxes (m, K, S, 2); none for one not forecast
        lo_far, hi_far = np.where(there, lo[idx[sl]], np.inf), np.where(there, hi[idx[sl]], -np.inf)
        near = _near_pairs(lo[sl][:, :, None], hi[sl][:, :, None],
                           np.swapaxes(lo_far, 1, 2), np.swapaxes(hi_far, 1, 2), limit, scale)
        hits = np.zeros(near.shape, dtype=bool)
        w, s, k = np.nonzero(near)
        if len(w) and boxes.part_lo is not None:  # the parts of the primary's sample s and of the neighbour's
            rows = w + start
            w, s, k = _near_in_a_part((w, s, k), boxes.part_lo[rows, s], boxes.part_hi[rows, s],
                                      boxes.part_lo[idx[rows, k], s], boxes.part_hi[idx[rows, k], s], limit, scale)
        if len(w):
            rows = w + start  # the windows in the whole batch
            hits[w, s, k] = _pair_collisions(samples[rows, s], samples[idx[rows, k], s],
                                             np.ones((len(w), samples.shape[2]), dtype=bool), limit, inter_parts)
        out[sl] = hits.any(axis=-1).mean(axis=1)
    return out


# ------------------------------------------------------- joint errors
def scene_index(windows: Windows) -> np.ndarray:
    """Scene of each window as an integer ``0 .. n_scenes - 1``, shape ``(n,)`` (by ``scene_id``)."""
    return np.unique(windows.scene_id, return_inverse=True)[1].reshape(-1)


def joint_errors(
    forecast: Forecast,
    truth: Windows,
    k: int = DEFAULT_K,
    seed: int = SAMPLE_SEED,
    selection: str = "joint",
) -> tuple[np.ndarray, np.ndarray]:
    """Joint best-of-K ADE and FDE of each window's scene (see the module docstring).

    Parameters
    ----------
    forecast : Forecast
        With samples, or a covariance to draw them from; a deterministic
        forecast counts as one sample (its mean).
    truth : Windows
        The ``n`` test windows with futures ``(n, horizon, 2)``; scenes by ``scene_id``.
    k : int
        Samples considered.
    seed : int
        Seed of the draws of a Gaussian forecast.
    selection : {"joint", "independent"}
        ``jfde`` from the sample chosen by ``jade``, or its own minimum.

    Returns
    -------
    jade : ndarray, shape (n,)
    jfde : ndarray, shape (n,)
        Metres; every window of a scene carries the scene's value.
    """
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if not isinstance(truth, Windows) or truth.future is None:
        raise TypeError("truth must be the test Windows with their futures")
    if truth.future.shape != forecast.mean.shape:
        raise ValueError(f"truth futures have shape {truth.future.shape}, the forecast mean {forecast.mean.shape}")
    # the leaderboard's k: each sampled path's errors are those of the shared pass min_ade_k reads (sample_errors
    # of the same draws: the same numbers), when that pass was made for this forecast
    stats = kept_sample_statistics(forecast, truth.future, n_samples=SAMPLE_METRIC_SAMPLES, seed=seed, k=k) \
        if forecast.is_probabilistic and k == shared_k(SAMPLE_METRIC_SAMPLES) else None
    if stats is not None:
        ade_s, fde_s = stats.sample_errors
    else:
        if forecast.is_probabilistic:
            chunks = _sample_chunks(forecast, truth.future, k, seed)
        else:
            chunks = [(slice(0, forecast.n), forecast.mean[:, None])]
        ade_parts, fde_parts = [], []
        for sl, samples in chunks:
            err = np.linalg.norm(samples - truth.future[sl][:, None], axis=-1)  # (c, S, horizon)
            ade_parts.append(err.mean(axis=-1))
            fde_parts.append(err[..., -1])
        ade_s, fde_s = np.concatenate(ade_parts), np.concatenate(fde_parts)  # (n, S)
    scene = scene_index(truth)
    n_scenes = int(scene.max()) + 1 if scene.size else 0
    size = np.bincount(scene, minlength=n_scenes).astype(np.float64)[:, None]
    scene_ade = np.zeros((n_scenes, ade_s.shape[1]))
    scene_fde = np.zeros_like(scene_ade)
    np.add.at(scene_ade, scene, ade_s)
    np.add.at(scene_fde, scene, fde_s)
    scene_ade /= size
    scene_fde /= size
    best = np.argmin(scene_ade, axis=1)
    jade_c = scene_ade[np.arange(n_scenes), best]
    jfde_c = scene_fde[np.arange(n_scenes), best] if selection == "joint" else scene_fde.min(axis=1)
    return jade_c[scene], jfde_c[scene]


def jade(forecast: Forecast, truth: Windows, k: int = DEFAULT_K, seed: int = SAMPLE_SEED) -> np.ndarray:
    """Joint best-of-K ADE of each window's scene, shape ``(n,)``, metres."""
    return joint_errors(forecast, truth, k, seed)[0]


def jfde(
    forecast: Forecast, truth: Windows, k: int = DEFAULT_K, seed: int = SAMPLE_SEED, selection: str = "joint"
) -> np.ndarray:
    """Joint best-of-K FDE of each window's scene, shape ``(n,)``, metres (sample chosen by ``jade``)."""
    return joint_errors(forecast, truth, k, seed, selection)[1]
