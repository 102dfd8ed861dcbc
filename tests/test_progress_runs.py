"""What the parent sees of its jobs: phases through the worker's progress file, inline phases, and --quiet."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

import cli
import toolkit.progress
from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, build_jobs
from toolkit.results.layout import RunDirectory
from toolkit.runs.jobs import job_key
from toolkit.runs.runner import RunOptions, run_jobs
from toolkit.scoring.job import EXECUTOR

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = str(ROOT / "tests" / "plugins" / "runner_plugins.py")


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("synthetic"), n_agents=12, n_steps=60)


def _phases(summary, key: str) -> list[str]:
    names = [p.name for p in summary.progress.phases_of(key)]
    return [n for i, n in enumerate(names) if i == 0 or names[i - 1] != n]  # consecutive repeats once


@pytest.mark.slow
def test_the_parent_sees_each_training_epoch_and_its_loss_from_a_worker(synthetic: Path, tmp_path: Path) -> None:
    """A real LSTM trained for two epochs in a worker process: the parent's state holds every phase."""
    config = CompareConfig(datasets=["zara1"], predictors=["lstm"], data_dir=synthetic, quick=True,
                           overrides={"epochs": 2, "cache_dir": str(tmp_path / "models")})
    specs = build_jobs(config)
    summary = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=1, progress=False),
                       executor=EXECUTOR)
    assert summary.failed == 0, summary.records[0].error
    key = job_key(specs[0])
    phases = summary.progress.phases_of(key)
    training = [p for p in phases if p.name == "training" and p.step is not None]
    assert [(p.step, p.total) for p in training] == [(1, 2), (2, 2)]
    assert all(math.isfinite(p.loss) and p.loss > 0 and math.isfinite(p.val_loss) for p in training)
    assert _phases(summary, key) == ["loading", "fitting", "training", "predicting", "scoring"]
    assert summary.progress.counts() == {"total": 1, "done": 1, "stored": 0, "running": 0, "failed": 0, "queued": 0}
    events = [e.event for e in summary.progress.history if e.key == key]
    assert events[0] == "started" and events[-1] == "done" and events.count("done") == 1


@pytest.mark.slow
def test_a_broken_progress_file_does_not_fail_the_run(synthetic: Path, tmp_path: Path) -> None:
    """A predictor that scribbles over its worker's progress file: the job succeeds, the counts are right."""
    config = CompareConfig(datasets=["zara1"], predictors=["scribbler", "cv"], data_dir=synthetic, plugins=[PLUGIN])
    specs = build_jobs(config)
    summary = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=2, progress=False),
                       executor=EXECUTOR)
    assert [r.status for r in summary.records] == ["ok", "ok"], [r.error for r in summary.records]
    c = summary.progress.counts()
    assert (c["done"], c["running"], c["failed"], c["queued"]) == (2, 0, 0, 0)
    # the events after the damage (predicting, scoring) still arrived
    assert _phases(summary, job_key(specs[0]))[-2:] == ["predicting", "scoring"]


def test_inline_jobs_report_their_phases_directly(synthetic: Path, tmp_path: Path) -> None:
    config = CompareConfig(datasets=["zara1", "eth"], predictors=["cv"], data_dir=synthetic)
    specs = build_jobs(config)
    summary = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(backend="inline", progress=False),
                       executor=EXECUTOR)
    for spec in specs:
        assert _phases(summary, job_key(spec)) == ["loading", "fitting", "predicting", "scoring"]
    again = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(backend="inline", progress=False),
                     executor=EXECUTOR)
    assert again.progress.counts()["stored"] == 2 and not again.progress.history


def test_quiet_shows_nothing_of_the_display_and_lines_show_each_job(synthetic: Path, tmp_path: Path,
                                                                     monkeypatch) -> None:
    monkeypatch.setattr(toolkit.progress, "_QUIET", True)  # restored after the test (the CLI sets it)
    args = ["compare", "--datasets", "zara1", "--predictors", "cv", "--data-dir", str(synthetic), "--backend",
            "inline", "--bootstrap", "0"]
    quiet = CliRunner().invoke(cli.app, [*args, "--out", str(tmp_path / "q.csv"), "--quiet"])
    assert quiet.exit_code == 0, quiet.output
    assert "1 job(s) computed" in quiet.output  # the summary line is not the display
    assert "job(s): " not in quiet.output and "done    cv" not in quiet.output and "elapsed" not in quiet.output
    shown = CliRunner().invoke(cli.app, [*args, "--out", str(tmp_path / "s.csv")])
    assert shown.exit_code == 0, shown.output
    assert "1 job(s): 0 from the results store, 1 to run" in shown.output  # not a terminal: plain lines
    assert "[1/1] done    cv · zara1 · within" in shown.output
