"""Loading trajectory files and cutting tracks into windows (toolkit.data).

The fixture ``tracks_small.txt`` (and the same rows in ``tracks_small.csv``)
holds four pedestrians at a frame step of 10, position
``x = 100 * ped + frame / 10``, ``y = 0.5 * ped - frame / 10``:

=====  ==========================  ====================
ped    frames                      tracks (steps)
=====  ==========================  ====================
1      0..70, 100..130             8 and 4 (80, 90 missing)
2      20..110                     10
3      50..70                      3
4      0..50, 70..130              6 and 7 (60 missing)
=====  ==========================  ====================

With ``obs_len=3, pred_len=2`` (5 steps a window) a track of ``k >= 5``
steps gives ``k - 4`` windows at stride 1 and ``ceil((k - 4) / 2)`` at
stride 2.
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.cutting import track_windows
from toolkit.data.protocols import make_split
from toolkit.data.recordings import (
    infer_frame_step,
    load_recording,
    read_trajectory_file,
)
from toolkit.data.scenes import resolve_data_dir
from toolkit.errors import ConfigError, DataError, DataMissingError


def position(ped: float, frame: float) -> tuple[float, float]:
    return 100.0 * ped + frame / 10.0, 0.5 * ped - frame / 10.0


@pytest.fixture(params=["tracks_small.txt", "tracks_small.csv"])
def small_recording(request, fixtures_dir):
    return load_recording(fixtures_dir / request.param)


# ------------------------------------------------------------------ reading
def test_tab_and_csv_fixtures_give_the_same_rows(fixtures_dir):
    tab = read_trajectory_file(fixtures_dir / "tracks_small.txt")
    csv = read_trajectory_file(fixtures_dir / "tracks_small.csv")
    assert tab.shape == (38, 4)
    np.testing.assert_array_equal(tab, csv)
    # sorted by frame, then pedestrian, although two lines of the files are swapped
    order = np.lexsort((tab[:, 1], tab[:, 0]))
    np.testing.assert_array_equal(order, np.arange(len(tab)))
    for frame, ped, x, y in tab:
        assert (x, y) == pytest.approx(position(ped, frame))


def test_frame_step_is_inferred(small_recording):
    assert small_recording.frame_step == 10.0
    assert infer_frame_step(small_recording.rows) == 10.0


def test_tracks_split_at_frame_gaps(small_recording):
    tracks = small_recording.tracks()
    lengths = [(t.agent.split(":")[1], len(t.frames)) for t in tracks]
    assert lengths == [("1", 8), ("1", 4), ("2", 10), ("3", 3), ("4", 6), ("4", 7)]
    first, second = tracks[0], tracks[1]
    np.testing.assert_array_equal(first.frames, np.arange(0, 80, 10))
    np.testing.assert_array_equal(second.frames, np.arange(100, 140, 10))
    stem = small_recording.name
    assert all(t.agent.startswith(f"{stem}:") for t in tracks)


# ---------------------------------------------------------------- windowing
@pytest.mark.parametrize(
    "stride, expected_per_track",
    [
        # tracks of 8, 10, 6 and 7 steps (the 4- and 3-step ones are too short)
        (1, {("1", 0.0): 4, ("2", 20.0): 6, ("4", 0.0): 2, ("4", 70.0): 3}),
        (2, {("1", 0.0): 2, ("2", 20.0): 3, ("4", 0.0): 1, ("4", 70.0): 2}),
    ],
)
def test_window_counts_per_track(small_recording, stride, expected_per_track):
    w = track_windows(small_recording, obs_len=3, pred_len=2, stride=stride)
    assert len(w) == sum(expected_per_track.values())
    assert w.obs.shape == (len(w), 3, 2) and w.future.shape == (len(w), 2, 2)
    got: dict[tuple[str, float], int] = {}
    for agent, start in zip(w.agent, w.start_frame):
        ped = agent.split(":")[1]
        track_start = {"1": 0.0, "2": 20.0}.get(ped, 0.0 if start < 60 else 70.0)
        got[(ped, track_start)] = got.get((ped, track_start), 0) + 1
    assert got == expected_per_track


def test_window_starts_at_stride_two(small_recording):
    w = track_windows(small_recording, obs_len=3, pred_len=2, stride=2)
    starts = sorted(zip((a.split(":")[1] for a in w.agent), w.start_frame.tolist()))
    assert starts == [("1", 0.0), ("1", 20.0), ("2", 20.0), ("2", 40.0), ("2", 60.0),
                      ("4", 0.0), ("4", 70.0), ("4", 90.0)]


def test_window_coordinates_are_the_track_positions(small_recording):
    w = track_windows(small_recording, obs_len=3, pred_len=2, stride=1)
    assert set(w.source) == {small_recording.name}
    for i in range(len(w)):
        ped = float(w.agent[i].split(":")[1])
        frames = w.start_frame[i] + 10.0 * np.arange(5)
        expected = np.array([position(ped, f) for f in frames])
        np.testing.assert_allclose(w.obs[i], expected[:3])
        np.testing.assert_allclose(w.future[i], expected[3:])


def test_windows_never_cross_a_gap(small_recording):
    w = track_windows(small_recording, obs_len=3, pred_len=2, stride=1)
    present = {(r[1], r[0]) for r in small_recording.rows}
    for agent, start in zip(w.agent, w.start_frame):
        ped = float(agent.split(":")[1])
        assert all((ped, start + 10.0 * k) in present for k in range(5))


def test_frame_range_keeps_windows_wholly_inside(small_recording):
    # [20, 100): ped 1 starts 20, 30 (ends 60, 70); ped 2 starts 20..50 (ends 60..90);
    # ped 4's tracks start too early (0, 10) or end too late (110..130).
    w = track_windows(small_recording, obs_len=3, pred_len=2, stride=1, frame_range=(20.0, 100.0))
    starts = sorted(zip((a.split(":")[1] for a in w.agent), w.start_frame.tolist()))
    assert starts == [("1", 20.0), ("1", 30.0), ("2", 20.0), ("2", 30.0), ("2", 40.0), ("2", 50.0)]
    assert np.all(w.start_frame >= 20.0) and np.all(w.start_frame + 40.0 < 100.0)


def test_frame_range_with_stride_two(small_recording):
    # stride-2 starts are 0, 20 (ped 1); 20, 40, 60 (ped 2); 0 and 70, 90 (ped 4)
    w = track_windows(small_recording, obs_len=3, pred_len=2, stride=2, frame_range=(20.0, 100.0))
    starts = sorted(zip((a.split(":")[1] for a in w.agent), w.start_frame.tolist()))
    assert starts == [("1", 20.0), ("2", 20.0), ("2", 40.0)]


def test_too_long_windows_give_an_empty_batch(small_recording):
    w = track_windows(small_recording, obs_len=8, pred_len=12)
    assert len(w) == 0 and w.obs.shape == (0, 8, 2) and w.future.shape == (0, 12, 2)


def test_bad_window_lengths_raise(small_recording):
    with pytest.raises(ValueError, match="obs_len"):
        track_windows(small_recording, obs_len=1, pred_len=2)
    with pytest.raises(ValueError, match="stride"):
        track_windows(small_recording, obs_len=3, pred_len=2, stride=0)


# ---------------------------------------------------------------- bad input
GOOD = ["0\t1\t1.0\t2.0", "0\t2\t3.0\t4.0", "10\t1\t1.5\t2.5", "10\t2\t3.5\t4.5"]


def _write(tmp_path, name: str, lines: list[str] | bytes):
    path = tmp_path / name
    if isinstance(lines, bytes):
        path.write_bytes(lines)
    else:
        path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(
    "case, lines, line_no, words",
    [
        ("wrong_columns", GOOD[:2] + ["10\t1\t1.5"] + GOOD[3:], 3, "columns"),
        ("too_many_columns", GOOD[:3] + ["10\t2\t3.5\t4.5\t9.9"], 4, "columns"),
        ("not_a_number", GOOD[:1] + ["0\t2\tthree\t4.0"] + GOOD[2:], 2, "three"),
        ("nan", GOOD[:3] + ["10\t2\tnan\t4.5"], 4, "non-finite"),
        ("inf", GOOD[:1] + ["0\t2\t3.0\tinf"] + GOOD[2:], 2, "non-finite"),
        ("duplicate", GOOD + ["10\t1\t9.0\t9.0"], 5, "duplicate"),
    ],
)
def test_malformed_text_file_names_file_and_line(tmp_path, case, lines, line_no, words):
    path = _write(tmp_path, f"{case}.txt", lines)
    with pytest.raises(DataError) as err:
        read_trajectory_file(path)
    message = str(err.value)
    assert str(path) in message
    assert f":{line_no}:" in message
    assert words in message


def test_malformed_csv_names_file_and_line(tmp_path):
    path = _write(tmp_path, "bad.csv", ["frame,agent_id,x,y", "0,1,1.0,2.0", "0,2,3.0", "10,1,1.5,2.5"])
    with pytest.raises(DataError, match=r"bad\.csv:3:.*columns"):
        read_trajectory_file(path)


def test_csv_with_a_wrong_header_is_rejected(tmp_path):
    path = _write(tmp_path, "header.csv", ["time,id,x,y", "0,1,1.0,2.0"])
    with pytest.raises(DataError, match=r"header\.csv:1:.*frame,agent_id,x,y"):
        read_trajectory_file(path)


def test_non_utf8_bytes_name_file_and_line(tmp_path):
    path = _write(tmp_path, "latin1.txt", b"0\t1\t1.0\t2.0\n0\t2\t3.0\t4.0\n10\t1\t1.5\t\xe92.5\n")
    with pytest.raises(DataError) as err:
        read_trajectory_file(path)
    assert f"{path}:3:" in str(err.value) and "UTF-8" in str(err.value)


@pytest.mark.parametrize("content", [b"", b"\n\n   \n", b"# only a comment\n"])
def test_empty_file_names_the_file(tmp_path, content):
    path = _write(tmp_path, "empty.txt", content)
    with pytest.raises(DataError) as err:
        read_trajectory_file(path)
    assert str(path) in str(err.value) and "no rows" in str(err.value)


def test_missing_file_is_data_missing(tmp_path):
    with pytest.raises(DataMissingError, match="nope.txt"):
        read_trajectory_file(tmp_path / "nope.txt")


def test_missing_data_directory_says_where_and_how(tmp_path, monkeypatch):
    missing = tmp_path / "no_such_dir"
    with pytest.raises(DataMissingError) as err:
        resolve_data_dir(missing)
    message = str(err.value)
    assert "\n" not in message
    assert str(missing) in message
    assert "--data-dir" in message and "TRAJ_DATA_DIR" in message and "data download" in message
    monkeypatch.setenv("TRAJ_DATA_DIR", str(missing))
    with pytest.raises(DataMissingError, match=r"\$TRAJ_DATA_DIR"):
        make_split("eth", "within")


def test_incomplete_data_directory_names_the_missing_file(tmp_path):
    (tmp_path / "all_data").mkdir()
    with pytest.raises(DataMissingError) as err:
        make_split("hotel", "within", data_dir=tmp_path)
    assert "biwi_hotel_train.txt" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("dataset", ["mars", "eth2", ""])
def test_unknown_dataset_is_config_error(dataset, data_dir):
    with pytest.raises(ConfigError, match="unknown dataset"):
        make_split(dataset, "within", data_dir=data_dir)


@pytest.mark.parametrize("protocol", ["leave-one-out", "", "train"])
def test_unknown_protocol_is_config_error(protocol, data_dir):
    with pytest.raises(ConfigError, match="unknown protocol"):
        make_split("eth", protocol, data_dir=data_dir)
