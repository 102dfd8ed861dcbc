"""A run into an --out holding another run's rows is refused in one line (or replaces them with --force)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

import cli
from toolkit.data.synthetic import write_synthetic_data

runner = CliRunner()


@pytest.fixture(scope="module")
def small_data(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("walkers"), n_agents=30, n_steps=60, seed=3)


def compare(data: Path, out: Path, predictors: str, *extra: str):
    return runner.invoke(cli.app, ["compare", "--datasets", "eth", "--data-dir", str(data), "--predictors",
                                   predictors, "--backend", "inline", "--bootstrap", "0", "--quiet", "--out",
                                   str(out), *extra], env={"TRAJ_QUIET": "1"})


def board(out: Path) -> set[tuple[str, str]]:
    df = pd.read_csv(out)
    return set(zip(df["dataset"], df["predictor"]))


@pytest.mark.slow
def test_a_second_run_never_drops_the_first_runs_rows_silently(small_data, tmp_path):
    out = tmp_path / "lb.csv"
    first = compare(small_data, out, "cv")
    assert first.exit_code == 0, first.output
    assert board(out) == {("eth", "cv"), ("mean", "cv")}
    before = out.read_bytes()

    other = compare(small_data, out, "kalman-cv")
    assert other.exit_code == 2
    lines = [line for line in other.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, other.stderr
    assert str(out) in lines[0] and "--force" in lines[0] and "another --out" in lines[0] and "cv on eth" in lines[0]
    assert out.read_bytes() == before  # nothing replaced

    again = compare(small_data, out, "cv")  # the same command again keeps every row
    assert again.exit_code == 0, again.output
    wider = compare(small_data, out, "cv,kalman-cv")  # so does a superset, reusing the finished job
    assert wider.exit_code == 0, wider.output
    assert board(out) == {("eth", "cv"), ("mean", "cv"), ("eth", "kalman-cv"), ("mean", "kalman-cv")}

    forced = compare(small_data, out, "kalman-cv", "--force")
    assert forced.exit_code == 0, forced.output
    assert board(out) == {("eth", "kalman-cv"), ("mean", "kalman-cv")}


def test_a_leaderboard_no_run_recorded_is_not_replaced(small_data, tmp_path):
    out = tmp_path / "mine.csv"
    out.write_text("dataset,predictor\nmy,table\n", encoding="utf-8")
    res = compare(small_data, out, "cv")
    assert res.exit_code == 2
    assert "--force" in res.stderr and "no run of this toolkit recorded its rows" in res.stderr
    assert out.read_text(encoding="utf-8") == "dataset,predictor\nmy,table\n"


def test_score_has_its_own_default_output():
    from typer.main import get_command

    commands = get_command(cli.app).commands
    defaults = {name: next(p.default for p in commands[name].params if p.name == "out")
                for name in ("compare", "score")}
    assert Path(defaults["score"]) != Path(defaults["compare"])
    assert Path(defaults["score"]).suffix == ".csv"
