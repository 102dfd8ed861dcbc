"""Neighbours of windows (toolkit.data.neighbours, Windows.neighbours): who, where, and no future leak."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.cutting import social_gan_windows, track_windows
from toolkit.data.neighbours import neighbour_window_index, neighbours_at_frames
from toolkit.data.protocols import split_from_recordings
from toolkit.data.recordings import Recording
from toolkit.data.synthetic import synthetic_recording
from toolkit.windows import Neighbours, Windows

OBS, PRED = 3, 2
STEP = 10.0


def hand_recording() -> Recording:
    """Pedestrian 1 walks along x; 2 stands 1 m beside it; 3 is 3 m away and leaves after frame 10;
    4 appears only at frame 40 (a predicted frame of the first window); 5 stands 2 m away."""
    rows = []
    for t in range(6):
        f = t * STEP
        rows.append((f, 1, float(t), 0.0))
        rows.append((f, 2, 2.0, 1.0))
        rows.append((f, 5, 2.0, -2.0))
        if t <= 1:
            rows.append((f, 3, 2.0 + 3.0, 0.0))
    rows.append((40.0, 4, 2.0, 0.1))
    arr = np.array(rows)
    arr = arr[np.lexsort((arr[:, 1], arr[:, 0]))]
    return Recording("hand", arr, STEP)


def test_hand_made_neighbours_order_positions_and_mask():
    rec = hand_recording()
    w = track_windows(rec, OBS, PRED, neighbours=True, max_neighbours=4)
    first = np.flatnonzero((w.agent == "hand:1") & (w.start_frame == 0.0))[0]
    nb = w.neighbours
    assert nb.obs.shape == (len(w), 4, OBS, 2) and nb.future.shape == (len(w), 4, PRED, 2)
    assert nb.mask.shape == (len(w), 4, OBS + PRED)
    # pedestrian 1 is at (2, 0) at its last observed frame 20: 2 is 1 m away, 5 is 2 m away;
    # 3 left after frame 10 (ranked after those present); 4 appears only in the future (not a neighbour)
    assert list(nb.agent[first]) == ["hand:2", "hand:5", "hand:3", ""]
    np.testing.assert_array_equal(nb.mask[first, 0], [True] * 5)
    np.testing.assert_array_equal(nb.mask[first, 2], [True, True, False, False, False])
    np.testing.assert_array_equal(nb.mask[first, 3], [False] * 5)
    np.testing.assert_allclose(nb.obs[first, 2, :2], [[5.0, 0.0], [5.0, 0.0]])
    assert np.isnan(nb.obs[first, 2, 2]).all() and np.isnan(nb.future[first, 2]).all()
    np.testing.assert_allclose(nb.future[first, 0], [[2.0, 1.0], [2.0, 1.0]])
    assert np.isnan(nb.obs[first, 3]).all()
    # the cut keeps the nearest
    short = track_windows(rec, OBS, PRED, neighbours=True, max_neighbours=1)
    assert list(short.neighbours.agent[first]) == ["hand:2"]


def test_neighbours_are_off_by_default_and_change_nothing_else():
    rec = synthetic_recording(n_agents=8, n_steps=30, seed=3)
    plain = track_windows(rec, 8, 12)
    with_nb = track_windows(rec, 8, 12, neighbours=True)
    assert plain.neighbours is None and with_nb.neighbours is not None
    for name in ("obs", "future", "agent", "start_frame", "source"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(with_nb, name))
    sg_plain, sg_nb = social_gan_windows(rec), social_gan_windows(rec, neighbours=True)
    assert sg_plain.neighbours is None
    np.testing.assert_array_equal(sg_plain.obs, sg_nb.obs)
    np.testing.assert_array_equal(sg_plain.future, sg_nb.future)


def test_observed_keeps_observed_neighbour_steps_and_drops_their_future():
    w = track_windows(hand_recording(), OBS, PRED, neighbours=True, max_neighbours=4)
    hidden = w.observed()
    assert hidden.neighbours.future is None and hidden.neighbours.future_mask is None
    assert hidden.neighbours.mask.shape == (len(w), 4, OBS)
    np.testing.assert_array_equal(hidden.neighbours.obs, w.neighbours.obs)
    np.testing.assert_array_equal(hidden.neighbours.mask, w.neighbours.obs_mask)
    hidden.neighbours.obs[:] = 0.0
    assert not np.all(np.nan_to_num(w.neighbours.obs) == 0.0)


@pytest.mark.parametrize("cut_step", [8, 12, 16])
def test_changing_positions_after_the_last_observed_step_leaves_observed_neighbours_identical(cut_step):
    rec = synthetic_recording(n_agents=6, n_steps=30, seed=1, stagger=True)
    obs_len, pred_len = 8, 12
    cut = cut_step * rec.frame_step
    before = track_windows(rec, obs_len, pred_len, neighbours=True)
    rows = rec.rows.copy()
    later = rows[:, 0] > cut
    rows[later, 2:4] += np.random.default_rng(2).normal(scale=5.0, size=(int(later.sum()), 2))
    moved = Recording(rec.name, rows, rec.frame_step, rec.dt)
    after = track_windows(moved, obs_len, pred_len, neighbours=True)
    np.testing.assert_array_equal(after.start_frame, before.start_frame)
    last_observed = before.start_frame + (obs_len - 1) * rec.frame_step
    unaffected = last_observed <= cut
    assert unaffected.any() and (~unaffected).any()
    a, b = after.subset(unaffected).observed().neighbours, before.subset(unaffected).observed().neighbours
    np.testing.assert_array_equal(a.agent, b.agent)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_array_equal(a.obs, b.obs)
    # the neighbours' futures did change
    fa, fb = after.subset(unaffected).neighbours.future, before.subset(unaffected).neighbours.future
    assert not np.allclose(np.nan_to_num(fa), np.nan_to_num(fb))


def test_social_gan_sequences_share_a_scene_id_and_find_each_other():
    rec = synthetic_recording(n_agents=5, n_steps=24, seed=0, stagger=False)
    w = social_gan_windows(rec, 8, 12, neighbours=True, max_neighbours=6)
    # every walker is present throughout: 5 sequences (24 - 20 + 1) of 5 windows each
    scenes, counts = np.unique(w.scene_id, return_counts=True)
    assert len(scenes) == 5 and set(counts) == {5}
    idx = neighbour_window_index(w)
    assert idx.shape == (len(w), 6)
    assert ((idx >= 0).sum(axis=1) == 4).all()  # four others, each with its own window
    i, k = np.argwhere(idx >= 0)[0]
    j = idx[i, k]
    assert w.scene_id[i] == w.scene_id[j] and w.agent[j] == w.neighbours.agent[i, k]
    np.testing.assert_array_equal(w.neighbours.obs[i, k], w.obs[j])
    np.testing.assert_array_equal(w.neighbours.future[i, k], w.future[j])
    with pytest.raises(ValueError, match="no neighbours"):
        neighbour_window_index(social_gan_windows(rec))


def test_subset_concat_pad_neighbour_slots():
    rec = hand_recording()
    a = track_windows(rec, OBS, PRED, neighbours=True, max_neighbours=1)
    b = track_windows(rec, OBS, PRED, neighbours=True, max_neighbours=3)
    both = Windows.concat([a.subset(np.array([0])), b.subset(np.array([0, 1]))], obs_len=OBS, pred_len=PRED)
    assert both.neighbours.obs.shape == (3, 3, OBS, 2)
    assert list(both.neighbours.agent[0, 1:]) == ["", ""] and not both.neighbours.mask[0, 1:].any()
    dropped = Windows.concat([a, track_windows(rec, OBS, PRED)], obs_len=OBS, pred_len=PRED)
    assert dropped.neighbours is None


def test_shape_errors_name_the_array():
    with pytest.raises(ValueError, match=r"Neighbours.mask must have shape \(1, 2, 5\)"):
        Neighbours(np.zeros((1, 2, 3, 2)), np.zeros((1, 2, 2, 2)), np.zeros((1, 2, 3), bool), np.full((1, 2), ""))
    nb = Neighbours(np.zeros((2, 1, 3, 2)), None, np.zeros((2, 1, 3), bool), np.full((2, 1), ""))
    with pytest.raises(ValueError, match="Windows.neighbours.obs"):
        Windows(np.zeros((3, 3, 2)), None, np.full(3, "a"), np.zeros(3), np.full(3, "s"), neighbours=nb)
    with pytest.raises(ValueError, match="not frames of 'hand'"):
        neighbours_at_frames(hand_recording(), np.array([1.0]), np.array([[0.0, 5.0, 10.0, 20.0, 30.0]]), OBS)


def test_protocols_pass_neighbours_through():
    rec = synthetic_recording(n_agents=4, n_steps=220, seed=5, stagger=False)
    for protocol in ("within", "loo", "random"):
        split = split_from_recordings("syn", protocol, train=[rec], val=[rec], test=[rec], neighbours=True,
                                      max_neighbours=3)
        for part in (split.train, split.val, split.test):
            assert len(part) > 0 and part.neighbours.obs.shape[1:] == (3, 8, 2)
        plain = split_from_recordings("syn", protocol, train=[rec], val=[rec], test=[rec])
        assert plain.test.neighbours is None
        np.testing.assert_array_equal(plain.test.obs, split.test.obs)


def test_every_pedestrian_of_an_eth_sequence_finds_the_others_as_neighbours(data_dir):
    from toolkit.data.recordings import load_recording
    from toolkit.data.scenes import file_path

    rec = load_recording(file_path(data_dir, "all_data", "biwi_eth"))  # the loo test file of eth
    test = social_gan_windows(rec, neighbours=True, max_neighbours=60)
    plain = social_gan_windows(rec)
    np.testing.assert_array_equal(test.obs, plain.obs)
    assert len(test) == 181
    linked = (neighbour_window_index(test) >= 0).sum(axis=1)
    _, scene_of, size = np.unique(test.scene_id, return_inverse=True, return_counts=True)
    np.testing.assert_array_equal(linked, size[scene_of] - 1)
    # the observed neighbours of a window hold nothing of the future
    hidden = test.observed().neighbours
    assert hidden.future is None and hidden.mask.shape[2] == test.obs_len


def test_datasets_of_ones_own_pass_neighbours_through(tmp_path):
    from toolkit.data.protocols import make_split
    from toolkit.data.recordings import write_recording

    write_recording(synthetic_recording(n_agents=5, n_steps=120, seed=1, stagger=False, name="mine"),
                    tmp_path / "mine.csv")
    split = make_split(str(tmp_path / "mine.csv"), "within", neighbours=True, max_neighbours=3)
    assert len(split.test) > 0 and split.test.neighbours.obs.shape[1:] == (3, 8, 2)
    assert split.train.neighbours is not None
    assert make_split(str(tmp_path / "mine.csv"), "within").test.neighbours is None


def test_the_window_index_of_the_same_windows_is_found_once_and_other_windows_get_their_own(monkeypatch):
    from toolkit.data import neighbours as nbm

    rec = synthetic_recording(n_agents=5, n_steps=24, seed=0, stagger=False)
    w = social_gan_windows(rec, 8, 12, neighbours=True, max_neighbours=6)
    expected = nbm._window_index(w.scene_id, w.agent, w.neighbours.agent)
    calls = []
    inner = nbm._window_index
    monkeypatch.setattr(nbm, "_window_index", lambda *a: calls.append(1) or inner(*a))
    monkeypatch.setattr(nbm, "_WINDOW_INDEX", type(nbm._WINDOW_INDEX)())
    first = neighbour_window_index(w)
    again = neighbour_window_index(w.observed())  # the same windows, another object: same index
    assert len(calls) == 1 and np.array_equal(first, expected) and again is first
    assert not first.flags.writeable
    part = w.subset(np.arange(7))  # other windows: their own index
    np.testing.assert_array_equal(neighbour_window_index(part), inner(part.scene_id, part.agent,
                                                                       part.neighbours.agent))
    assert len(calls) == 2


@pytest.mark.slow
def test_the_neighbours_of_a_split_are_built_once_per_process_whatever_the_jobs(tmp_path, monkeypatch):
    """Every job of a process scoring one split (and the strata of its test windows) reuses its neighbours."""
    from toolkit.data import cutting
    from toolkit.data.splits import clear_split_memo
    from toolkit.data.synthetic import write_synthetic_data
    from toolkit.experiments.compare import CompareConfig, build_jobs, stratified_jobs
    from toolkit.scoring.job import execute_job

    monkeypatch.setenv("TRAJ_FORECAST_CACHE", "off")
    data = write_synthetic_data(tmp_path, n_agents=12, n_steps=50, seed=4)
    specs = build_jobs(CompareConfig(datasets=["eth"], predictors=["cv", "kalman-cv", "cv-avoid"], data_dir=data))
    calls = []
    built = cutting.neighbours_at_frames
    monkeypatch.setattr(cutting, "neighbours_at_frames", lambda *a, **k: calls.append(1) or built(*a, **k))
    clear_split_memo()
    records = [execute_job(s) for s in specs]
    once = len(calls)
    assert once >= 1 and all(r.status == "ok" for r in records)
    stratified_jobs(records, ("category",))  # the strata read the same split
    assert len(calls) == once
