"""Readers of the generic CSV, Trajnet++ ndjson and Stanford Drone formats, on fixtures written here."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit.data.formats import detect_format, read_csv_table, read_sdd, read_trajnet
from toolkit.data.recordings import load_recording, read_trajectory_file
from toolkit.errors import ConfigError, DataError

#: (frame, agent, x, y) of two walkers over three annotated frames.
ROWS = np.array(
    [
        [0, 1, 1.0, 2.0],
        [0, 2, 5.0, 6.0],
        [10, 1, 1.5, 2.5],
        [10, 2, 5.5, 6.5],
        [20, 1, 2.0, 3.0],
        [20, 2, 6.0, 7.0],
    ]
)


def _social_gan(tmp_path):
    path = tmp_path / "walk.txt"
    path.write_text("".join(f"{f:g}\t{a:g}\t{x:g}\t{y:g}\n" for f, a, x, y in ROWS))
    return path


def test_mapped_csv_with_bom_crlf_and_extra_columns_reads_the_same_rows(tmp_path):
    lines = ["note,frame_id,pos_x,pos_y,track"]
    lines += [f"n{i},{f:g},{x:g},{y:g},{a:g}" for i, (f, a, x, y) in enumerate(ROWS[::-1])]
    path = tmp_path / "walk.csv"
    path.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(lines).encode() + b"\r\n")
    table = read_csv_table(path, {"frame": "frame_id", "agent_id": "track", "x": "pos_x", "y": "pos_y"})
    np.testing.assert_array_equal(table.rows, ROWS)
    assert table.times is None
    rec = load_recording(path, columns={"frame": "frame_id", "agent_id": "track", "x": "pos_x", "y": "pos_y"})
    np.testing.assert_array_equal(rec.rows, read_trajectory_file(_social_gan(tmp_path)))
    assert rec.frame_step == 10 and rec.dt == 0.4


def test_csv_with_the_plain_header_matches_the_social_gan_reader(tmp_path):
    path = tmp_path / "plain.csv"
    path.write_text("frame,agent_id,x,y\n" + "".join(f"{f:g},{a:g},{x:g},{y:g}\n" for f, a, x, y in ROWS))
    assert detect_format(path) == "csv"
    np.testing.assert_array_equal(load_recording(path).rows, load_recording(_social_gan(tmp_path)).rows)


def test_csv_t_column_is_read_in_seconds(tmp_path):
    path = tmp_path / "timed.csv"
    path.write_text("agent_id,x,y,t\n" + "".join(f"{a:g},{x:g},{y:g},{f / 25:g}\n" for f, a, x, y in ROWS))
    table = read_csv_table(path)
    np.testing.assert_allclose(table.times, ROWS[:, 0] / 25)
    rec = load_recording(path)  # t column: put on the 0.4 s clock, frames are seconds
    np.testing.assert_allclose(rec.rows[:, 0], ROWS[:, 0] / 25)
    np.testing.assert_array_equal(rec.rows[:, 1:], ROWS[:, 1:])
    assert rec.frame_step == pytest.approx(0.4)


@pytest.mark.parametrize(
    "lines, line_no, words",
    [
        (["frame,who,x,y", "0,1,1,2"], 1, "lacks column(s) 'agent_id'"),
        (["frame,agent_id,x,y", "0,1,1,2", "10,1,1"], 3, "expected 4 columns"),
        (["frame,agent_id,x,y", "0,1,1,2", "10,1,one,2"], 3, "x is not a number: 'one'"),
        (["frame,agent_id,x,y", "0,1,nan,2"], 2, "not finite"),
        (["frame,agent_id,x,y", "0,1,1,2", "0,1,3,4"], 3, "duplicate row"),
        (["frame,agent_id,x,y"], 1, "no rows"),
    ],
)
def test_bad_csv_names_file_and_line(tmp_path, lines, line_no, words):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError) as err:
        read_csv_table(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line_no}: ") and words in message and "\n" not in message


def test_unknown_mapping_key_is_a_config_error(tmp_path):
    path = tmp_path / "a.csv"
    path.write_text("frame,agent_id,x,y\n0,1,1,2\n")
    with pytest.raises(ConfigError, match="unknown column 'speed'"):
        read_csv_table(path, {"speed": "v"})


def _trajnet(tmp_path, extra: list[str] = ()) -> object:
    lines = [json.dumps({"scene": {"id": 0, "p": 1, "s": 0, "e": 20, "fps": 2.5, "tag": 1}})]
    lines += [json.dumps({"track": {"f": int(f), "p": int(a), "x": x, "y": y}}) for f, a, x, y in ROWS]
    path = tmp_path / "walk.ndjson"
    path.write_text("\n".join(lines + list(extra)) + "\n")
    return path


def test_trajnet_tracks_are_read_and_scenes_skipped(tmp_path):
    path = _trajnet(tmp_path)
    assert detect_format(path) == "trajnet"
    np.testing.assert_array_equal(read_trajnet(path).rows, ROWS)
    np.testing.assert_array_equal(load_recording(path).rows, ROWS)


@pytest.mark.parametrize(
    "bad, words",
    [('{"track": {"f": 30, "p": 1, "x": 1.0}}', "needs the keys f, p, x and y"),
     ('{"track": {"f": 30, "p": 1, "x": 1.0, "y": ', "not JSON"),
     ('{"person": 3}', "scene"),
     ('{"track": {"f": 30, "p": 1, "x": "far", "y": 1}}', "x is not a number")],
)
def test_bad_trajnet_names_file_and_line(tmp_path, bad, words):
    path = _trajnet(tmp_path, [bad])
    with pytest.raises(DataError) as err:
        read_trajnet(path)
    assert str(err.value).startswith(f"{path}:{len(ROWS) + 2}: ") and words in str(err.value)


SDD = [
    '1 10 20 30 40 0 0 0 0 "Pedestrian"',
    '1 12 22 32 42 12 0 0 1 "Pedestrian"',
    '1 14 24 34 44 24 1 0 0 "Pedestrian"',  # lost: dropped
    '1 16 26 36 46 36 0 1 0 "Pedestrian"',
    '2 100 100 140 120 0 0 0 0 "Biker"',
    '2 104 100 144 120 12 0 0 0 "Biker"',
]


def test_sdd_box_centres_scaled_lost_rows_dropped_and_labels_filtered(tmp_path):
    path = tmp_path / "annotations.txt"
    path.write_text("\n".join(SDD) + "\n")
    assert detect_format(path) == "sdd"
    table = read_sdd(path)
    assert table.rows.shape == (5, 4)
    np.testing.assert_array_equal(read_sdd(path, ["pedestrian"]).rows,
                                  [[0, 1, 20, 30], [12, 1, 22, 32], [36, 1, 26, 36]])
    # 30 fps video frames, 0.05 m per pixel; frame 12 is 0.4 s, frame 36 is 1.2 s (after a lost gap)
    rec = load_recording(path, scale=0.05, labels=("Pedestrian",))
    np.testing.assert_allclose(rec.rows, [[0, 1, 1.0, 1.5], [12, 1, 1.1, 1.6], [36, 1, 1.3, 1.8]])
    assert rec.frame_step == pytest.approx(12)
    assert len(rec.tracks()) == 2  # the lost frame splits the track


def test_sdd_needs_a_scale_and_bad_lines_name_file_and_line(tmp_path):
    path = tmp_path / "annotations.txt"
    path.write_text("\n".join(SDD[:2] + ['1 14 24 34 "Pedestrian"']) + "\n")
    with pytest.raises(ConfigError, match="metres per pixel"):
        load_recording(path)
    with pytest.raises(DataError, match=rf"{path}:3: expected 10 fields"):
        read_sdd(path)
    path.write_text('1 10 20 30 40 zero 0 0 0 "Pedestrian"\n')
    with pytest.raises(DataError, match=rf"{path}:1: frame is not a number"):
        read_sdd(path)


def test_units_scale_positions(tmp_path):
    path = _social_gan(tmp_path)
    np.testing.assert_allclose(load_recording(path, units="cm").rows[:, 2:], ROWS[:, 2:] / 100)
    np.testing.assert_allclose(load_recording(path, scale=2.0).rows[:, 2:], ROWS[:, 2:] * 2)
    with pytest.raises(ConfigError, match="units or scale, not both"):
        load_recording(path, units="cm", scale=2.0)
    with pytest.raises(ConfigError, match="pixels need scale"):
        load_recording(path, units="px")
    with pytest.raises(ConfigError, match="unknown units 'feet'"):
        load_recording(path, units="feet")


def test_csv_agent_ids_that_are_names_are_numbered_by_first_appearance(tmp_path):
    path = tmp_path / "named.csv"
    path.write_text("frame,agent_id,x,y\n0,ped_b,1,2\n0,ped_a,5,6\n10,ped_b,1.5,2.5\n10,ped_a,5.5,6.5\n")
    rows = read_csv_table(path).rows
    np.testing.assert_array_equal(rows[:, 1], [1, 2, 1, 2])  # ped_b first, then ped_a
    np.testing.assert_array_equal(rows[:, 2:], [[1, 2], [5, 6], [1.5, 2.5], [5.5, 6.5]])
    path.write_text("frame,agent_id,x,y\n0,ped_b,1,2\n0,,5,6\n")
    with pytest.raises(DataError, match=rf"{path}:3: empty agent id"):
        read_csv_table(path)
