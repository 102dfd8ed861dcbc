"""The mode of each sample path of a showcase window, for the figure that colours paths by mode.

Two rules, one per kind of forecast (:func:`assign_modes`):

* **A mixture forecast** (its record keeps the component each showcase path
  was drawn from, :func:`toolkit.scoring.job.showcase_arrays`) with at most
  :data:`MAX_MODES` components: a path's mode is the component it was drawn
  from, and a mode's weight is the component's mixture weight. Component
  ``k`` takes colour ``k`` of :data:`MODE_COLOURS` in every window of the
  predictor (a network's component ``k`` is the same output head
  everywhere).
* **Plain samples** (MC dropout, the constant-velocity sampler, prediction files' samples:
  their ``modes`` metric is empty, they have no components), and mixtures of
  more than :data:`MAX_MODES` components (MC dropout over a Gaussian head,
  one component per pass): the paths' endpoints clustered by seeded k-means
  (:func:`endpoint_modes`), a mode's weight being its share of the paths, the
  modes numbered by that share (the largest first, colour 0).

The number of clusters follows one rule: for ``K = 2 ..``
:data:`MAX_ENDPOINT_MODES`, ``r_K`` is the within-cluster sum of squares of
the best ``K``-clustering over that of the best ``(K - 1)``-clustering; ``K``
is the one of the smallest ``r_K``, provided it is at most
:data:`SPLIT_RATIO` and every cluster holds at least :data:`MIN_MODE_SHARE`
of the paths (else one mode). A Gaussian cloud never gets there (the best
split of a normal distribution leaves 36 % of its variance along that axis,
``1 - 2/pi``, and more in 2-D; measured on 30 paths, no split in 600
clouds of aspect 1 to 10), two branches do once their endpoints lie some 6
standard deviations apart (three clouds in four at 6, every one at 8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MODE_COLOURS", "MAX_MODES", "MAX_ENDPOINT_MODES", "SPLIT_RATIO", "MIN_MODE_SHARE", "KMEANS_SEED",
           "ModeAssignment", "assign_modes", "mode_rule", "endpoint_modes", "kmeans"]

#: The colours of modes, in order: Okabe and Ito's qualitative palette without its yellow (too pale on white)
#: and black (the truth's), then two of Tol's (olive, wine). Mode ``k`` is always colour ``k``.
MODE_COLOURS = ("#E69F00", "#56B4E9", "#009E73", "#D55E00", "#CC79A7", "#0072B2", "#999933", "#882255")
#: A mixture of at most this many components is coloured by component; one of more, by endpoint clusters.
MAX_MODES = len(MODE_COLOURS)
#: Most clusters the endpoints of plain samples are split into.
MAX_ENDPOINT_MODES = 5
#: Largest ratio of within-cluster sums of squares (K clusters over K - 1) that counts as a split into modes.
SPLIT_RATIO = 0.2
#: Smallest share of the paths a cluster must hold for its clustering to count.
MIN_MODE_SHARE = 0.1
#: Seed of the k-means initialisations (k-means++), so that the same paths always get the same modes.
KMEANS_SEED = 0
#: Initialisations of k-means per K; the clustering of the smallest sum of squares is kept.
KMEANS_RESTARTS = 8
#: Most Lloyd iterations per initialisation.
KMEANS_ITERATIONS = 100


@dataclass(frozen=True)
class ModeAssignment:
    """The modes of one window's sample paths.

    Attributes
    ----------
    labels : ndarray of int, shape (S,)
        The mode of each path, an index into ``weights`` (and the colour index in :data:`MODE_COLOURS`).
    weights : ndarray, shape (n_modes,)
        Each mode's weight: its mixture weight (rule ``"component"``) or its share of the paths
        (``"endpoints"``).
    rule : str
        ``"component"``: the component each path was drawn from; ``"endpoints"``: k-means of the endpoints.
    """

    labels: np.ndarray
    weights: np.ndarray
    rule: str

    @property
    def n_modes(self) -> int:
        """Modes with at least one path."""
        return int(np.unique(self.labels).size)

    def colour(self, mode: int) -> str:
        """The colour of a mode (:data:`MODE_COLOURS`, cycled past its end)."""
        return MODE_COLOURS[int(mode) % len(MODE_COLOURS)]


def mode_rule(components: np.ndarray | None, weights: np.ndarray | None) -> str:
    """``"component"`` when paths come with their components of a mixture of at most :data:`MAX_MODES`
    components (``weights`` ``(K,)``), else ``"endpoints"``."""
    return "component" if components is not None and weights is not None and len(weights) <= MAX_MODES \
        else "endpoints"


def assign_modes(samples: np.ndarray, components: np.ndarray | None = None,
                 weights: np.ndarray | None = None) -> ModeAssignment:
    """The mode of each sample path of one window, by the rules of this module.

    Parameters
    ----------
    samples : ndarray, shape (S, horizon, 2)
    components : ndarray of int, shape (S,), optional
        The mixture component each path was drawn from.
    weights : ndarray, shape (K,), optional
        The mixture's weights (needed with ``components``).
    """
    samples = np.asarray(samples, dtype=np.float64)
    if mode_rule(components, weights) == "component":
        return ModeAssignment(np.asarray(components, dtype=np.int64), np.asarray(weights, dtype=np.float64),
                              "component")
    labels = endpoint_modes(samples)
    shares = np.bincount(labels, minlength=int(labels.max(initial=0)) + 1) / max(len(labels), 1)
    return ModeAssignment(labels, shares, "endpoints")


def kmeans(points: np.ndarray, k: int, seed: int = KMEANS_SEED) -> tuple[np.ndarray, float]:
    """The best of :data:`KMEANS_RESTARTS` seeded k-means++ runs on ``points`` ``(S, d)``: labels ``(S,)``, SSE.

    Deterministic for given points, ``k`` and ``seed``.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    rng = np.random.default_rng(seed)
    best_labels, best_sse = np.zeros(n, dtype=np.int64), math.inf
    for _ in range(KMEANS_RESTARTS):
        centres = points[[int(rng.integers(n))]]
        while len(centres) < k:  # k-means++: the next centre with probability by squared distance
            d2 = ((points[:, None] - centres[None]) ** 2).sum(axis=2).min(axis=1)
            total = d2.sum()
            nxt = int(rng.choice(n, p=d2 / total)) if total > 0 else int(rng.integers(n))
            centres = np.vstack([centres, points[nxt]])
        labels = np.full(n, -1, dtype=np.int64)
        for _ in range(KMEANS_ITERATIONS):
            new = ((points[:, None] - centres[None]) ** 2).sum(axis=2).argmin(axis=1)
            if np.array_equal(new, labels):
                break
            labels = new
            centres = np.array([points[labels == j].mean(axis=0) if np.any(labels == j) else centres[j]
                                for j in range(k)])
        sse = float(((points - centres[labels]) ** 2).sum())
        if sse < best_sse - 1e-12:
            best_labels, best_sse = labels, sse
    return best_labels, best_sse


def endpoint_modes(samples: np.ndarray) -> np.ndarray:
    """Modes of plain sample paths ``(S, horizon, 2)``: k-means of their endpoints, ``K`` by the module's rule.

    Returns
    -------
    ndarray of int, shape (S,)
        Mode of each path, ``0`` the mode of the most paths (ties: the one whose first path comes first).
    """
    ends = np.asarray(samples, dtype=np.float64)[:, -1]
    n = len(ends)
    min_size = max(2, math.ceil(MIN_MODE_SHARE * n))
    sse = [float(((ends - ends.mean(axis=0)) ** 2).sum())] if n else [0.0]
    found: dict[int, np.ndarray] = {1: np.zeros(n, dtype=np.int64)}
    best_k, best_ratio = 1, SPLIT_RATIO
    for k in range(2, min(MAX_ENDPOINT_MODES, n // min_size) + 1):
        if sse[-1] <= 0:
            break
        labels, value = kmeans(ends, k)
        ratio = value / sse[-1]
        sse.append(value)
        found[k] = labels
        if np.bincount(labels, minlength=k).min() >= min_size and ratio <= best_ratio:
            best_k, best_ratio = k, ratio
    return _by_size(found[best_k])


def _by_size(labels: np.ndarray) -> np.ndarray:
    """Labels renumbered by cluster size, the largest ``0`` (ties: first appearance first)."""
    ids, first, counts = np.unique(labels, return_index=True, return_counts=True)
    order = sorted(range(len(ids)), key=lambda j: (-counts[j], first[j]))
    rank = {int(ids[j]): r for r, j in enumerate(order)}
    return np.array([rank[int(x)] for x in labels], dtype=np.int64)
