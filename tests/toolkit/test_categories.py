"""Trajectory categories, difficulty tiers and strata (toolkit.metrics.categories) on hand-made tracks."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.cutting import track_windows
from toolkit.data.recordings import Recording
from toolkit.metrics.categories import (
    CATEGORIES,
    difficulty_tiers,
    stratified_means,
    stratify,
    trajectory_categories,
)
from toolkit.windows import Neighbours, Windows

OBS, PRED = 8, 12
T = OBS + PRED
STEP = 10.0
DT = 0.4


def straight(start, velocity, steps=T):
    return np.asarray(start, float) + np.outer(np.arange(steps), velocity) * DT


def tracks() -> dict[int, np.ndarray]:
    """One 20-step track per pedestrian id; groups of pedestrians lie 50 m apart."""
    t = np.arange(T)
    out = {}
    # 1 standing (drifting 1.5 cm a step, 0.29 m in all)
    out[1] = np.stack([0.015 * t, np.zeros(T)], axis=1)
    # 2 straight, alone
    out[2] = straight([0.0, 50.0], [1.2, 0.0])
    # 3 turning, alone: along x while observed, then along y
    turn = straight([0.0, 100.0], [1.0, 0.0], OBS)
    out[3] = np.concatenate([turn, turn[-1] + straight([0.0, 0.0], [0.0, 1.0], PRED + 1)[1:]])
    # 4 follows 5: observed at 1.5 m/s, then slows to 0.5 m/s, 2 m behind 5 (who walks 0.5 m/s throughout)
    follow = straight([0.0, 150.0], [1.5, 0.0], OBS)
    out[4] = np.concatenate([follow, follow[-1] + straight([0.0, 0.0], [0.5, 0.0], PRED + 1)[1:]])
    out[5] = straight([follow[-1, 0] + 2.0 - 0.2 * (OBS - 1), 150.0], [0.5, 0.0])
    # 6 avoids 7, who walks straight at it (0.1 m to the side): 6 steps 1.5 m aside while predicted
    out[7] = straight([12.0, 200.1], [-1.2, 0.0])
    aside = np.concatenate([np.zeros(OBS), np.linspace(0.0, -1.5, PRED + 1)[1:]])
    out[6] = straight([0.0, 200.0], [1.2, 0.0]) + np.stack([np.zeros(T), aside], axis=1)
    # 8 and 9 walk side by side 0.6 m apart and turn together by 45 degrees
    heading = np.concatenate([np.zeros(OBS), np.full(PRED, np.pi / 4)])
    steps = np.stack([np.cos(heading), np.sin(heading)], axis=1) * DT
    path = np.concatenate([[[0.0, 250.0]], [0.0, 250.0] + np.cumsum(steps[1:], axis=0)])
    out[8], out[9] = path, path + [0.0, 0.6]
    return out


def hand_windows():
    rows = [(t * STEP, float(p), x, y) for p, xy in tracks().items() for t, (x, y) in enumerate(xy)]
    arr = np.array(rows)
    rec = Recording("cat", arr[np.lexsort((arr[:, 1], arr[:, 0]))], STEP, DT)
    w = track_windows(rec, OBS, PRED, neighbours=True)
    assert len(w) == 9
    return w


def cv_reference(w):
    """Constant velocity of the last observed step: a stand-in for the Kalman filter, exact on straight tracks."""
    v = w.obs[:, -1] - w.obs[:, -2]
    return w.obs[:, -1][:, None] + v[:, None] * np.arange(1, PRED + 1)[None, :, None]


def test_hand_made_tracks_get_their_categories():
    w = hand_windows()
    cats = trajectory_categories(w, cv_reference(w))
    by_agent = dict(zip(w.agent, cats.category))
    assert by_agent == {
        "cat:1": "static", "cat:2": "linear", "cat:3": "non_interacting", "cat:4": "interacting",
        "cat:5": "linear", "cat:6": "interacting", "cat:7": "linear", "cat:8": "interacting",
        "cat:9": "interacting",
    }
    label = dict(zip(w.agent, cats.subtype_label()))
    assert label["cat:4"] == "leader_follower"
    assert label["cat:6"] == "collision_avoidance"
    assert label["cat:8"] == label["cat:9"] == "group"
    counts = cats.counts()
    assert [counts[c] for c in CATEGORIES] == [1, 3, 4, 1]
    assert counts["leader_follower"] == 1 and counts["collision_avoidance"] == 1 and counts["group"] == 2
    assert counts["other"] == 0


def test_thresholds_move_windows_between_categories():
    w = hand_windows()
    ref = cv_reference(w)
    # a lenient linearity threshold makes the slow-down of 4 (FDE 4.8 m) "linear"
    loose = dict(zip(w.agent, trajectory_categories(w, ref, linear_threshold=5.0).category))
    assert loose["cat:4"] == "linear"
    strict = dict(zip(w.agent, trajectory_categories(w, ref, static_threshold=0.01).category))
    assert strict["cat:1"] != "static"


def test_without_the_neighbour_an_interaction_is_unexplained():
    w = hand_windows()
    alone = w.subset(np.flatnonzero(w.agent == "cat:4"))
    nb = alone.neighbours
    empty = Neighbours(nb.obs[:, :0], nb.future[:, :0], nb.mask[:, :0], nb.agent[:, :0])
    lonely = Windows(alone.obs, alone.future, alone.agent, alone.start_frame, alone.source, alone.dt, empty)
    assert trajectory_categories(lonely, cv_reference(lonely)).category.tolist() == ["non_interacting"]


def test_categories_check_their_inputs():
    w = hand_windows()
    with pytest.raises(ValueError, match="futures"):
        trajectory_categories(w.observed(), np.zeros((9, PRED, 2)))
    plain = Windows(w.obs, w.future, w.agent, w.start_frame, w.source, w.dt)
    with pytest.raises(ValueError, match="neighbours"):
        trajectory_categories(plain, np.zeros((9, PRED, 2)))
    with pytest.raises(ValueError, match="reference must have"):
        trajectory_categories(w, np.zeros((9, PRED - 1, 2)))


def test_difficulty_tiers_by_tertiles_and_fixed_thresholds():
    fde = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9])
    tiers, (lo, hi) = difficulty_tiers(fde)
    assert tiers.tolist() == ["easy"] * 3 + ["medium"] * 3 + ["hard"] * 3
    assert lo == pytest.approx(0.3666666) and hi == pytest.approx(0.6333333)
    tiers, used = difficulty_tiers(fde, thresholds=(0.25, 0.85))
    assert used == (0.25, 0.85) and tiers.tolist().count("medium") == 6
    with pytest.raises(ValueError, match="increasing"):
        difficulty_tiers(fde, thresholds=(1.0, 0.5))


def test_strata_counts_sum_to_the_whole_and_means_weight_back_to_the_overall_mean():
    rng = np.random.default_rng(0)
    values = rng.gamma(2.0, size=500)
    labels = rng.choice(["static", "linear", "interacting", "non_interacting"], size=500, p=[0.1, 0.4, 0.3, 0.2])
    means = stratified_means(values, labels)
    assert sum(c for c, _ in means.values()) == 500
    assert sum(c * m for c, m in means.values()) / 500 == pytest.approx(values.mean(), rel=1e-12)
    tiers, _ = difficulty_tiers(rng.gamma(1.0, size=500))
    by_tier = stratified_means(values, tiers)
    assert sorted(by_tier) == ["easy", "hard", "medium"]
    assert sum(c * m for c, m in by_tier.values()) / 500 == pytest.approx(values.mean(), rel=1e-12)
    # curves split along their first axis too
    curves = rng.random((500, 4))
    parts = stratify(curves, labels)
    assert sum(p.shape[0] for p in parts.values()) == 500 and all(p.shape[1] == 4 for p in parts.values())
    with pytest.raises(ValueError, match="labels must have shape"):
        stratify(values, labels[:-1])
