"""A slot's worker runs group after group of jobs without plug-ins; it is replaced when it dies or is killed."""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import pytest

from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, build_jobs
from toolkit.results.layout import RunDirectory
from toolkit.results.result import JobResult, job_timings
from toolkit.runs.execute import JobContext, KeptValues
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.local import MALLOC_SETTINGS
from toolkit.runs.runner import RunOptions, run_jobs

#: This module's executor, by the dotted name workers import it by.
PID = f"{__name__}:pid_executor"
#: The predictor whose job ends its worker process (os._exit), and the one whose job hangs.
DIES, HANGS = "kalman-imm", "gp-regression"


def pid_executor(spec: JobSpec, context: JobContext) -> JobResult:
    """A job that tells which process ran it, what the process kept from earlier groups and its start-up."""
    if context.on_ready is not None:
        context.on_ready(job_key(spec))
    marks = os.environ.get("TEST_SLOT_DEATHS")
    if marks and spec.predictor in (DIES, HANGS):
        Path(marks, spec.predictor).write_text(repr(time.time()))  # when its worker was lost
        if spec.predictor == DIES:
            os._exit(3)
        time.sleep(60)
    seen = context.cache.get("seen", 0)
    context.cache["seen"] = seen + 1
    facts = {"n_windows": 1, "timings": {"worker": context.worker, "process_start": context.process_start,
                                         "started": time.time()},
             "fit_info": {"pid": os.getpid(), "seen": seen, "malloc": {k: os.environ.get(k) for k in MALLOC_SETTINGS}}}
    return JobResult(job_key(spec), spec.to_dict(), "ok", arrays={"agent": np.array(["a"]), "w_ade": np.zeros(1)},
                     facts=facts, metric_arrays={"ade": "w_ade"})


@pytest.fixture(scope="module")
def specs(tmp_path_factory) -> list[JobSpec]:
    data = write_synthetic_data(tmp_path_factory.mktemp("data"), n_agents=12, n_steps=60, seed=3)
    grid = build_jobs(CompareConfig(datasets=["eth"], data_dir=data,
                                    predictors=["cv", "kalman-cv", DIES, "cv-sampler", HANGS, "kalman-adaptive"]))
    return [dataclasses.replace(s, group="") for s in grid]  # a group each (the classical ones share one)


def _facts(summary) -> list[dict]:
    return [r.fact("fit_info") for r in summary.records]


@pytest.mark.slow
def test_one_worker_runs_every_group_without_plug_ins_and_keeps_what_it_read(specs, tmp_path: Path) -> None:
    summary = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=1, progress=False),
                       executor=PID)
    assert summary.failed == 0 and summary.computed == len(specs) == 6
    facts = _facts(summary)
    assert len({f["pid"] for f in facts}) == 1  # six groups, one process
    assert sorted(f["seen"] for f in facts) == list(range(6))  # its cache outlives each group
    starts = sorted(float(job_timings(r)["process_start"]) for r in summary.records)
    assert starts[0] == 0.0 and starts[-1] > 0.0 and starts[-2] == 0.0  # the start-up is its first job's only
    wanted = {k: os.environ.get(k, v) for k, v in MALLOC_SETTINGS.items()}  # ours, unless the environment's
    assert all(f["malloc"] == wanted for f in facts), (wanted, facts)
    logs = sorted((tmp_path / "lb.runs" / "logs").glob("*.log"))
    assert len(logs) == 6  # a log per group, holding that group's job only
    for log in logs:
        text = log.read_text()
        assert text.count(": started") == 1 and log.stem in text


@pytest.mark.slow
def test_groups_with_plug_ins_get_a_fresh_process_each(specs, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "1048576")  # the user's own setting wins
    plugged = [dataclasses.replace(s, plugins=(str(tmp_path / f"plugin_{i}.py"),)) if i % 2 else s
               for i, s in enumerate(specs)]
    summary = run_jobs(plugged, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=1, progress=False),
                       executor=PID)
    assert summary.failed == 0
    facts = _facts(summary)
    kept = {f["pid"] for s, f in zip(plugged, facts) if not s.plugins}
    fresh = [f["pid"] for s, f in zip(plugged, facts) if s.plugins]
    assert len(kept) == 1 and len(set(fresh)) == 3 and not kept & set(fresh)
    assert all(f["seen"] == 0 for s, f in zip(plugged, facts) if s.plugins)
    wanted = {**{k: os.environ.get(k, v) for k, v in MALLOC_SETTINGS.items()}, "MALLOC_MMAP_THRESHOLD_": "1048576"}
    assert all(f["malloc"] == wanted for f in facts), (wanted, facts)


@pytest.mark.slow
def test_a_worker_that_dies_or_hangs_fails_that_job_alone_and_the_next_group_gets_a_new_one(
        specs, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("TEST_SLOT_DEATHS", str(tmp_path))
    summary = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=1, progress=False, timeout=3),
                       executor=PID)
    by_name = {s.predictor: r for s, r in zip(specs, summary.records)}
    assert by_name[DIES].status == "failed" and "exited with code 3" in by_name[DIES].error
    assert by_name[HANGS].status == "failed" and "timed out after 3 s" in by_name[HANGS].error
    ok = [s.predictor for s in specs if s.predictor not in (DIES, HANGS)]
    assert all(by_name[p].status == "ok" for p in ok) and summary.failed == 2
    # two jobs in a row ran in one worker unless it was lost between them
    lost = [float((tmp_path / p).read_text()) for p in (DIES, HANGS)]
    runs = sorted((float(job_timings(by_name[p])["started"]), by_name[p].fact("fit_info")["pid"]) for p in ok)
    for (t0, pid0), (t1, pid1) in zip(runs, runs[1:]):
        assert (pid0 == pid1) == (not any(t0 < t < t1 for t in lost))
    assert any(runs[0][0] < t < runs[-1][0] for t in lost) and len({pid for _, pid in runs}) >= 2


def test_kept_values_keep_the_last_used_ones() -> None:
    kept = KeptValues(2)
    kept["a"], kept["b"] = 1, 2
    assert kept["a"] == 1  # used: now the newest
    kept["c"] = 3
    assert list(kept) == ["a", "c"] and "b" not in kept
    with pytest.raises(KeyError):
        kept["b"]


@pytest.mark.slow
def test_a_slow_or_failing_on_record_neither_holds_the_next_group_nor_loses_a_record(specs, tmp_path: Path) -> None:
    """The records are handed to on_record in a thread of the runner's own: the slot's next group starts while
    on_record works; its first error is raised once every record has been handed on (and stored)."""
    handed: list[tuple[str, float, float]] = []

    def on_record(rec: JobResult) -> None:
        begun = time.time()
        if not handed:
            time.sleep(2.0)
        handed.append((rec.key, begun, time.time()))
        if len(handed) == 2:
            raise RuntimeError("on_record broke")

    grid = [s for s in specs if s.predictor not in (DIES, HANGS)]
    with pytest.raises(RuntimeError, match="on_record broke"):
        run_jobs(grid, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=1, progress=False, on_record=on_record),
                 executor=PID)
    again = run_jobs(grid, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=1, progress=False), executor=PID)
    assert again.skipped == len(grid)  # every record was stored
    started = sorted((float(job_timings(r)["started"]), r.key) for r in again.records)
    assert [k for k, _, _ in handed] == [k for _, k in started]  # all, in the order the groups ran
    assert started[1][0] < handed[0][2] - 1.0  # the next group ran while on_record slept on the first record


def test_a_workers_records_are_kept_in_order_beside_the_next_job_and_a_failure_is_raised() -> None:
    from toolkit.runs.handoff import HandOff

    def keeper_of(keep) -> HandOff:  # as a worker keeps its group's records
        return HandOff(keep, name="job-records", stop_after_error=True)

    def rec(i: int) -> JobResult:
        return JobResult(f"k{i}", {}, "ok")

    kept: list[str] = []

    def slow_keep(r: JobResult) -> None:
        time.sleep(0.3)
        kept.append(r.key)

    keeper = keeper_of(slow_keep)
    t0 = time.perf_counter()
    for i in range(3):
        keeper.put(rec(i))
    assert time.perf_counter() - t0 < 0.2 and kept == []  # handed over at once, kept in the keeper's thread
    keeper.close()
    assert kept == ["k0", "k1", "k2"]  # all of them, in order, once close returns

    def failing_keep(r: JobResult) -> None:
        if r.key == "k1":
            raise OSError("disk full")
        kept.append(r.key)

    kept.clear()
    keeper = keeper_of(failing_keep)
    keeper.put(rec(0))
    keeper.put(rec(1))
    keeper.put(rec(2))  # after the failure: not kept
    with pytest.raises(OSError, match="disk full"):
        keeper.close()
    assert kept == ["k0"]
    keeper = keeper_of(failing_keep)
    keeper.put(rec(1))
    deadline = time.time() + 5
    while keeper._error is None and time.time() < deadline:
        time.sleep(0.01)
    with pytest.raises(OSError, match="disk full"):
        keeper.put(rec(3))  # the next record's hand-over raises it
    keeper.close(reraise=False)
