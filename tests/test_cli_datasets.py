"""``compare --datasets`` on datasets of one's own: a CSV file, a dataset card, ``--fps`` and ``--dt``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import cli
from toolkit.data.synthetic import synthetic_recording


def write_csv(path: Path, *, seed: int = 0, n_agents: int = 8, n_steps: int = 240) -> Path:
    """Constant-velocity walkers at 10 Hz, frame numbers counting 0, 1, 2, ..."""
    rec = synthetic_recording(n_agents=n_agents, n_steps=n_steps, dt=0.1, seed=seed, stagger=False)
    frames = np.rint(rec.rows[:, 0] / rec.frame_step).astype(int)
    lines = ["frame,agent_id,x,y"] + [
        f"{f},{int(a)},{x:.4f},{y:.4f}" for f, (_, a, x, y) in zip(frames, rec.rows)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def compare(tmp_path: Path, *args: str, name: str = "lb.csv"):
    out = tmp_path / name
    res = CliRunner().invoke(cli.app, [
        "compare", "--predictors", "cv,kalman-cv", "--out", str(out), "--backend", "inline",
        "--bootstrap", "0", "--quiet", "--obs-len", "4", "--pred-len", "4", *args,
    ])
    return res, out


@pytest.mark.slow
def test_csv_file_runs_resumes_and_recomputes_when_edited(tmp_path: Path) -> None:
    data = write_csv(tmp_path / "my.csv")
    args = ("--datasets", str(data), "--fps", "10", "--dt", "0.4")
    res, out = compare(tmp_path, *args)
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out)
    assert set(df["dataset"]) == {"my", "mean"}
    mine = df[df["dataset"] == "my"]
    assert set(mine["predictor"]) == {"cv", "kalman-cv"}
    assert (mine["status"] == "ok").all() and (mine["n_windows"] > 0).all()
    assert "2 job(s) computed, 0 taken from the results store" in res.output

    res, _ = compare(tmp_path, *args)
    assert res.exit_code == 0, res.output
    assert "0 job(s) computed, 2 taken from the results store" in res.output

    write_csv(data, seed=1)
    res, _ = compare(tmp_path, *args)
    assert res.exit_code == 0, res.output
    assert "2 job(s) computed, 0 taken from the results store" in res.output


def test_dt_not_a_multiple_of_the_step_is_one_line(tmp_path: Path) -> None:
    data = write_csv(tmp_path / "my.csv")
    res, out = compare(tmp_path, "--datasets", str(data), "--fps", "10", "--dt", "0.25")
    assert res.exit_code != 0
    assert res.exception is None or isinstance(res.exception, SystemExit)
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "not a whole multiple" in lines[0], res.output
    assert "Traceback" not in res.output
    assert not out.exists()


def test_unknown_dataset_names_the_known_ones(tmp_path: Path) -> None:
    res, _ = compare(tmp_path, "--datasets", "atlantis")
    assert res.exit_code != 0
    assert res.output.strip().splitlines() == [res.output.strip()]
    assert "unknown dataset 'atlantis'; known: eth, hotel, univ, zara1, zara2" in res.output
    assert "path" in res.output


@pytest.mark.slow
def test_dataset_card_and_loo_folds(tmp_path: Path) -> None:
    walks = tmp_path / "walks"
    walks.mkdir()
    write_csv(walks / "a.csv", seed=0)
    write_csv(walks / "b.csv", seed=2)
    card = tmp_path / "campus.toml"
    card.write_text('name = "campus"\nfiles = ["walks/*.csv"]\nformat = "csv"\nfps = 10\n'
                    '[split]\ntrain = ["a.csv"]\ntest = ["b.csv"]\n')
    res, out = compare(tmp_path, "--datasets", str(card))
    assert res.exit_code == 0, res.output
    assert set(pd.read_csv(out)["dataset"]) == {"campus", "mean"}

    res, out = compare(tmp_path, "--datasets", str(card), "--protocol", "card", name="card.csv")
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out)
    assert set(df["dataset"]) == {"campus", "mean"} and set(df["protocol"]) == {"card"}

    res, out = compare(tmp_path, "--datasets", str(card), "--protocol", "loo", name="loo.csv")
    assert res.exit_code == 0, res.output
    assert set(pd.read_csv(out)["dataset"]) == {"campus:a", "campus:b", "mean"}
