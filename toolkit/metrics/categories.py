"""Trajectory categories (Trajnet++), difficulty tiers, and per-stratum splits of metric values.

Categories are labels of test windows computed from their **true** paths
(observed and future steps) and their neighbours, for stratifying results;
no predictor ever sees them.

Categories (Trajnet++, Kothari et al., 2021)
--------------------------------------------
Checked in this order, the first that applies wins (as Trajnet++'s
``get_type``):

``static``
    The pedestrian moves less than ``static_threshold`` (1.0 m) between the
    first observed and the last future position.
``linear``
    Otherwise, when a constant-velocity Kalman filter fed the observed steps
    predicts the last future position within ``linear_threshold`` (1.0 m,
    the value of Trajnet++'s dataset code; earlier releases used 0.5 m). The
    filter's forecast is given by the caller (``reference``, e.g. the mean of
    ``kalman-cv`` fitted on the training windows), so the same forecast also
    sets the difficulty tier.
``interacting``
    Otherwise, when during the predicted steps some neighbour is in front
    (the direction to it within +-15 degrees of the pedestrian's heading)
    closer than 5 m, or forms a group with the pedestrian (below).
``non_interacting``
    Every other (non-linear) window.

Sub-types of ``interacting`` windows (several may hold; ``other`` when none
does). Headings are displacements over 3 steps (``p_t - p_{t-3}``) at the
predicted steps ``t``; a neighbour counts only at steps where it is present
(at ``t`` and ``t - 3`` for its heading):

``leader_follower``
    A neighbour in front (+-15 degrees, closer than 5 m) walking the same way
    (its heading within +-15 degrees of the pedestrian's) for at least 5
    predicted steps.
``collision_avoidance``
    A neighbour in front (+-15 degrees, closer than 5 m) walking towards the
    pedestrian (its heading within 180 +- 15 degrees) at some predicted step.
``group``
    A neighbour beside the pedestrian (direction within 90 +- 45 or
    270 +- 45 degrees, closer than 5 m) at some predicted step, present at
    every step of the window, at a mean distance below 0.8 m with a
    standard deviation below 0.2 m over the window.

Difficulty tiers
----------------
As UniTraj grades scenarios by the error of a Kalman filter:
:func:`difficulty_tiers` cuts the constant-velocity Kalman filter's FDE per
window into ``easy`` / ``medium`` / ``hard`` at the tertiles of the values
given (the test set's own, by default) or at fixed thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.windows import Windows

__all__ = [
    "CATEGORIES",
    "SUBTYPES",
    "TIERS",
    "TrajectoryCategories",
    "trajectory_categories",
    "difficulty_tiers",
    "stratify",
    "stratified_means",
]

#: Top-level categories, in Trajnet++'s order (types I-IV).
CATEGORIES = ("static", "linear", "interacting", "non_interacting")
#: Sub-types of interacting windows (Trajnet++ IIIa-IIId).
SUBTYPES = ("leader_follower", "collision_avoidance", "group", "other")
#: Difficulty tiers, easiest first.
TIERS = ("easy", "medium", "hard")

STATIC_THRESHOLD = 1.0
LINEAR_THRESHOLD = 1.0
INTERACTION_DISTANCE = 5.0
FRONT_RANGE = 15.0
HEADING_RANGE = 15.0
LEADER_MIN_STEPS = 5
GROUP_SIDE_RANGE = 45.0
GROUP_DISTANCE = 0.8
GROUP_STD = 0.2
HEADING_STRIDE = 3


@dataclass(frozen=True)
class TrajectoryCategories:
    """Categories of ``n`` windows.

    Attributes
    ----------
    category : ndarray of str, shape (n,)
        One of :data:`CATEGORIES`.
    leader_follower, collision_avoidance, group, other : ndarray of bool, shape (n,)
        Sub-types; all ``False`` outside ``interacting``.
    """

    category: np.ndarray
    leader_follower: np.ndarray
    collision_avoidance: np.ndarray
    group: np.ndarray
    other: np.ndarray

    def subtype_label(self) -> np.ndarray:
        """One disjoint label per window, shape ``(n,)``: the category, or for interacting
        windows their sub-types joined by ``+`` (e.g. ``"leader_follower+group"``)."""
        out = self.category.astype(object).copy()
        flags = np.stack([getattr(self, s) for s in SUBTYPES], axis=1)
        for i in np.flatnonzero(self.category == "interacting"):
            out[i] = "+".join(s for s, f in zip(SUBTYPES, flags[i]) if f)
        return out.astype(str)

    def counts(self) -> dict[str, int]:
        """Windows per category, then per sub-type (sub-types may overlap)."""
        out = {c: int(np.sum(self.category == c)) for c in CATEGORIES}
        out.update({s: int(np.sum(getattr(self, s))) for s in SUBTYPES})
        return out


def _angle_within(angle: np.ndarray, centre: float, half_range: float) -> np.ndarray:
    """Whether angles (degrees) lie in ``(centre - half_range, centre + half_range]`` on the circle."""
    diff = np.mod(angle - centre + 180.0, 360.0) - 180.0
    return (diff > -half_range) & (diff <= half_range)


def _heading(path: np.ndarray, stride: int) -> np.ndarray:
    """Angle (degrees) of ``p_t - p_{t-stride}`` for ``t >= stride``; shape ``(..., T - stride)``."""
    d = path[..., stride:, :] - path[..., :-stride, :]
    return np.degrees(np.arctan2(d[..., 1], d[..., 0]))


def trajectory_categories(
    windows: Windows,
    reference: np.ndarray,
    *,
    static_threshold: float = STATIC_THRESHOLD,
    linear_threshold: float = LINEAR_THRESHOLD,
) -> TrajectoryCategories:
    """Trajnet++ categories of windows (see the module docstring).

    Parameters
    ----------
    windows : Windows
        With futures ``(n, pred_len, 2)`` and neighbours (positions and futures).
    reference : ndarray, shape (n, pred_len, 2)
        Forecast mean of a constant-velocity Kalman filter from the observed
        steps (the linearity check).
    static_threshold, linear_threshold : float
        Metres.

    Returns
    -------
    TrajectoryCategories
    """
    if windows.future is None:
        raise ValueError("trajectory_categories needs windows with their futures")
    nb = windows.neighbours
    if nb is None or nb.future is None:
        raise ValueError("trajectory_categories needs windows with neighbours (build them with neighbours=True)")
    reference = np.asarray(reference, dtype=np.float64)
    if reference.shape != windows.future.shape:
        raise ValueError(f"reference must have the futures' shape {windows.future.shape}, got {reference.shape}")
    obs_len = windows.obs_len
    path = np.concatenate([windows.obs, windows.future], axis=1)  # (n, T, 2)
    others = np.concatenate([nb.obs, nb.future], axis=2)  # (n, K, T, 2)
    present = nb.mask  # (n, K, T)
    n, k, t_len = present.shape

    static = np.linalg.norm(path[:, -1] - path[:, 0], axis=-1) < static_threshold
    linear = ~static & (np.linalg.norm(reference[:, -1] - windows.future[:, -1], axis=-1) < linear_threshold)

    s = HEADING_STRIDE
    steps = np.arange(max(obs_len, s), t_len)  # predicted steps with a heading
    safe = np.where(present[..., None], others, 0.0)
    heading = _heading(path, s)[:, steps - s]  # (n, P)
    rel = safe[:, :, steps] - path[:, None, steps]  # (n, K, P, 2)
    dist = np.linalg.norm(rel, axis=-1)
    bearing = np.degrees(np.arctan2(rel[..., 1], rel[..., 0])) - heading[:, None]
    nb_heading = _heading(safe, s)[:, :, steps - s] - heading[:, None]
    here = present[:, :, steps]
    heading_known = here & present[:, :, steps - s]
    near = here & (dist < INTERACTION_DISTANCE)
    front = near & _angle_within(bearing, 0.0, FRONT_RANGE)
    same_way = heading_known & _angle_within(nb_heading, 0.0, HEADING_RANGE)
    towards = heading_known & _angle_within(nb_heading, 180.0, HEADING_RANGE)
    side = near & (_angle_within(bearing, 90.0, GROUP_SIDE_RANGE) | _angle_within(bearing, 270.0, GROUP_SIDE_RANGE))

    full_dist = np.linalg.norm(safe - path[:, None], axis=-1)  # (n, K, T)
    always = present.all(axis=2)
    with np.errstate(invalid="ignore"):
        mean_d = np.where(always, full_dist.mean(axis=2), np.inf)
        std_d = np.where(always, full_dist.std(axis=2), np.inf)
    grouped = (side.any(axis=2) & always & (mean_d < GROUP_DISTANCE) & (std_d < GROUP_STD)).any(axis=1)

    interacting = ~static & ~linear & (front.any(axis=(1, 2)) | grouped)
    leader = interacting & ((front & same_way).sum(axis=2) >= LEADER_MIN_STEPS).any(axis=1)
    avoid = interacting & (front & towards).any(axis=(1, 2))
    group = interacting & grouped
    other = interacting & ~leader & ~avoid & ~group

    category = np.full(n, "non_interacting", dtype=object)
    category[interacting] = "interacting"
    category[linear] = "linear"
    category[static] = "static"
    return TrajectoryCategories(category.astype(str), leader, avoid, group, other)


def difficulty_tiers(
    reference_fde: np.ndarray, thresholds: tuple[float, float] | None = None
) -> tuple[np.ndarray, tuple[float, float]]:
    """Difficulty tier of each window from the constant-velocity Kalman filter's FDE.

    Parameters
    ----------
    reference_fde : ndarray, shape (n,)
        FDE (m) of the Kalman filter's forecast per window.
    thresholds : (float, float), optional
        ``easy`` at or below the first, ``hard`` above the second, ``medium``
        between; default: the tertiles of ``reference_fde`` (with many equal
        values, e.g. standing pedestrians the filter predicts exactly, the
        tiers are not of equal size: ties stay together).

    Returns
    -------
    tiers : ndarray of str, shape (n,)
        One of :data:`TIERS`.
    thresholds : (float, float)
        The thresholds used (m).
    """
    fde = np.asarray(reference_fde, dtype=np.float64)
    if fde.ndim != 1 or not np.all(np.isfinite(fde)):
        raise ValueError(f"reference_fde must be finite values of shape (n,), got shape {fde.shape}")
    if thresholds is None:
        if fde.size == 0:
            raise ValueError("reference_fde is empty: no tertiles to cut at; give thresholds")
        lo, hi = (float(v) for v in np.quantile(fde, [1 / 3, 2 / 3]))
    else:
        lo, hi = (float(v) for v in thresholds)
        if not lo <= hi:
            raise ValueError(f"thresholds must be increasing, got {thresholds}")
    tiers = np.where(fde <= lo, TIERS[0], np.where(fde > hi, TIERS[2], TIERS[1]))
    return tiers.astype(str), (lo, hi)


def stratify(values: np.ndarray, labels: np.ndarray) -> dict[str, np.ndarray]:
    """Per-window values split by stratum.

    Parameters
    ----------
    values : ndarray, shape (n, ...)
        Per-window metric values (e.g. what a metric's ``fn`` returns).
    labels : ndarray, shape (n,)
        Stratum of each window (a category, a tier).

    Returns
    -------
    dict
        Label (str, sorted) to the values of its windows, shape ``(n_label, ...)``;
        every window is in exactly one stratum.
    """
    values = np.asarray(values)
    labels = np.asarray(labels).astype(str)
    if labels.shape != values.shape[:1]:
        raise ValueError(f"labels must have shape ({values.shape[0]},), got {labels.shape}")
    return {str(lab): values[labels == lab] for lab in np.unique(labels)}


def stratified_means(values: np.ndarray, labels: np.ndarray) -> dict[str, tuple[int, float]]:
    """Windows and mean value per stratum of ``(n,)`` per-window values.

    Returns
    -------
    dict
        Label to ``(count, mean)``; the counts sum to ``n`` and the
        count-weighted means to the overall mean.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1:
        raise ValueError(f"values must have shape (n,), got {values.shape}")
    return {lab: (int(v.size), float(v.mean())) for lab, v in stratify(values, labels).items()}
