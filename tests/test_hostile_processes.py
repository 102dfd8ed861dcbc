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

from tests.process_checks import alive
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
    # SIGINT as a fresh interpreter has it, whatever earlier tests of the session left behind
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    nap = tmp_path / "napping"
    monkeypatch.setenv("TRAJ_TEST_SLEEP", "30")
    monkeypatch.setenv("TRAJ_TEST_NAP_FILE", str(nap))
    import threading

    def press_ctrl_c() -> None:  # once the predictor sleeps, however long the run took to get there
        deadline = time.monotonic() + 25
        while not nap.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    timer = threading.Thread(target=press_ctrl_c, daemon=True)
    t0 = time.monotonic()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            run_compare(_config(synthetic_dir, ["napper"]), out=tmp_path / "lb.csv", run=INLINE)
    finally:
        timer.join(30)
        signal.signal(signal.SIGINT, previous)
    assert nap.exists()  # the interrupt came while the predictor slept
    assert time.monotonic() - t0 < 28  # it stopped the 30 s sleep


@pytest.mark.slow
def test_check_of_a_predictor_calling_sys_exit_fails_with_a_reason():
    run = _cli("check", "--plugin", ESCAPE_PLUGINS, "exiter")
    assert run.returncode == 1, run.stdout + run.stderr
    assert "FAIL  shapes_and_horizon         predictor 'exiter' called sys.exit(0)" in run.stdout


# ------------------------------------------------------------------ children in sessions of their own
def _gone_within(pids: list[int], seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not any(alive(p) for p in pids)


@pytest.fixture
def left_running(tmp_path, monkeypatch):
    """The file the plug-ins list the processes they leave running in; whatever of them still runs when the test
    ends (passed or failed) is killed."""
    pid_file = tmp_path / "left-running.pids"
    monkeypatch.setenv("TRAJ_TEST_CHILD_PID_FILE", str(pid_file))
    yield pid_file
    pids = [int(p) for p in pid_file.read_text().split()] if pid_file.is_file() else []
    for pid in pids:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)


def _pids(pid_file: Path) -> list[int]:
    return [int(p) for p in pid_file.read_text().split()]


@pytest.mark.slow
@pytest.mark.parametrize("timeout", [None, 1.5])
def test_children_in_new_sessions_or_groups_end_with_their_worker(synthetic_dir, tmp_path, monkeypatch, timeout,
                                                                  left_running):
    """Children a plug-in starts with start_new_session=True or in a process group of their own, and a grandchild
    a daemonizing child orphaned in a session of its own, end when the worker ends (its jobs done) or is killed
    (the job, sleeping after starting them, timed out)."""
    monkeypatch.setenv("TRAJ_TEST_LEAVER_SLEEP", "0" if timeout is None else "60")
    res = run_compare(_config(synthetic_dir, ["session-leaver"]), out=tmp_path / "lb.csv",
                      run=RunOptions(progress=False, n_jobs=1, timeout=timeout))
    pids = _pids(left_running)
    assert len(pids) == 3
    rec = res.summary.records[0]
    assert (rec.status, rec.error) == (("ok", "") if timeout is None else ("failed", "timed out after 1.5 s (killed)"))
    assert _gone_within(pids, 10), [p for p in pids if alive(p)]


@pytest.mark.slow
def test_a_child_left_in_a_group_of_its_own_by_a_worker_that_died_at_once_is_ended(synthetic_dir, tmp_path,
                                                                                    left_running):
    """Never recorded (the worker ended right after starting it) and handed to init, the child is still in the
    worker's session, and is killed with it."""
    res = run_compare(_config(synthetic_dir, ["group-leaving-exiter"]), out=tmp_path / "lb.csv",
                      run=RunOptions(progress=False, n_jobs=1))
    assert res.summary.records[0].error.startswith("worker process exited with code 1")
    pids = _pids(left_running)
    assert len(pids) == 1 and _gone_within(pids, 10), pids


@pytest.mark.slow
def test_children_in_new_sessions_end_with_their_inline_group(synthetic_dir, tmp_path, monkeypatch, left_running):
    """Under the inline backend the processes a group of jobs started are killed when it ends; older ones stay."""
    monkeypatch.setenv("TRAJ_TEST_LEAVER_SLEEP", "0.5")  # so that they are also recorded while the job runs
    older = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], start_new_session=True)
    try:
        run_compare(_config(synthetic_dir, ["session-leaver"]), out=tmp_path / "lb.csv", run=INLINE)
        pids = _pids(left_running)
        assert len(pids) == 3
        assert _gone_within(pids, 10), [p for p in pids if alive(p)]
        assert alive(older.pid)
    finally:
        older.kill()
        older.wait()


def test_a_recorded_process_id_taken_by_another_process_is_not_killed():
    """A process is killed only when it still runs with the start time recorded: a reused id is left alone."""
    from toolkit.runs.processes import ProcessTree

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], start_new_session=True)
    try:
        tree = ProcessTree(os.getpid())
        deadline = time.monotonic() + 10
        while child.pid not in tree.seen and time.monotonic() < deadline:  # a loaded machine may list it late
            tree.poll()
        assert child.pid in tree.seen
        tree.root = -1  # nothing living under it: only the record counts
        # only the child's record: other processes of this test session (pools, clusters) are not this test's
        tree.seen = {child.pid: "another start time"}
        assert tree.kill() == 0 and child.poll() is None
        tree.seen[child.pid] = _start_time(child.pid)
        assert tree.kill() == 1 and child.wait(timeout=10) == -signal.SIGKILL
    finally:
        child.kill()
        child.wait()


def _start_time(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().rsplit(")", 1)[1].split()[19]


# ------------------------------------------------------------------ a worker that ends itself
@pytest.mark.slow
@pytest.mark.parametrize("code", [3, 0])
def test_a_worker_ended_by_os_exit_is_reported_with_its_own_cause(synthetic_dir, tmp_path, monkeypatch, code):
    """os._exit() in a plug-in after another job of the same worker logged its end: the reason is the exit, never
    the other job's log line (nor one of an earlier run of the same log)."""
    monkeypatch.setenv("TRAJ_TEST_EXIT_CODE", str(code))
    run_compare(_config(synthetic_dir, ["cv", "hard-exiter"]), out=tmp_path / "lb.csv",
                run=RunOptions(progress=False, n_jobs=1))
    assert _errors(tmp_path / "lb.csv") == {
        "cv": "ok", "hard-exiter": f"failed: worker process exited with code {code} during this job, leaving nothing "
                                   f"in its log (the predictor's code ended the process, e.g. with os._exit({code}), "
                                   "or crashed in native code)"}


def test_a_dead_workers_reason_comes_from_its_own_job_lines(tmp_path):
    from toolkit.runs.local import _reason_from_log

    log = tmp_path / "w.log"
    log.write_text("old run: ValueError: not this one\n")
    offset = log.stat().st_size
    with log.open("a") as fh:
        fh.write("x INFO __main__: job a: started\nx WARNING a: an error of job a\nx INFO __main__: job a: ok \n"
                 "x INFO __main__: job b: started\n")
    assert _reason_from_log(log, offset, "b") == ""
    assert _reason_from_log(log, offset, "a") == "x WARNING a: an error of job a"  # its own lines only
    with log.open("a") as fh:
        fh.write("Traceback ...\nRuntimeError: b broke\n")
    assert _reason_from_log(log, offset, "b") == "RuntimeError: b broke"
    assert _reason_from_log(log, offset, None) == "RuntimeError: b broke"
    assert "not this one" not in _reason_from_log(log, offset, "zzz")
    # an earlier job's end, logged while this one ran (its record is kept beside the next job), is not this job's
    log.write_text("x INFO __main__: job c: started\nx INFO __main__: job b: ok \n"
                   "x INFO __main__: job b: failed predictor raised ValueError: no\n")
    assert _reason_from_log(log, 0, "c") == ""
    log.write_text("x INFO __main__: job c: started\nx INFO __main__: job b: ok \nx WARNING c: its own error\n")
    assert _reason_from_log(log, 0, "c") == "x WARNING c: its own error"
