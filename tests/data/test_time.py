"""Frame rates, the window clock and resampling; the ETH/UCY path unchanged."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from toolkit.data.cutting import social_gan_windows, track_windows
from toolkit.data.protocols import make_split
from toolkit.data.recordings import load_recording
from toolkit.data.resampling import recording_step, step_multiple
from toolkit.errors import DataError


def _walkers(rate_hz: float, seconds: float) -> list[tuple[float, int, float, float]]:
    """Constant-velocity walkers sampled at ``rate_hz`` from their start times: (frame, agent, x, y)."""
    rows = []
    for agent, (start_s, v, p0) in enumerate([(0.0, (1.2, 0.3), (0, 0)), (0.8, (-0.7, 1.0), (5, 2)),
                                              (0.3, (0.4, -1.1), (-3, 4))], start=1):
        for f in range(int(np.ceil(start_s * rate_hz - 1e-9)), int(seconds * rate_hz)):
            t = f / rate_hz
            rows.append((float(f), agent, p0[0] + v[0] * t, p0[1] + v[1] * t))
    return rows


def _write(path, rows):
    path.write_text("frame,agent_id,x,y\n" + "".join(f"{f:g},{a},{x!r},{y!r}\n" for f, a, x, y in rows))
    return path


def test_10hz_and_2_5hz_recordings_of_the_same_walkers_give_the_same_windows(tmp_path):
    fast = load_recording(_write(tmp_path / "fast.csv", _walkers(10.0, 12.0)), fps=10.0)
    slow = load_recording(_write(tmp_path / "slow.csv", _walkers(2.5, 12.0)), fps=2.5)
    assert fast.dt == slow.dt == 0.4
    for cut in (track_windows, social_gan_windows):
        wf, ws = cut(fast, 8, 12), cut(slow, 8, 12)
        assert len(wf) == len(ws) > 0
        np.testing.assert_allclose(wf.obs, ws.obs, atol=1e-9)
        np.testing.assert_allclose(wf.future, ws.future, atol=1e-9)
        np.testing.assert_array_equal([a.split(":")[1] for a in wf.agent], [a.split(":")[1] for a in ws.agent])
        np.testing.assert_allclose(wf.start_frame / 10.0, ws.start_frame / 2.5)  # same start times


def test_off_grid_samples_are_interpolated_within_the_interpolation_error(tmp_path):
    # a walker on a circle sampled at 10 Hz from t = 0.05 s; resampled onto t0 + j * 0.4 s
    t = 0.05 + np.arange(200) / 10.0
    xy = np.c_[3 * np.cos(t / 3), 3 * np.sin(t / 3)]
    path = tmp_path / "circle.csv"
    body = "".join(f"1,{x!r},{y!r},{s!r}\n" for (x, y), s in zip(xy.tolist(), t.tolist()))
    path.write_text("agent_id,x,y,t\n" + body)
    rec = load_recording(path)
    grid = rec.rows[:, 0]
    np.testing.assert_allclose(np.diff(grid), 0.4)
    truth = np.c_[3 * np.cos(grid / 3), 3 * np.sin(grid / 3)]
    # linear interpolation error <= h^2 / 8 * max|x''| with h = 0.1 s, |x''| = 3 / 9
    assert np.abs(rec.rows[:, 2:] - truth).max() <= 0.1**2 / 8 * 3 / 9 + 1e-12


def test_a_gap_longer_than_1_5_steps_splits_the_track_instead_of_interpolating(tmp_path):
    rows = [(float(f), 1, 0.1 * f, 0.0) for f in list(range(0, 20)) + list(range(40, 60))]
    rec = load_recording(_write(tmp_path / "gap.csv", rows), fps=10.0)
    tracks = rec.tracks()
    assert len(tracks) == 2 and tracks[0].frames[-1] <= 19 and tracks[1].frames[0] >= 40


@pytest.mark.parametrize("fps, dt", [(10.0, 0.45), (4.0, 0.3), (10.0, 0.05)])
def test_a_step_that_does_not_divide_is_one_line(tmp_path, fps, dt):
    path = _write(tmp_path / "fast.csv", _walkers(10.0, 4.0))
    with pytest.raises(DataError) as err:
        load_recording(path, fps=fps, dt=dt)
    message = str(err.value)
    assert str(path) in message and "whole multiple" in message and "\n" not in message


def test_the_rule_is_a_whole_multiple_within_1e_6_seconds():
    assert step_multiple(0.4, 0.1, "f") == 4
    assert step_multiple(0.4 + 5e-7, 0.1, "f") == 4
    assert step_multiple(0.4, 0.4, "f") == 1
    with pytest.raises(DataError):
        step_multiple(0.4 + 5e-6, 0.1, "f")
    with pytest.raises(DataError):
        step_multiple(0.2, 0.4, "f")  # finer than the recording
    assert recording_step(np.array([0.0, 0.1, 0.2, 5.0, 5.1]), np.array([1, 1, 1, 2, 2])) == pytest.approx(0.1)


def test_eth_ucy_files_through_the_clock_give_the_same_rows(data_dir):
    path = data_dir / "all_data" / "biwi_hotel.txt"
    plain = load_recording(path)
    clocked = load_recording(path, fps=25.0)  # frame numbers step by 10 at 2.5 annotated frames a second
    np.testing.assert_array_equal(plain.rows, clocked.rows)
    assert plain.frame_step == clocked.frame_step == 10 and plain.dt == clocked.dt == 0.4


def _digest(w) -> str:
    h = hashlib.sha256()
    for a in (w.obs, w.future, w.start_frame):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update("|".join(w.agent.tolist()).encode())
    h.update("|".join(w.source.tolist()).encode())
    h.update(repr(w.dt).encode())
    return h.hexdigest()[:16]


#: Counts and digests of the built-in splits, recorded before datasets from other sources existed.
GOLDEN = {
    ("eth", "within"): (166, 80, 99, "6a69fc915a5ee249", "76e071e9093b0718", "e4d3d6f692e51550"),
    ("eth", "loo"): (29809, 5349, 181, "7d95550d5d1dad91", "d9a6f9ab29ca95d1", "fc4b72838f5867a7"),
    ("eth", "random"): (262, 29, 73, "a7db1db164751295", "885665bbbd635501", "638d22c91740fc85"),
    ("hotel", "within"): (785, 86, 318, "815351c1fc2b417d", "6cfedb6511f72063", "32aa656b48ddcaaf"),
}


@pytest.mark.parametrize("dataset, protocol", list(GOLDEN))
def test_the_eth_ucy_splits_are_unchanged(data_dir, dataset, protocol):
    split = make_split(dataset, protocol, data_dir=data_dir)
    got = (len(split.train), len(split.val), len(split.test), _digest(split.train), _digest(split.val),
           _digest(split.test))
    assert got == GOLDEN[(dataset, protocol)]


def test_the_scenes_can_be_resampled_to_another_step(data_dir):
    split = make_split("eth", "within", data_dir=data_dir, dt=0.8, obs_len=4, pred_len=6)
    assert split.train.dt == split.test.dt == 0.8 and len(split.test) > 0
    # each 0.8 s step is every other annotated frame (frame numbers step by 20): the file's own positions
    raw = load_recording(data_dir / "val" / "biwi_eth_val.txt").rows
    at = {(f, p): (x, y) for f, p, x, y in raw}
    for i in (0, len(split.test) // 2, len(split.test) - 1):
        ped = float(split.test.agent[i].split(":")[1])
        frames = split.test.start_frame[i] + 20.0 * np.arange(4)
        np.testing.assert_array_equal(split.test.obs[i], [at[(f, ped)] for f in frames])
