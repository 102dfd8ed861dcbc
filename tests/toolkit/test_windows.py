"""Input features of observed windows never see the future (toolkit.windows)."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.windows import Windows, velocity_features


def _windows(obs: np.ndarray, future: np.ndarray | None, dt: float = 0.4) -> Windows:
    n = obs.shape[0]
    return Windows(
        obs=obs,
        future=future,
        agent=np.array([f"f:{i}" for i in range(n)]),
        start_frame=np.zeros(n),
        source=np.full(n, "f"),
        dt=dt,
    )


def test_features_match_a_hand_computation():
    obs = np.array([[[0.0, 0.0], [1.0, 0.0], [3.0, 1.0], [3.0, 3.0]]])
    # backward differences / dt (dt = 0.5): step 1 (2, 0), step 2 (4, 2), step 3 (0, 4);
    # step 0 repeats step 1.
    expected = np.array(
        [[[0.0, 0.0, 2.0, 0.0], [1.0, 0.0, 2.0, 0.0], [3.0, 1.0, 4.0, 2.0], [3.0, 3.0, 0.0, 4.0]]]
    )
    np.testing.assert_allclose(velocity_features(obs, 0.5), expected)
    np.testing.assert_allclose(_windows(obs, None, dt=0.5).features(), expected)


def test_features_shape_and_bad_shapes():
    obs = np.zeros((5, 8, 2))
    assert velocity_features(obs, 0.4).shape == (5, 8, 4)
    for bad in (np.zeros((5, 1, 2)), np.zeros((5, 8, 3)), np.zeros((8, 2))):
        with pytest.raises(ValueError, match=r"\(n, obs_len>=2, 2\)"):
            velocity_features(bad, 0.4)


def test_features_ignore_the_future():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(6, 8, 2))
    base = _windows(obs, rng.normal(size=(6, 12, 2))).features()
    for _ in range(5):
        other = _windows(obs.copy(), rng.normal(size=(6, 12, 2)) * 100.0).features()
        np.testing.assert_array_equal(base, other)
    np.testing.assert_array_equal(base, _windows(obs.copy(), None).features())
    np.testing.assert_array_equal(base, _windows(obs, rng.normal(size=(6, 12, 2))).observed().features())


@pytest.mark.parametrize("cut_step", [8, 12, 16])
def test_changing_positions_after_the_last_observed_step_leaves_features_identical(cut_step):
    rec = synthetic_recording(n_agents=6, n_steps=30, seed=1, stagger=False)
    obs_len, pred_len = 8, 12
    cut = cut_step * rec.frame_step
    before = track_windows(rec, obs_len, pred_len, stride=1)
    # Move every position recorded after frame `cut`.
    rows = rec.rows.copy()
    later = rows[:, 0] > cut
    rows[later, 2:4] += np.random.default_rng(2).normal(scale=5.0, size=(int(later.sum()), 2))
    moved = type(rec)(name=rec.name, rows=rows, frame_step=rec.frame_step, dt=rec.dt)
    after = track_windows(moved, obs_len, pred_len, stride=1)
    np.testing.assert_array_equal(after.start_frame, before.start_frame)
    last_observed = before.start_frame + (obs_len - 1) * rec.frame_step
    unaffected = last_observed <= cut
    assert unaffected.any() and (~unaffected).any()
    np.testing.assert_array_equal(after.features()[unaffected], before.features()[unaffected])
    # the futures of those windows did change, and so did the features of the others
    assert not np.allclose(after.future[unaffected], before.future[unaffected])
    assert not np.allclose(after.features()[~unaffected], before.features()[~unaffected])


@pytest.mark.parametrize("t", [1, 3, 6])
def test_feature_at_step_t_depends_only_on_steps_up_to_t(t):
    rng = np.random.default_rng(t)
    obs = rng.normal(size=(4, 8, 2))
    changed = obs.copy()
    changed[:, t + 1:] += rng.normal(scale=3.0, size=changed[:, t + 1:].shape)
    a, b = velocity_features(obs, 0.4), velocity_features(changed, 0.4)
    np.testing.assert_array_equal(a[:, : t + 1], b[:, : t + 1])
    assert not np.allclose(a[:, t + 1:], b[:, t + 1:])


def test_features_do_not_mutate_the_windows():
    obs = np.random.default_rng(3).normal(size=(3, 8, 2))
    w = _windows(obs.copy(), None)
    w.features()[:] = 0.0
    np.testing.assert_array_equal(w.obs, obs)


def test_windows_checks_shapes():
    with pytest.raises(ValueError, match=r"got \(3, 8\)"):
        _windows(np.zeros((3, 8)), None)
    with pytest.raises(ValueError, match=r"future must have shape \(3, pred_len, 2\), got \(2, 12, 2\)"):
        _windows(np.zeros((3, 8, 2)), np.zeros((2, 12, 2)))
    with pytest.raises(ValueError, match="agent"):
        Windows(obs=np.zeros((3, 8, 2)), future=None, agent=np.array(["a"]),
                start_frame=np.zeros(3), source=np.full(3, "s"))
    with pytest.raises(ValueError, match="dt"):
        _windows(np.zeros((3, 8, 2)), None, dt=0.0)


def test_subset_concat_and_observed():
    rng = np.random.default_rng(4)
    w = _windows(rng.normal(size=(5, 8, 2)), rng.normal(size=(5, 12, 2)))
    part = w.subset(np.array([0, 2]))
    assert len(part) == 2 and part.obs_len == 8 and part.pred_len == 12
    np.testing.assert_array_equal(part.obs, w.obs[[0, 2]])
    both = Windows.concat([part, w.subset(np.array([4]))])
    assert len(both) == 3 and list(both.agent) == ["f:0", "f:2", "f:4"]
    hidden = w.observed()
    assert hidden.future is None and hidden.pred_len == 0
    hidden.obs[:] = 0.0
    assert not np.all(w.obs == 0.0)
    empty = Windows.concat([], obs_len=8, pred_len=12)
    assert len(empty) == 0 and empty.future.shape == (0, 12, 2)
