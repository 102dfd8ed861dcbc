"""Executing jobs in the current process: split, predictor, evaluation, record."""

from __future__ import annotations

import math
import os
import socket
import time
from collections.abc import Callable
from functools import partial
from typing import Any

from toolkit.data.neighbours import DEFAULT_MAX_NEIGHBOURS
from toolkit.data.protocols import Split, make_split
from toolkit.errors import ToolkitError
from toolkit.evaluation.evaluate import evaluate
from toolkit.evaluation.predictions import predictor_from_overrides
from toolkit.predictors.registry import create_predictor, load_plugin
from toolkit.progress import Phase, phase_reporter, report_phase
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.records import JobRecord, failed_record, job_record

__all__ = ["execute_job", "execute_jobs", "job_split", "split_key"]

#: Environment variable with torch's thread count for the jobs of this process (set by the local backend).
THREADS_VARIABLE = "TRAJ_TORCH_THREADS"


def _set_threads() -> None:
    threads = os.environ.get(THREADS_VARIABLE)
    if threads:
        try:
            import torch  # optional here: only predictors that use it need it
        except ImportError:
            return
        torch.set_num_threads(max(1, int(threads)))


def split_key(spec: JobSpec) -> tuple:
    """What a job's split depends on: jobs with equal keys share one :func:`job_split`."""
    return (spec.dataset, spec.protocol, spec.obs_len, spec.pred_len, spec.stride, spec.seed, spec.dt, spec.fps,
            spec.fold)


def job_split(spec: JobSpec) -> Split:
    """The split a job runs on: its dataset under its protocol, every window with its neighbours.

    Train, validation and test windows carry up to
    :data:`~toolkit.data.neighbours.DEFAULT_MAX_NEIGHBOURS` neighbours
    (:mod:`toolkit.data.neighbours`), so that interaction-aware predictors
    see the other pedestrians (observed steps only, through
    :meth:`~toolkit.windows.Windows.observed`) and the scene metrics apply.
    """
    return make_split(
        spec.source if spec.source is not None else spec.dataset, spec.protocol,
        data_dir=spec.data_dir or None, obs_len=spec.obs_len, pred_len=spec.pred_len, stride=spec.stride,
        seed=spec.seed, dt=spec.dt, fps=spec.fps, fold=spec.fold, neighbours=True,
        max_neighbours=DEFAULT_MAX_NEIGHBOURS,
    )


def execute_job(spec: JobSpec, splits: dict[tuple, Split] | None = None,
                on_ready: Callable[[str], None] | None = None,
                on_phase: Callable[[str, Phase], None] | None = None, *, worker: str = "",
                process_start: float = 0.0) -> JobRecord:
    """Run one job in this process and return its record.

    A predictor's failure becomes a failed record; a failure to set up the
    job (unknown names, missing data, a broken plug-in) too.

    Parameters
    ----------
    spec : JobSpec
    splits : dict, optional
        Splits already made by earlier jobs of this process (filled in), so
        that jobs on the same data read it once.
    on_ready : callable, optional
        Called with the job's key once it is set up (plug-ins imported, data
        read, predictor made), just before the predictor is fitted: the
        moment the job's own clock starts.
    on_phase : callable, optional
        Called with the job's key and each :class:`~toolkit.progress.Phase`
        the job reports (``loading``, then the evaluator's and the
        predictor's own, see :func:`toolkit.progress.report_phase`).
    worker : str
        Label of the worker slot or process, kept in the record's timings
        (:data:`toolkit.runs.records.TIMING_KEYS`); default ``<host>:<pid>``.
    process_start : float
        Seconds the worker process took from its launch to this job (its first).
    """
    key = job_key(spec)
    with phase_reporter(partial(on_phase, key) if on_phase is not None else None):
        return _execute(spec, key, {} if splits is None else splits, on_ready, worker, process_start)


def _execute(spec: JobSpec, key: str, splits: dict[tuple, Split], on_ready: Callable[[str], None] | None,
             worker: str, process_start: float) -> JobRecord:
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    timings: dict[str, Any] = {
        "worker": worker or f"{socket.gethostname()}:{os.getpid()}", "host": socket.gethostname(),
        "pid": os.getpid(), "started": time.time(), "process_start": float(process_start),
    }

    def lap(phase: str, since: float) -> float:
        now = time.perf_counter()
        timings[phase] = now - since
        return now

    try:
        mark = t0
        for p in spec.plugins:
            load_plugin(p)
        mark = lap("plugins", mark)
        skey = split_key(spec)
        if skey not in splits:
            report_phase("loading")
            splits[skey] = job_split(spec)
        mark = lap("data", mark)
        predictor = predictor_from_overrides(spec.predictor, spec.overrides) or create_predictor(
            spec.predictor, quick=spec.quick, overrides=spec.overrides)
        mark = lap("create", mark)
        if on_ready is not None:
            on_ready(key)
        result = evaluate(predictor, splits[skey], seed=spec.seed, keep_forecast=True)
        lap("score", mark)
    except ToolkitError as exc:
        return failed_record(spec, str(exc), seconds=time.perf_counter() - t0)
    for phase in ("fit_seconds", "predict_seconds"):  # the evaluation's own clocks; the rest is scoring
        value = getattr(result, phase)
        if not math.isnan(value):
            timings["score"] -= value
    timings["cpu"] = time.process_time() - cpu0
    timings["fit_cpu"], timings["predict_cpu"] = result.fit_cpu_seconds, result.predict_cpu_seconds
    return job_record(spec, result, splits[skey].test, seconds=time.perf_counter() - t0, timings=timings)


def execute_jobs(
    specs: list[JobSpec],
    on_record: Callable[[JobRecord], None],
    on_start: Callable[[str], None] | None = None,
    on_ready: Callable[[str], None] | None = None,
    on_phase: Callable[[str, Phase], None] | None = None,
    *,
    worker: str = "",
    launched: float | None = None,
) -> None:
    """Run jobs in this process, one after the other.

    ``on_start(key)`` is called before each job is set up, ``on_ready(key)``
    once it is set up, ``on_phase(key, phase)`` for each phase it reports
    (see :func:`execute_job`), ``on_record(record)`` after it. Jobs on the
    same data share its split. ``worker`` labels the records' timings;
    ``launched`` (Unix time) is when this process was started, so that the
    first job records the process's start-up.
    """
    if specs and os.environ.get(THREADS_VARIABLE):
        _set_threads()
    splits: dict[tuple, Split] = {}
    for i, spec in enumerate(specs):
        if on_start is not None:
            on_start(job_key(spec))
        start = max(0.0, time.time() - launched) if launched is not None and i == 0 else 0.0
        on_record(execute_job(spec, splits, on_ready, on_phase, worker=worker, process_start=start))
