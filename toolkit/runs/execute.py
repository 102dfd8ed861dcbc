"""Executing jobs in the current process: split, predictor, evaluation, record."""

from __future__ import annotations

import os
import time
from functools import partial
from typing import Callable

from toolkit.data.protocols import Split, make_split
from toolkit.errors import ToolkitError
from toolkit.evaluation.evaluate import evaluate
from toolkit.evaluation.predictions import predictor_from_overrides
from toolkit.predictors.registry import create_predictor, load_plugin
from toolkit.progress import Phase, phase_reporter, report_phase
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.records import JobRecord, failed_record, job_record

__all__ = ["execute_job", "execute_jobs"]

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


def _split_key(spec: JobSpec) -> tuple:
    return (spec.dataset, spec.protocol, spec.obs_len, spec.pred_len, spec.stride, spec.seed, spec.dt, spec.fps,
            spec.fold)


def execute_job(spec: JobSpec, splits: dict[tuple, Split] | None = None,
                on_ready: Callable[[str], None] | None = None,
                on_phase: Callable[[str, Phase], None] | None = None) -> JobRecord:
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
    """
    key = job_key(spec)
    with phase_reporter(partial(on_phase, key) if on_phase is not None else None):
        return _execute(spec, key, {} if splits is None else splits, on_ready)


def _execute(spec: JobSpec, key: str, splits: dict[tuple, Split], on_ready: Callable[[str], None] | None
             ) -> JobRecord:
    t0 = time.perf_counter()
    try:
        for p in spec.plugins:
            load_plugin(p, check_builtins=False)
        skey = _split_key(spec)
        if skey not in splits:
            report_phase("loading")
            splits[skey] = make_split(
                spec.source if spec.source is not None else spec.dataset, spec.protocol,
                data_dir=spec.data_dir or None, obs_len=spec.obs_len, pred_len=spec.pred_len, stride=spec.stride,
                seed=spec.seed, dt=spec.dt, fps=spec.fps, fold=spec.fold,
            )
        predictor = predictor_from_overrides(spec.predictor, spec.overrides) or create_predictor(
            spec.predictor, quick=spec.quick, overrides=spec.overrides)
        if on_ready is not None:
            on_ready(key)
        result = evaluate(predictor, splits[skey], seed=spec.seed, keep_forecast=True)
    except ToolkitError as exc:
        return failed_record(spec, str(exc), seconds=time.perf_counter() - t0)
    return job_record(spec, result, splits[skey].test, seconds=time.perf_counter() - t0)


def execute_jobs(
    specs: list[JobSpec],
    on_record: Callable[[JobRecord], None],
    on_start: Callable[[str], None] | None = None,
    on_ready: Callable[[str], None] | None = None,
    on_phase: Callable[[str, Phase], None] | None = None,
) -> None:
    """Run jobs in this process, one after the other.

    ``on_start(key)`` is called before each job is set up, ``on_ready(key)``
    once it is set up, ``on_phase(key, phase)`` for each phase it reports
    (see :func:`execute_job`), ``on_record(record)`` after it. Jobs on the
    same data share its split.
    """
    if specs and os.environ.get(THREADS_VARIABLE):
        _set_threads()
    splits: dict[tuple, Split] = {}
    for spec in specs:
        if on_start is not None:
            on_start(job_key(spec))
        on_record(execute_job(spec, splits, on_ready, on_phase))
