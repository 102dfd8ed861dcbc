"""Predictors whose code escapes its job: sys.exit(), a KeyboardInterrupt of its own, os._exit(), children in
new sessions. Each fails its own job with a reason naming it; every other job's row is written."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.runs.runner import RunOptions

ROOT = Path(__file__).resolve().parents[1]
ESCAPE_PLUGINS = str(ROOT / "tests" / "plugins" / "escape_plugins.py")
INLINE = RunOptions(backend="inline", progress=False)


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("synthetic"))


def _config(data_dir: Path, predictors: list[str], **kw) -> CompareConfig:
    return CompareConfig(datasets=["eth"], predictors=predictors, data_dir=str(data_dir), plugins=[ESCAPE_PLUGINS],
                         **kw)


def _cli(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *args], capture_output=True, text=True,
                          env={**os.environ, "TRAJ_QUIET": "1", **(env or {})}, timeout=timeout)


def _errors(csv: Path) -> dict[str, str]:
    df = pd.read_csv(csv)
    df = df[df["dataset"] != "mean"]
    return {p: (s if s != "failed" else f"failed: {e}") for p, s, e in zip(df["predictor"], df["status"], df["error"])}


# ------------------------------------------------------------------ sys.exit() and KeyboardInterrupt
@pytest.mark.parametrize("code", [0, 3])
def test_sys_exit_in_a_predictor_fails_its_inline_job_only(synthetic_dir, tmp_path, monkeypatch, code):
    monkeypatch.setenv("TRAJ_TEST_EXIT_CODE", str(code))
    res = run_compare(_config(synthetic_dir, ["exiter", "cv"]), out=tmp_path / "lb.csv", run=INLINE)
    assert _errors(tmp_path / "lb.csv") == {
        "cv": "ok", "exiter": f"failed: predictor 'exiter' called sys.exit({code}) in predict"}
    assert res.summary.failed == 1


def test_a_keyboard_interrupt_raised_by_a_predictor_fails_its_job_only(synthetic_dir, tmp_path):
    run_compare(_config(synthetic_dir, ["interrupter", "cv"]), out=tmp_path / "lb.csv", run=INLINE)
    assert _errors(tmp_path / "lb.csv") == {
        "cv": "ok", "interrupter": "failed: predictor 'interrupter' raised KeyboardInterrupt (not a Ctrl-C) in fit"}


@pytest.mark.slow
def test_a_real_sigint_during_an_inline_job_still_stops_the_run(synthetic_dir, tmp_path, monkeypatch):
    """The user's Ctrl-C (SIGINT raised while the predictor sleeps) is not mistaken for the predictor's own."""
    monkeypatch.setenv("TRAJ_TEST_SLEEP", "30")
    import threading

    timer = threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    t0 = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            run_compare(_config(synthetic_dir, ["napper"]), out=tmp_path / "lb.csv", run=INLINE)
    finally:
        timer.cancel()
    assert time.monotonic() - t0 < 20


@pytest.mark.slow
def test_check_of_a_predictor_calling_sys_exit_fails_with_a_reason():
    run = _cli("check", "--plugin", ESCAPE_PLUGINS, "exiter")
    assert run.returncode == 1, run.stdout + run.stderr
    assert "FAIL  shapes_and_horizon         predictor 'exiter' called sys.exit(0)" in run.stdout
