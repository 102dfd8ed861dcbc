"""Collision and joint metrics (toolkit.metrics.social) on hand-made crossing paths and scenes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.data.cutting import social_gan_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.forecast import Forecast
from toolkit.metrics.best_of_k import best_of_k
from toolkit.metrics.displacement import ade
from toolkit.metrics.social import (
    col_i,
    col_i_samples,
    col_ii,
    col_ii_samples,
    jade,
    jfde,
    joint_errors,
    path_collisions,
    segment_min_distance,
)
from toolkit.metrics.table import SCENE_METRICS, scene_metric_values
from toolkit.windows import Neighbours, Windows

OBS = 2


def scene_windows(future, nb_future, nb_present=None, *, agents=None, nb_agents=None, start=None) -> Windows:
    """Windows with hand-set futures ``(n, H, 2)`` and neighbours' futures ``(n, K, H, 2)``."""
    future = np.asarray(future, dtype=float)
    nb_future = np.asarray(nb_future, dtype=float)
    n, k, h, _ = nb_future.shape
    present = np.ones((n, k, h), bool) if nb_present is None else np.asarray(nb_present, bool)
    obs = np.repeat(future[:, :1], OBS, axis=1)
    nb_obs = np.repeat(nb_future[:, :, :1], OBS, axis=2)
    mask = np.concatenate([np.ones((n, k, OBS), bool), present], axis=2)
    agents = np.array([f"f:{i}" for i in range(n)]) if agents is None else np.asarray(agents)
    nb_agents = np.full((n, k), "f:x") if nb_agents is None else np.asarray(nb_agents)
    start = np.arange(n, dtype=float) if start is None else np.asarray(start, dtype=float)
    return Windows(obs, future, agents, start, np.full(n, "f"),
                   neighbours=Neighbours(nb_obs, np.where(present[..., None], nb_future, np.nan), mask, nb_agents))


# three windows, two future steps (one segment each), one neighbour:
# 0: crossing at the middle of the segment; 1: crossing a quarter along it; 2: parallel, 0.5 m apart
PRIMARY = [
    [[-1.0, 0.0], [1.0, 0.0]],
    [[-1.0, 0.0], [3.0, 0.0]],
    [[0.0, 0.0], [1.0, 0.0]],
]
NEIGHBOUR = [
    [[[0.0, -1.0], [0.0, 1.0]]],
    [[[0.0, -0.5], [0.0, 1.5]]],
    [[[0.0, 0.5], [1.0, 0.5]]],
]


def test_segment_distance_exact_and_sampled():
    a, b = np.array(PRIMARY), np.array(NEIGHBOUR)[:, 0]
    exact = segment_min_distance(a, b, inter_parts=None)[:, 0]
    np.testing.assert_allclose(exact, [0.0, 0.0, 0.5], atol=1e-12)
    three = segment_min_distance(a, b, inter_parts=2)[:, 0]
    # window 1 at fractions 0, 1/2, 1: |(-1, .5)|, |(1, -.5)|, |(3, -1.5)|
    np.testing.assert_allclose(three, [0.0, np.sqrt(1.25), 0.5])


def test_col_ii_golden_values_with_and_without_a_collision_between_two_steps():
    w = scene_windows(PRIMARY, NEIGHBOUR)
    f = Forecast(mean=np.array(PRIMARY))
    np.testing.assert_array_equal(col_ii(f, w), [1.0, 0.0, 0.0])  # Trajnet++: 3 points per segment
    np.testing.assert_array_equal(col_ii(f, w, inter_parts=None), [1.0, 1.0, 0.0])  # exact minimum
    # 0.5 m apart: a collision once the radius is above 0.25 m
    np.testing.assert_array_equal(col_ii(f, w, person_radius=0.26), [1.0, 0.0, 1.0])


def test_absent_neighbour_steps_never_collide():
    present = np.array([[[True, False]], [[True, True]], [[True, True]]])
    w = scene_windows(PRIMARY, NEIGHBOUR, present)
    f = Forecast(mean=np.array(PRIMARY))
    np.testing.assert_array_equal(col_ii(f, w, inter_parts=None), [0.0, 1.0, 0.0])
    # with a single future step the positions themselves are compared
    one = scene_windows([[[0.0, 0.0]], [[0.0, 0.0]]], [[[[0.1, 0.0]]], [[[0.1, 0.0]]]],
                        [[[True]], [[False]]])
    np.testing.assert_array_equal(col_ii(Forecast(mean=one.future), one), [1.0, 0.0])


def test_col_i_uses_the_neighbours_predicted_paths():
    # agents a and b of one scene are each other's neighbour; their true futures are far apart,
    # their predicted paths cross in the middle of the segment
    truth_a, truth_b = [[-1.0, 5.0], [1.0, 5.0]], [[0.0, -9.0], [0.0, -7.0]]
    w = scene_windows([truth_a, truth_b], [[truth_b], [truth_a]], agents=["f:a", "f:b"],
                      nb_agents=[["f:b"], ["f:a"]], start=[0.0, 0.0])
    pred = Forecast(mean=np.array([[[-1.0, 0.0], [1.0, 0.0]], [[0.0, -1.0], [0.0, 1.0]]]))
    np.testing.assert_array_equal(col_i(pred, w), [1.0, 1.0])
    np.testing.assert_array_equal(col_ii(pred, w), [0.0, 0.0])
    # in different scenes (different start frames) the neighbour is not forecast: no Col-I
    apart = scene_windows([truth_a, truth_b], [[truth_b], [truth_a]], agents=["f:a", "f:b"],
                          nb_agents=[["f:b"], ["f:a"]], start=[0.0, 10.0])
    np.testing.assert_array_equal(col_i(pred, apart), [0.0, 0.0])


def test_sampled_collisions_are_shares_of_samples():
    w = scene_windows(PRIMARY[:1], NEIGHBOUR[:1])
    crossing = np.array(PRIMARY[0])
    away = crossing + [0.0, 3.0]
    samples = np.stack([crossing, away, away, away])[None]  # (1, 4, 2, 2)
    f = Forecast.from_samples(samples)
    np.testing.assert_allclose(col_ii_samples(f, w, n_samples=4), [0.25])
    np.testing.assert_allclose(col_ii_samples(f, w, n_samples=1), [1.0])
    # Col-I from samples pairs sample s of the primary with sample s of the neighbour
    truth_a, truth_b = [[-1.0, 5.0], [1.0, 5.0]], [[0.0, -9.0], [0.0, -7.0]]
    two = scene_windows([truth_a, truth_b], [[truth_b], [truth_a]], agents=["f:a", "f:b"],
                        nb_agents=[["f:b"], ["f:a"]], start=[0.0, 0.0])
    a_paths = np.stack([crossing, away, crossing])
    b_up = np.array([[0.0, -1.0], [0.0, 1.0]])
    b_paths = np.stack([b_up, b_up, b_up + [9.0, 0.0]])
    pair = Forecast.from_samples(np.stack([a_paths, b_paths]))
    np.testing.assert_allclose(col_i_samples(pair, two, n_samples=3), [1 / 3, 1 / 3])


def test_path_collisions_checks_its_radius():
    with pytest.raises(ValueError, match="person_radius"):
        path_collisions(np.zeros((2, 2)), np.zeros((1, 2, 2)), np.ones((1, 2), bool), person_radius=0.0)


def _every_pair(primary, others, present, person_radius=0.1, inter_parts=2):
    """Collisions by comparing every pair of paths segment by segment (no bounding boxes): the reference."""
    others = np.where(present[..., None], others, 0.0)
    primary = np.asarray(primary)[..., None, :, :]
    limit = 2.0 * person_radius
    if others.shape[-2] == 1:
        return ((np.linalg.norm(primary - others, axis=-1) <= limit) & present).any(axis=(-1, -2))
    dist = segment_min_distance(primary, others, inter_parts)
    return ((dist <= limit) & present[..., :-1] & present[..., 1:]).any(axis=(-1, -2))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), horizon=st.sampled_from([1, 2, 3, 12]), k=st.integers(1, 5),
       spread=st.sampled_from([0.05, 0.3, 2.0]), scale=st.sampled_from([1.0, 30.0, 1e4]),
       inter_parts=st.sampled_from([None, 1, 2, 3]), radius=st.sampled_from([0.1, 0.25]))
def test_pairs_left_out_by_their_boxes_never_change_a_collision(seed, horizon, k, spread, scale, inter_parts,
                                                                radius):
    rng = np.random.default_rng(seed)
    n, samples = 12, 3
    primary = scale + rng.normal(size=(n, samples, horizon, 2)) * 2.0
    others = primary[:, :1, None] + rng.normal(size=(n, 1, k, horizon, 2)) * spread
    # some neighbours exactly at the collision distance at a step, or just beyond it
    edge = 2.0 * radius * np.array([1.0, 1.0 + 1e-12, 1.0 - 1e-12])[rng.integers(0, 3, size=(n, 1, k))]
    at_edge = rng.random((n, 1, k)) < 0.3
    others[..., 0, 0] = np.where(at_edge, primary[:, :1, None, 0, 0] + edge, others[..., 0, 0])
    others[..., 0, 1] = np.where(at_edge, primary[:, :1, None, 0, 1], others[..., 0, 1])
    present = rng.random((n, 1, k, horizon)) < 0.8
    others[0, 0, 0], present[0, 0, 0] = primary[0, 0], True  # one neighbour walks the primary's first sample
    others = np.where(present[..., None], others, np.nan)
    expected = _every_pair(primary, others, present, radius, inter_parts)
    got = path_collisions(primary, others, present, person_radius=radius, inter_parts=inter_parts)
    np.testing.assert_array_equal(got, expected)
    assert expected[0, 0] and not expected.all() or spread > 1  # both answers are tested


def test_sampled_collisions_equal_those_of_every_pair_on_a_crowded_scene():
    rec = synthetic_recording(n_agents=40, n_steps=80, seed=5)
    w = social_gan_windows(rec, 8, 12, neighbours=True)
    rng = np.random.default_rng(0)
    samples = w.future[:, None] + rng.normal(size=(len(w), 6, 12, 2)) * 0.3
    f = Forecast.from_samples(samples)
    nb = w.neighbours
    present = nb.future_mask
    expected_ii = _every_pair(samples, nb.future[:, None], present[:, None]).mean(axis=1)
    np.testing.assert_array_equal(col_ii_samples(f, w, n_samples=6), expected_ii)
    from toolkit.data.neighbours import neighbour_window_index
    idx = neighbour_window_index(w)
    others = np.swapaxes(samples[np.where(idx >= 0, idx, 0)], 1, 2)  # (n, S, K, horizon, 2)
    has = np.broadcast_to((idx >= 0)[:, None, :, None], others.shape[:-1])
    expected_i = _every_pair(samples, others, has).mean(axis=1)
    np.testing.assert_array_equal(col_i_samples(f, w, n_samples=6), expected_i)
    assert expected_ii.sum() > 0 and expected_i.sum() > 0


def test_collisions_of_several_forecasts_on_one_split_equal_those_of_every_pair(monkeypatch):
    # the neighbours' boxes are computed once for the split and reused by every forecast; Col-I takes the
    # neighbours' boxes from those of the mean paths: each forecast's answers stay those of every pair
    from toolkit.data.neighbours import neighbour_window_index
    from toolkit.metrics import social

    rec = synthetic_recording(n_agents=40, n_steps=80, seed=7)
    w = social_gan_windows(rec, 8, 12, neighbours=True)
    nb = w.neighbours
    idx = neighbour_window_index(w)
    calls = []
    real = social._path_boxes

    def counting(paths, present=None):
        if present is not None:  # the boxes of paths where present: the neighbours' true futures
            calls.append(paths.shape)
        return real(paths, present)

    monkeypatch.setattr(social, "_path_boxes", counting)
    rng = np.random.default_rng(3)
    for spread in (0.05, 0.3, 1.0):
        mean = w.future + rng.normal(size=w.future.shape) * spread
        cov = np.broadcast_to(np.eye(2) * spread**2, mean.shape + (2,)).copy()
        f = Forecast(mean=mean, cov=cov)
        expected_ii = _every_pair(mean, nb.future, nb.future_mask)
        others = mean[np.where(idx >= 0, idx, 0)]
        has = np.broadcast_to((idx >= 0)[..., None], others.shape[:-1])
        expected_i = _every_pair(mean, others, has)
        np.testing.assert_array_equal(col_ii(f, w), expected_ii.astype(float))
        np.testing.assert_array_equal(col_i(f, w), expected_i.astype(float))
        assert expected_ii.sum() > 0 and expected_i.sum() > 0
        # the shared draws of the Gaussian forecast, checked pair by pair
        samples = np.concatenate([c for _, c in social._sample_chunks(f, f.mean, 6, 0)])
        expected = _every_pair(samples, nb.future[:, None], nb.future_mask[:, None]).mean(axis=1)
        np.testing.assert_array_equal(col_ii_samples(f, w, n_samples=6, seed=0), expected)
        s_others = np.swapaxes(samples[np.where(idx >= 0, idx, 0)], 1, 2)
        s_has = np.broadcast_to((idx >= 0)[:, None, :, None], s_others.shape[:-1])
        np.testing.assert_array_equal(col_i_samples(f, w, n_samples=6, seed=0),
                                      _every_pair(samples, s_others, s_has).mean(axis=1))
    assert calls == [nb.future.shape]  # the split's neighbours' boxes: once for all three forecasts


def test_scene_metrics_need_neighbours():
    plain = Windows(np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.array(["f:0"]), np.zeros(1), np.array(["f"]))
    with pytest.raises(ValueError, match="no neighbours"):
        col_ii(Forecast(mean=np.zeros((1, 2, 2))), plain)
    with pytest.raises(TypeError, match="test Windows"):
        col_ii(Forecast(mean=np.zeros((1, 2, 2))), np.zeros((1, 2, 2)))


# ---------------------------------------------------------------- joint errors
def test_jade_golden_values_and_the_per_agent_best_of_k():
    # two agents of one scene, two samples; errors per (agent, sample): a [0, 2], b [2, 0] at every step
    truth = np.zeros((2, 3, 2))
    offsets = np.array([[0.0, 2.0], [2.0, 0.0]])
    samples = np.zeros((2, 2, 3, 2))
    samples[..., 0] = offsets[:, :, None]
    w = Windows(np.zeros((2, 2, 2)), truth, np.array(["f:a", "f:b"]), np.zeros(2), np.full(2, "f"))
    f = Forecast.from_samples(samples)
    jade_v, jfde_v = joint_errors(f, w, k=2)
    np.testing.assert_allclose(jade_v, [1.0, 1.0])
    np.testing.assert_allclose(jfde_v, [1.0, 1.0])
    min_ade, min_fde = best_of_k(f, truth, k=2)
    np.testing.assert_allclose(min_ade, [0.0, 0.0])
    np.testing.assert_allclose(min_fde, [0.0, 0.0])
    # apart, each agent is its own scene and the joint metric becomes the per-agent one
    apart = Windows(w.obs, truth, w.agent, np.array([0.0, 10.0]), w.source)
    np.testing.assert_allclose(jade(f, apart, k=2), [0.0, 0.0])


def test_jade_equals_min_ade_and_ade_for_one_agent_scenes():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(4, 5, 2))
    w = Windows(np.zeros((4, 2, 2)), truth, np.array([f"f:{i}" for i in range(4)]), np.arange(4.0),
                np.full(4, "f"))
    f = Forecast.from_samples(rng.normal(size=(4, 20, 5, 2)))
    np.testing.assert_allclose(jade(f, w), best_of_k(f, truth)[0])
    np.testing.assert_allclose(jfde(f, w), best_of_k(f, truth)[1])
    np.testing.assert_allclose(jfde(f, w, selection="independent"), best_of_k(f, truth, selection="independent")[1])
    det = Forecast(mean=rng.normal(size=(4, 5, 2)))
    np.testing.assert_allclose(jade(det, w), ade(det, truth))
    # Gaussian forecasts use the same draws as min_ade_k
    gauss = Forecast(mean=f.mean, cov=np.broadcast_to(np.eye(2), (4, 5, 2, 2)).copy())
    np.testing.assert_allclose(jade(gauss, w), best_of_k(gauss, truth)[0])


def test_jade_is_never_below_the_per_agent_best_on_real_scenes():
    w = social_gan_windows(synthetic_recording(n_agents=6, n_steps=26, seed=2, stagger=False))
    rng = np.random.default_rng(1)
    f = Forecast.from_samples(w.future[:, None] + rng.normal(scale=0.5, size=(len(w), 20) + w.future.shape[1:]))
    j = jade(f, w)
    m = best_of_k(f, w.future)[0]
    assert np.unique(w.scene_id).size == 7
    for s in np.unique(w.scene_id):
        sel = w.scene_id == s
        assert np.ptp(j[sel]) == 0.0 and j[sel][0] >= m[sel].mean() - 1e-12
    assert j.mean() > m.mean()


def test_scene_metric_table():
    w = scene_windows(PRIMARY, NEIGHBOUR)
    values = scene_metric_values(Forecast(mean=np.array(PRIMARY)), w)
    assert set(values) == {m.key for m in SCENE_METRICS}
    np.testing.assert_allclose(values["col_ii"], [100.0, 0.0, 0.0])
    assert values["jade_20"] is None and values["col_ii_samples"] is None
    gauss = Forecast(mean=np.array(PRIMARY), cov=np.broadcast_to(0.01 * np.eye(2), (3, 2, 2, 2)).copy())
    values = scene_metric_values(gauss, w)
    assert all(v is not None and v.shape == (3,) for v in values.values())


@pytest.mark.parametrize("kind", ["gaussian", "samples", "few samples"])
def test_joint_errors_read_from_the_shared_pass_equal_those_computed_alone(kind, monkeypatch):
    from toolkit.metrics import _sampling, social

    rec = synthetic_recording(n_agents=30, n_steps=60, seed=11)
    w = social_gan_windows(rec, 8, 12, neighbours=True)
    rng = np.random.default_rng(2)
    mean = w.future + rng.normal(size=w.future.shape) * 0.2
    if kind == "gaussian":
        f = Forecast(mean=mean, cov=np.broadcast_to(np.eye(2) * 0.04, mean.shape + (2,)).copy())
    else:
        m = 40 if kind == "samples" else 7
        f = Forecast.from_samples(mean[:, None] + rng.normal(size=(len(w), m) + mean.shape[1:]) * 0.2)
    alone = joint_errors(f, w)  # no shared pass kept: computed from the draws here
    assert _sampling.kept_sample_statistics(f, w.future, k=20) is None
    _sampling.sample_statistics(f, w.future, k=20)  # what the leaderboard's sample columns compute first
    drawn = []
    monkeypatch.setattr(social, "_sample_chunks", lambda *a: drawn.append(a) or iter(()))
    shared = joint_errors(f, w)
    assert not drawn  # read from the pass
    for a, b in zip(alone, shared):
        assert a.tobytes() == b.tobytes()
    np.testing.assert_array_equal(joint_errors(f, w, selection="independent")[0], alone[0])


def test_the_boxes_of_path_parts_leave_out_pairs_and_no_collision(monkeypatch):
    from toolkit.metrics import social

    rec = synthetic_recording(n_agents=40, n_steps=80, seed=5)
    w = social_gan_windows(rec, 8, 12, neighbours=True)
    rng = np.random.default_rng(8)
    samples = w.future[:, None] + rng.normal(size=(len(w), 6, 12, 2)) * 0.3
    checked = []
    real = social._pair_collisions
    monkeypatch.setattr(social, "_pair_collisions", lambda a, *rest: checked.append(len(a)) or real(a, *rest))

    def run():
        checked.clear()
        f = Forecast.from_samples(samples.copy())  # a new forecast: nothing kept from the last run
        got = [fn(f, w) for fn in (col_ii, col_i)] + [fn(f, w, n_samples=6) for fn in (col_ii_samples, col_i_samples)]
        return got, sum(checked)

    with_parts, pairs_with = run()
    monkeypatch.setattr(social, "_part_boxes", lambda *a, **k: None)
    whole_only, pairs_without = run()
    for a, b in zip(with_parts, whole_only):
        np.testing.assert_array_equal(a, b)
    assert sum(a.sum() for a in with_parts) > 0
    assert pairs_with < 0.8 * pairs_without  # the parts' boxes leave out a good share of the pairs
    assert social._step_parts(12) == [(0, 4), (4, 8), (8, 11)] and social._step_parts(2) == []
