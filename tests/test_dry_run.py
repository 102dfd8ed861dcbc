"""``--dry-run`` checks a command's options, names and data and plans its jobs, then stops: nothing is run or
written."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

import cli
from toolkit.data.synthetic import write_synthetic_data

runner = CliRunner()


@pytest.fixture(scope="module")
def small_data(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("walkers"), n_agents=30, n_steps=60, seed=3)


def invoke(*args: str):
    return runner.invoke(cli.app, [str(a) for a in args], env={"TRAJ_QUIET": "1"})


def compare(data: Path, out: Path, predictors: str, *extra: str):
    return invoke("compare", "--datasets", "eth", "--data-dir", data, "--predictors", predictors, "--backend",
                  "inline", "--bootstrap", "0", "--quiet", "--out", out, *extra)


def every_file(root: Path) -> list[Path]:
    return sorted(root.rglob("*"))


@pytest.mark.slow
def test_a_dry_run_plans_the_jobs_and_writes_nothing(small_data, tmp_path):
    out = tmp_path / "results" / "lb.csv"
    res = compare(small_data, out, "cv,kalman-cv", "--dry-run")
    assert res.exit_code == 0, res.output
    (line,) = res.stdout.splitlines()
    assert line.startswith("dry run: 2 job(s) planned (2 predictor(s): cv, kalman-cv; 1 dataset(s): eth), "
                           "0 already in the results store")
    assert line.endswith("nothing was run or written")
    assert every_file(tmp_path) == []


@pytest.mark.slow
def test_a_dry_run_counts_finished_jobs_and_refuses_what_the_run_would(small_data, tmp_path):
    out = tmp_path / "lb.csv"
    assert compare(small_data, out, "cv").exit_code == 0
    files = {p: p.read_bytes() for p in every_file(tmp_path) if p.is_file()}

    res = compare(small_data, out, "cv,kalman-cv", "--dry-run")
    assert res.exit_code == 0, res.output
    assert "2 job(s) planned" in res.stdout and "1 already in the results store" in res.stdout

    refused = compare(small_data, out, "kalman-cv", "--dry-run")  # the run would drop cv's rows
    assert refused.exit_code == 2 and "--force" in refused.stderr
    assert {p: p.read_bytes() for p in every_file(tmp_path) if p.is_file()} == files


@pytest.mark.parametrize(("args", "message"), [
    (("--datasets", "nowhere/walks.csv"), "error: file not found: nowhere/walks.csv"),
    (("--predictors", "cv,kalman-cvv"), "kalman-cv"),
    (("--baseline", "lstm"), "--baseline 'lstm' is not among the predictors compared"),
])
def test_a_dry_run_refuses_what_the_run_would(small_data, tmp_path, args, message):
    res = invoke("compare", "--data-dir", small_data, "--datasets", "eth", "--predictors", "cv", "--quiet",
                 "--out", tmp_path / "lb.csv", "--dry-run", *args)
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert every_file(tmp_path) == []


@pytest.mark.slow
def test_sweep_and_reproduce_dry_runs(small_data, tmp_path):
    res = invoke("sweep", "--param", "dropout", "--values", "0.1,0.3", "--predictors", "lstm-mc", "--datasets", "eth",
                 "--data-dir", small_data, "--quiet", "--out", tmp_path / "sweep.csv", "--dry-run")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith("dry run: 2 job(s) planned (1 predictor(s): lstm-mc; 1 dataset(s): eth)")

    res = invoke("reproduce", "--datasets", "eth", "--data-dir", small_data, "--quiet", "--out-dir", tmp_path / "rr",
                 "--dry-run")
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == ["random", "within"]
    assert all("dry run: 7 job(s) planned (7 predictor(s)" in line for line in lines)
    assert every_file(tmp_path) == []
