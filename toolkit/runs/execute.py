"""Executing jobs in the current process, by a job executor the runner is handed.

The runner knows job specifications and results only: what one job does (make
its split and predictor, evaluate, score) is the executor's, a function
``execute(spec, context) -> JobResult`` named by its dotted name
``"package.module:function"`` (worker processes import it by that name).
The toolkit's own is :func:`toolkit.scoring.job.execute_job`
(:data:`toolkit.scoring.job.EXECUTOR`).
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Protocol

from toolkit.errors import ConfigError
from toolkit.interrupts import ESCAPES, escape_reason, interrupted_by_user, watch_user_interrupts
from toolkit.plugin_code import ran_code
from toolkit.progress import Phase, phase_reporter
from toolkit.results.result import JobResult, failed_record
from toolkit.runs.jobs import JobSpec, job_key

__all__ = ["JobContext", "JobExecutor", "KeptValues", "execute_jobs", "resolve_executor", "THREADS_VARIABLE"]

#: Environment variable with torch's thread count for the jobs of this process (set by the local backend).
THREADS_VARIABLE = "TRAJ_TORCH_THREADS"


@dataclass
class JobContext:
    """What a job executor is told about the process it runs in.

    Attributes
    ----------
    cache : dict
        Kept across the jobs of this process, for the executor's own use
        (e.g. splits that later jobs on the same data share).
    on_ready : callable, optional
        To call with the job's key once it is set up, just before the work
        whose clock the job reports (its predictor's fit).
    worker : str
        Label of the worker slot or process (``""``: the executor's default).
    process_start : float
        Seconds the worker process took from its launch to this job (its first; else 0).
    """

    cache: dict[Any, Any] = field(default_factory=dict)
    on_ready: Callable[[str], None] | None = None
    worker: str = ""
    process_start: float = 0.0


class KeptValues(OrderedDict):
    """A :attr:`JobContext.cache` kept across groups of jobs: the ``size`` values used last (older ones dropped).

    A worker that runs group after group keeps its splits in one, so that a
    grid of many predictors on a few scenes reads each scene once, without
    holding every split it ever read.
    """

    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = max(1, int(size))

    def __getitem__(self, key: Any) -> Any:
        value = super().__getitem__(key)
        self.move_to_end(key)
        return value

    def __setitem__(self, key: Any, value: Any) -> None:
        super().__setitem__(key, value)
        self.move_to_end(key)
        while len(self) > self.size:
            self.popitem(last=False)


class JobExecutor(Protocol):
    """Runs one job in this process and returns its result (a failed one when the job fails)."""

    def __call__(self, spec: JobSpec, context: JobContext) -> JobResult: ...


def resolve_executor(name: str) -> JobExecutor:
    """The executor of the dotted name ``"package.module:function"``.

    Raises
    ------
    ConfigError
        When ``name`` is malformed or names nothing callable.
    """
    module_name, _, attr = str(name).partition(":")
    if not module_name or not attr:
        raise ConfigError(f"job executor {name!r} is not of the form 'package.module:function'")
    try:
        fn = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"job executor {name!r} cannot be imported: {exc}") from None
    if not callable(fn):
        raise ConfigError(f"job executor {name!r} is not callable")
    return fn


def _set_threads() -> None:
    threads = os.environ.get(THREADS_VARIABLE)
    if threads:
        try:
            import torch  # optional here: only predictors that use it need it
        except ImportError:
            return
        torch.set_num_threads(max(1, int(threads)))


def execute_jobs(
    specs: list[JobSpec],
    executor: str,
    on_record: Callable[[JobResult], None],
    on_start: Callable[[str], None] | None = None,
    on_ready: Callable[[str], None] | None = None,
    on_phase: Callable[[str, Phase], None] | None = None,
    *,
    worker: str = "",
    launched: float | None = None,
    cache: dict[Any, Any] | None = None,
) -> None:
    """Run jobs in this process, one after the other, by the executor named ``executor``.

    ``on_start(key)`` is called before each job is set up, ``on_ready(key)``
    once it is set up, ``on_phase(key, phase)`` for each phase it reports
    (:func:`toolkit.progress.report_phase`), ``on_record(result)`` after it.
    The jobs share one :attr:`JobContext.cache`. ``worker`` labels the
    results' timings; ``launched`` (Unix time) is when this process was
    started, so that the first job records the process's start-up.
    ``cache`` is the :attr:`JobContext.cache` the jobs share (a new one when
    not given; a worker that runs group after group gives its own,
    :class:`KeptValues`).

    A job whose code calls ``sys.exit()`` or raises ``KeyboardInterrupt``
    itself fails alone, with a reason naming its predictor; the user's
    Ctrl-C (SIGINT) stops the loop (:mod:`toolkit.interrupts`).
    A successful job with plug-ins keeps in ``facts["plugin_code"]`` the
    digests of the local code it ran (:func:`toolkit.plugin_code.ran_code`).
    """
    execute = resolve_executor(executor)
    if specs and os.environ.get(THREADS_VARIABLE):
        _set_threads()
    cache = {} if cache is None else cache
    for i, spec in enumerate(specs):
        key = job_key(spec)
        if on_start is not None:
            on_start(key)
        start = max(0.0, time.time() - launched) if launched is not None and i == 0 else 0.0
        context = JobContext(cache, on_ready, worker, start)
        t0 = time.perf_counter()
        before = set(sys.modules)
        with phase_reporter(partial(on_phase, key) if on_phase is not None else None), watch_user_interrupts():
            try:
                result = execute(spec, context)
            except ESCAPES as exc:  # the executor's (or a predictor's) sys.exit(): this job fails, the rest run
                if interrupted_by_user(exc):
                    raise
                result = failed_record(spec, f"job of predictor {spec.predictor!r} {escape_reason(exc)}",
                                       seconds=time.perf_counter() - t0)
        if spec.plugins and result.status == "ok":  # what it ran, for runs that take it from the store
            result.facts["plugin_code"] = ran_code(spec.plugins, spec.plugin_code, set(sys.modules) - before)
        on_record(result)
