"""One's own data on the command line: --columns, common header spellings, a doubtful frame rate, a missing path."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import cli
from toolkit.data import make_split
from toolkit.data.datasets import open_dataset
from toolkit.data.formats import read_csv_table
from toolkit.data.recordings import suggested_fps
from toolkit.errors import ConfigError
from toolkit.experiments.options import parse_columns

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]


def walkers(path: Path, *, rate: float, header: str = "frame,agent_id,x,y", speeds: tuple[float, float] = (1.0, 1.7),
            n_agents: int = 6, seconds: float = 60.0, frame_step: int = 1, scale: float = 1.0) -> Path:
    """Walkers at speeds spread over ``speeds`` (m/s) in fixed directions, sampled ``rate`` times a second, frame
    numbers stepping by ``frame_step``, positions in metres times ``scale``."""
    rng = np.random.default_rng(0)
    lines = [header]
    for a, speed in enumerate(np.linspace(*speeds, n_agents), start=1):
        start, angle = rng.uniform(-5, 5, 2), rng.uniform(0, 2 * np.pi)
        v = speed * np.array([np.cos(angle), np.sin(angle)])
        for k in range(int(seconds * rate)):
            x, y = (scale * (start + v * k / rate)).tolist()
            lines.append(f"{k * frame_step},{a},{x:.5f},{y:.5f}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def export(tmp_path: Path, *args: str):
    out = tmp_path / "w.npz"
    return runner.invoke(cli.app, ["export-windows", "--out", str(out), "--obs-len", "4", "--pred-len", "4", *args],
                         env={"TRAJ_QUIET": "1"}), out


def test_columns_on_the_command_line_name_a_files_own_header(tmp_path):
    data = walkers(tmp_path / "plaza.csv", rate=10, header="f,who,east,north")
    res, out = export(tmp_path, "--datasets", str(data), "--fps", "10")
    assert res.exit_code != 0
    assert "--columns" in res.stderr and "'agent_id'" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res, out = export(tmp_path, "--datasets", str(data), "--fps", "10", "--columns", "frame=f,agent=who,x=east,y=north")
    assert res.exit_code == 0, res.output
    assert out.is_file() and int(res.stdout.split()[0]) > 0


@pytest.mark.slow
def test_compare_reads_a_files_own_header_with_columns(tmp_path):
    import pandas as pd

    data = walkers(tmp_path / "plaza.csv", rate=10, header="f,who,east,north")
    out = tmp_path / "lb.csv"
    res = runner.invoke(cli.app, ["compare", "--datasets", str(data), "--fps", "10", "--columns",
                                  "frame=f,agent=who,x=east,y=north", "--predictors", "cv", "--obs-len", "4",
                                  "--pred-len", "4", "--backend", "inline", "--bootstrap", "0", "--quiet", "--out",
                                  str(out)], env={"TRAJ_QUIET": "1"})
    assert res.exit_code == 0, res.output
    board = pd.read_csv(out)
    assert set(board["dataset"]) == {"plaza", "mean"} and (board["status"] == "ok").all()


@pytest.mark.parametrize("header", ["Frame_ID,Ped_ID,pos_x,pos_y", "frame id,track_id,X,Y", "frame,id,x,y",
                                    "timestamp_ignored,frame_number,person_id,position_x,position_y"])
def test_common_header_spellings_are_found_without_a_mapping(tmp_path, header):
    canonical = read_csv_table(walkers(tmp_path / "a.csv", rate=10))
    if header.startswith("timestamp_ignored"):  # an extra leading column: shift every row by one field
        lines = (tmp_path / "a.csv").read_text().splitlines()
        (tmp_path / "b.csv").write_text("\n".join([header] + [f"7,{s}" for s in lines[1:]]) + "\n")
    else:
        walkers(tmp_path / "b.csv", rate=10, header=header)
    table = read_csv_table(tmp_path / "b.csv")
    assert np.array_equal(table.rows, canonical.rows)


def test_a_mapping_wins_over_the_spellings(tmp_path):
    path = tmp_path / "two.csv"
    path.write_text("frame,agent_id,x,y,x_m,y_m\n0,1,0,0,5,5\n1,1,1,1,6,6\n", encoding="utf-8")
    assert read_csv_table(path).rows[:, 2].tolist() == [0.0, 1.0]
    assert read_csv_table(path, {"x": "x_m", "y": "y_m"}).rows[:, 2].tolist() == [5.0, 6.0]


@pytest.mark.parametrize(("text", "message"), [
    ("frame", "OURS=THEIRS"), ("fram=f", "did you mean 'frame'"), ("x=a,x=b", "twice"), ("agent=a,agent_id=b", "twice"),
])
def test_bad_columns_are_refused_in_one_line(text, message):
    with pytest.raises(ConfigError, match=message) as info:
        parse_columns(text)
    assert "--columns" in str(info.value) and "\n" not in str(info.value)


def test_columns_take_our_short_names():
    assert parse_columns("frame=f,agent=id,x=x,y=y,time=sec") == {"frame": "f", "agent_id": "id", "x": "x", "y": "y",
                                                                  "t": "sec"}
    assert parse_columns(None) == {}


@pytest.mark.parametrize(("rate", "frame_step", "expected"), [(10, 1, 10.0), (25, 1, 25.0), (10, 3, 30.0)])
def test_frames_faster_than_the_assumed_step_suggest_their_rate(tmp_path, rate, frame_step, expected):
    data = walkers(tmp_path / "fast.csv", rate=rate, frame_step=frame_step)
    rows = read_csv_table(data).rows
    fps, speed = suggested_fps(rows, float(frame_step), 0.4)
    # 90 % of the moves are slower than about the fastest walker's 1.7 m/s, seen at 2.5 / rate of it
    assert fps == expected and speed == pytest.approx(1.7 * 2.5 / rate, rel=0.05)


def test_a_plausible_walk_suggests_nothing(tmp_path):
    assert suggested_fps(read_csv_table(walkers(tmp_path / "slow.csv", rate=2.5)).rows, 1.0, 0.4) is None


def test_no_eth_ucy_scene_read_at_its_own_step_is_doubted(data_dir):
    from toolkit.data.recordings import infer_frame_step
    from toolkit.data.scenes import FILE_CHECKSUMS

    files = sorted(rel for rel in FILE_CHECKSUMS if rel.startswith("all_data/"))
    assert len(files) == 8
    for rel in files:
        rows = np.loadtxt(data_dir / rel)
        assert suggested_fps(rows, infer_frame_step(rows), 0.4) is None, rel


def test_positions_not_in_metres_are_named_as_a_possible_cause(tmp_path, caplog):
    data = walkers(tmp_path / "centimetres.csv", rate=2.5, scale=100.0)
    with caplog.at_level(logging.WARNING, logger="toolkit.data.recordings"):
        ds = open_dataset(str(data))
        ds.load(ds.files[0])
    (message,) = [r.getMessage() for r in caplog.records if "no frame rate given" in r.getMessage()]
    assert "too fast for walkers" in message and "check that the positions are in metres" in message


def test_reading_without_fps_warns_once_with_the_suggested_option(tmp_path, caplog):
    data = walkers(tmp_path / "fast.csv", rate=10)
    with caplog.at_level(logging.WARNING, logger="toolkit.data.recordings"):
        ds = open_dataset(str(data))
        ds.load(ds.files[0])
        ds.load(ds.files[0])
    warned = [r.getMessage() for r in caplog.records if "no frame rate given" in r.getMessage()]
    assert len(warned) == 1 and "(e.g. --fps 10)" in warned[0] and str(data.resolve()) in warned[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="toolkit.data.recordings"):
        ds = open_dataset(str(walkers(tmp_path / "given.csv", rate=10)), fps=10.0)
        ds.load(ds.files[0])
    assert not [r for r in caplog.records if "no frame rate given" in r.getMessage()]


@pytest.mark.slow
def test_the_command_line_shows_the_rate_warning(tmp_path):
    data = walkers(tmp_path / "mall.csv", rate=10)

    def run(*extra: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(ROOT / "cli.py"), "export-windows", "--out", str(tmp_path / "w.npz"),
                               "--obs-len", "4", "--pred-len", "4", "--datasets", str(data), *extra],
                              capture_output=True, text=True, timeout=120, cwd=tmp_path,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})

    res = run()
    assert res.returncode == 0, res.stderr
    warned = [line for line in res.stderr.splitlines() if "no frame rate given" in line]
    assert len(warned) == 1 and "(e.g. --fps 10)" in warned[0] and "mall.csv" in warned[0], res.stderr
    res = run("--fps", "10")
    assert res.returncode == 0, res.stderr
    assert "no frame rate given" not in res.stderr


@pytest.mark.parametrize("given", ["nowhere/my_recording.csv", "my_recording.csv", "./campus.toml", "~/walks"])
def test_a_missing_path_is_file_not_found(tmp_path, given, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res, out = export(tmp_path, "--datasets", given)
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0] == f"error: file not found: {Path(given).expanduser()}", res.stderr
    assert not out.exists()
    with pytest.raises(ConfigError, match="^file not found: "):
        make_split(given, "within")


def test_a_name_that_is_no_path_stays_an_unknown_dataset():
    with pytest.raises(ConfigError, match="unknown dataset 'atlantis'"):
        open_dataset("atlantis")
