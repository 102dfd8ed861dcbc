"""Strata of test windows: trajectory categories, difficulty tiers and observed speed, the same for every predictor.

``compare --by category``, ``--by difficulty`` and ``--by speed`` add
leaderboard rows per stratum of the test windows. A window's stratum depends
only on its track and its neighbours (ground truth), never on the
predictor scored, so it is computed once per
split, here, and the per-window values of every predictor are cut by the
same masks (:mod:`toolkit.results.aggregate`).

Categories (:func:`toolkit.metrics.categories.trajectory_categories`)
need a constant-velocity Kalman forecast for the linearity check, and
difficulty tiers cut the same forecast's FDE at its tertiles
(:func:`toolkit.metrics.categories.difficulty_tiers`). That reference is
:data:`REFERENCE_PREDICTOR` with its quick budgets, fitted on the split's
training and validation windows with seed 0, whatever the compared
predictors' settings, so the strata of a split never change with them.

Strata
------
``category``
    ``static``, ``linear``, ``interacting``, ``non_interacting`` (a
    partition: each window is in exactly one), then the sub-types of
    ``interacting`` as ``interacting:leader_follower``,
    ``interacting:collision_avoidance``, ``interacting:group`` and
    ``interacting:other``. Sub-types **overlap** (a window can be a
    leader-follower and a group at once); ``other`` holds the interacting
    windows of no other sub-type, so the sub-types together cover
    ``interacting`` but their counts may sum to more.
``difficulty``
    ``easy``, ``medium``, ``hard`` (a partition).
``speed``
    ``speed_q1`` (slowest) to ``speed_q5`` (fastest), a partition by the mean
    speed over a window's observed steps
    (:func:`toolkit.predictors.recalibration.mean_observed_speed`, m/s) cut at
    the quintiles of the same speed over the split's **test** windows, i.e.
    per scene (:func:`speed_edges`), as the difficulty tiers are cut: a
    window is in ``speed_q<k>`` when its speed lies in ``(edge_{k-1},
    edge_k]`` (``speed_q1``: at most ``edge_1``). Per scene, not pooled over
    scenes, nor the training windows': each stratum holds a fifth of the
    scene's windows up to ties, so the question "is the coverage of this
    scene's slowest and fastest walkers nominal?" is asked of every scene,
    also of ETH whose walkers are faster than the other scenes' (edges pooled
    over the five scenes' test windows under ``loo`` put 65 % of ETH's
    windows in the top stratum). Ties go to the lower stratum: HOTEL's test
    windows under ``loo`` stand still (speed 0) in 22 % of cases, so its
    first edge is 0 and ``speed_q1`` holds exactly those (with half-open
    ``[edge_{k-1}, edge_k)`` bins it would be empty). A stratum is empty only
    when two edges are equal, i.e. when one speed is shared by more than a
    fifth of the windows beyond the first. The strata depend only on the
    observed steps, so they need no reference forecast and no neighbours.
"""

from __future__ import annotations

import numpy as np

from toolkit.choices import STRATIFICATIONS
from toolkit.data.protocols import Split
from toolkit.errors import ConfigError, did_you_mean
from toolkit.metrics.categories import CATEGORIES, SUBTYPES, TIERS, difficulty_tiers, trajectory_categories
from toolkit.predictors.recalibration import mean_observed_speed
from toolkit.predictors.registry import create_predictor
from toolkit.windows import Windows

__all__ = [
    "STRATIFICATIONS", "REFERENCE_PREDICTOR", "STRATUM_COLUMN", "WHOLE", "SUBTYPE_PREFIX", "stratum_names",
    "partition_names", "check_by", "reference_forecast", "window_strata", "SPEED_STRATA", "speed_edges",
    "speed_strata",
]

#: The constant-velocity Kalman filter behind the linearity check and the difficulty tiers.
REFERENCE_PREDICTOR = "kalman-cv"
#: The CSV column naming a row's stratum.
STRATUM_COLUMN = "stratum"
#: The stratum of a row over all test windows.
WHOLE = "all"
#: Prefix of the sub-types of ``interacting``.
SUBTYPE_PREFIX = "interacting:"
#: The observed-speed strata, slowest first: quintiles of the scene's test windows' speeds.
SPEED_STRATA = tuple(f"speed_q{k}" for k in range(1, 6))


def partition_names(by: str) -> tuple[str, ...]:
    """The strata of ``by`` that partition the test windows (each window in exactly one)."""
    return {"category": tuple(CATEGORIES), "speed": SPEED_STRATA}.get(by, tuple(TIERS))


def stratum_names(by: str) -> tuple[str, ...]:
    """Every stratum of ``by`` in row order: the partition, then (categories) the overlapping sub-types."""
    if by == "category":
        return tuple(CATEGORIES) + tuple(SUBTYPE_PREFIX + s for s in SUBTYPES)
    return partition_names(by)


def speed_edges(test: Windows) -> np.ndarray:
    """The four inner quintiles ``(4,)`` of the mean observed speed (m/s) of one scene's test windows.

    Raises
    ------
    ConfigError
        When there are no test windows to take them from.
    """
    if len(test) == 0:
        raise ConfigError("speed strata need test windows: their quintiles cut them")
    return np.quantile(mean_observed_speed(test), np.arange(1, len(SPEED_STRATA)) / len(SPEED_STRATA))


def speed_strata(test: Windows, edges: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Masks ``(n,)`` of the test windows per speed stratum: ``speed_q<k>`` holds speeds in ``(edge_{k-1}, edge_k]``.

    ``edges`` (default: :func:`speed_edges` of ``test``) are the four inner cuts, ascending.
    """
    edges = speed_edges(test) if edges is None else np.asarray(edges, dtype=np.float64)
    bins = np.searchsorted(edges, mean_observed_speed(test), side="left")  # a tie at an edge: the lower stratum
    return {name: bins == k for k, name in enumerate(SPEED_STRATA)}


def check_by(by: str | list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """``--by`` as a tuple of :data:`STRATIFICATIONS` (comma-separated text or a list).

    Raises
    ------
    ConfigError
        For an unknown name (with the closest known one).
    """
    if by is None:
        return ()
    items = [t.strip().lower() for t in (by.split(",") if isinstance(by, str) else by) if str(t).strip()]
    for item in items:
        if item not in STRATIFICATIONS:
            raise ConfigError(f"unknown --by {item!r}{did_you_mean(item, STRATIFICATIONS)}; "
                              f"known: {', '.join(STRATIFICATIONS)}")
    return tuple(dict.fromkeys(items))


def reference_forecast(split: Split) -> np.ndarray:
    """Mean forecast ``(n, pred_len, 2)`` of :data:`REFERENCE_PREDICTOR` (quick budgets, seed 0) on the test windows.

    Fitted on the split's training and validation windows; fed the observed
    steps of the test windows only.
    """
    kalman = create_predictor(REFERENCE_PREDICTOR, quick=True, overrides={"seed": 0})
    kalman.fit(split.train, split.val if len(split.val) else None)
    return np.asarray(kalman.predict(split.test.observed(), split.test.pred_len, seed=0).mean)


def window_strata(split: Split, by: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Masks of the test windows per stratum (see the module docstring).

    Parameters
    ----------
    split : Split
        For ``category`` and ``difficulty``, its test windows must carry
        neighbours (``make_split(..., neighbours=True)``); ``speed`` needs none.
    by : tuple of str
        Among :data:`STRATIFICATIONS`.

    Returns
    -------
    dict
        Stratum name to a boolean mask ``(n,)`` over the test windows, in
        :func:`stratum_names` order (empty strata included).
    """
    by = check_by(tuple(by))
    if not by:
        return {}
    test = split.test
    out: dict[str, np.ndarray] = {}
    if {"category", "difficulty"} & set(by):
        if test.neighbours is None:
            raise ConfigError(f"strata of {split.dataset} need test windows with neighbours")
        if test.cut_short:
            raise ConfigError(f"strata of {split.dataset} need whole test futures; the {split.windows!r} windows "
                              "cut some short")
        reference = reference_forecast(split)
        if "category" in by:
            cats = trajectory_categories(test, reference)
            for c in CATEGORIES:
                out[c] = cats.category == c
            for s in SUBTYPES:
                out[SUBTYPE_PREFIX + s] = np.asarray(getattr(cats, s), dtype=bool)
        if "difficulty" in by:
            fde = np.linalg.norm(reference[:, -1] - test.future[:, -1], axis=-1)
            tiers, _ = difficulty_tiers(fde)
            for t in TIERS:
                out[t] = tiers == t
    if "speed" in by:  # the observed pace alone: no reference forecast, no neighbours
        out.update(speed_strata(test))
    return out
