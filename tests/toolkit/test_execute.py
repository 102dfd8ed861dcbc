"""The runner runs any job executor it is handed by name, and knows nothing of scoring."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.data.synthetic import write_synthetic_data
from toolkit.errors import ConfigError
from toolkit.experiments.compare import CompareConfig, build_jobs
from toolkit.results.layout import RunDirectory
from toolkit.results.result import JobResult, job_timings
from toolkit.runs.execute import JobContext, resolve_executor
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.runner import RunOptions, run_jobs
from toolkit.scoring.job import EXECUTOR, execute_job

#: This module's executor, by the dotted name workers import it by.
CONSTANT = f"{__name__}:constant_executor"


def constant_executor(spec: JobSpec, context: JobContext) -> JobResult:
    """A job executor without any scoring: three windows of two pedestrians, ADE the length of the predictor's name."""
    context.cache["calls"] = context.cache.get("calls", 0) + 1
    if context.on_ready is not None:
        context.on_ready(job_key(spec))
    return JobResult(job_key(spec), spec.to_dict(), "ok", arrays={
        "agent": np.array(["a", "a", "b"]), "w_ade": np.full(3, float(len(spec.predictor)))},
        facts={"n_windows": 3, "fit_info": {"calls": context.cache["calls"]}, "timings": {"worker": context.worker}},
        metric_arrays={"ade": "w_ade"})


def test_executors_are_resolved_by_dotted_name_and_bad_names_fail_in_one_line() -> None:
    assert resolve_executor(EXECUTOR) is execute_job
    for bad, why in (("toolkit.scoring.job", "form"), ("toolkit.nowhere:f", "cannot be imported"),
                     ("toolkit.scoring.job:nothing", "cannot be imported"), ("toolkit.scoring.job:EXECUTOR",
                                                                              "not callable")):
        with pytest.raises(ConfigError, match=why) as info:
            resolve_executor(bad)
        assert bad in str(info.value) and "\n" not in str(info.value)


@pytest.fixture(scope="module")
def specs(tmp_path_factory) -> list[JobSpec]:
    data = write_synthetic_data(tmp_path_factory.mktemp("data"), n_agents=12, n_steps=60, seed=3)
    return build_jobs(CompareConfig(datasets=["eth"], predictors=["cv", "kalman-cv"], data_dir=data))


def test_the_inline_runner_runs_a_named_executor_and_stores_its_results(specs, tmp_path: Path) -> None:
    paths = RunDirectory(tmp_path / "lb.csv")
    with pytest.raises(ConfigError, match="job executor"):
        run_jobs(specs, paths, RunOptions(backend="inline", progress=False), executor="nowhere")
    summary = run_jobs(specs, paths, RunOptions(backend="inline", progress=False), executor=CONSTANT)
    assert summary.computed == 2 and summary.failed == 0
    assert [r.values["ade"][0] for r in summary.records] == [2.0, 9.0]
    # the jobs of one process share the executor's cache; the runner labels the worker
    assert [r.fact("fit_info")["calls"] for r in summary.records] == [1, 2]
    assert {job_timings(r)["worker"] for r in summary.records} == {"inline"}
    again = run_jobs(specs, paths, RunOptions(backend="inline", progress=False), executor=CONSTANT)
    assert again.skipped == 2 and again.computed == 0


@pytest.mark.slow
def test_worker_processes_import_the_executor_by_its_name(specs, tmp_path: Path) -> None:
    summary = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=1, progress=False),
                       executor=CONSTANT)
    assert summary.failed == 0 and [r.values["ade"][0] for r in summary.records] == [2.0, 9.0]
    assert {job_timings(r)["worker"] for r in summary.records} == {"local-0"}


THREADS = f"{__name__}:threads_executor"


def threads_executor(spec: JobSpec, context: JobContext) -> JobResult:
    """A job executor that reports the torch and BLAS thread settings its worker was started with."""
    import os

    import torch

    seen = {"torch": torch.get_num_threads(), "omp": os.environ.get("OMP_NUM_THREADS"),
            "mkl": os.environ.get("MKL_NUM_THREADS")}
    return JobResult(job_key(spec), spec.to_dict(), "ok", arrays={
        "agent": np.array(["a"]), "w_ade": np.zeros(1)}, facts={"n_windows": 1, "fit_info": seen},
        metric_arrays={"ade": "w_ade"})


@pytest.mark.slow
@pytest.mark.parametrize("threads", [1, 3])
def test_a_run_gives_every_local_worker_the_thread_count_it_is_asked(specs, tmp_path: Path, threads) -> None:
    summary = run_jobs(specs, RunDirectory(tmp_path / "lb.csv"), RunOptions(n_jobs=2, progress=False, threads=threads),
                       executor=THREADS)
    assert summary.failed == 0
    assert [r.fact("fit_info") for r in summary.records] == [
        {"torch": threads, "omp": str(threads), "mkl": str(threads)}] * 2


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_a_bad_thread_count_is_one_line(bad) -> None:
    with pytest.raises(ConfigError, match="threads per worker") as info:
        RunOptions(threads=bad).check()
    assert "\n" not in str(info.value)
