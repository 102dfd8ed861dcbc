"""The job runner: a grid of (dataset, protocol, predictor, configuration, seed) jobs.

Every job has a stable key (a hash of its full configuration, the toolkit
version and a fingerprint of the data files). Its record enters the results
store (:mod:`toolkit.results.store`) the moment it finishes; re-running the same grid
skips the jobs already stored, so a run killed at any moment and started
again ends with the same leaderboard.

Backends
--------
``local`` (default)
    ``n_jobs`` jobs at a time in worker processes started by a joblib thread
    pool: a worker per slot runs group after group of jobs without plug-ins
    (its imports and the splits it read kept), a group that loads plug-ins
    gets a fresh process of its own, and so does every group after a worker
    died or was killed (:class:`~toolkit.runs.local.WorkerSlot`). A job that
    raises, hangs past ``timeout`` seconds, is killed (out of memory, a signal) or returns an invalid forecast fails
    alone, with a one-line reason; torch's thread count in each process is
    ``cores // n_jobs`` so that workers do not oversubscribe the cores.
``dask``
    The same jobs on an existing ``dask.distributed`` cluster (``scheduler``
    address); results come back to this process, which writes the store. A
    job that kills its worker is retried once elsewhere, then fails alone.
``inline``
    In this process, one after the other (no isolation; for debugging);
    the processes a group of jobs started are killed when it ends.

Predictors that share a trained model (e.g. ``lstm`` and ``lstm-mc``) run
in one process, one after the other, so that the model is trained once.

Pending groups of jobs start longest first, by an estimated cost
(:mod:`toolkit.runs.schedule`), on every backend, so that the workers
finish together; the order never changes a result.

Progress
--------
Every backend feeds one :class:`~toolkit.runs.display.RunProgress` (jobs
done, running, failed, queued, and each running job's phase), shown by
:class:`~toolkit.runs.display.ProgressDisplay` and returned in the summary.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from joblib import Parallel, delayed

from toolkit.choices import BACKENDS
from toolkit.errors import ConfigError, did_you_mean
from toolkit.plugin_code import changed_code
from toolkit.results.result import JobResult, job_plugin_code
from toolkit.results.store import ResultStore
from toolkit.runs.dask import check_scheduler_address, run_dask
from toolkit.runs.display import DISPLAY_MODES, JobEvent, ProgressDisplay, RunProgress, job_label
from toolkit.runs.execute import execute_jobs, resolve_executor
from toolkit.runs.handoff import HandOff
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.local import WorkerSlot, run_group_subprocess
from toolkit.runs.processes import ending_new_descendants
from toolkit.runs.schedule import WorkerUse, longest_first, worker_use

__all__ = ["run_jobs", "RunOptions", "RunPaths", "RunSummary", "BACKENDS"]


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunOptions:
    """How a grid of jobs runs (not what it computes: job keys never depend on these).

    Parameters
    ----------
    n_jobs : int, optional
        Parallel jobs (``local``); default: the number of cores.
    backend : str
        ``local``, ``dask`` or ``inline``.
    scheduler : str, optional
        Address of the Dask scheduler (``dask``).
    timeout : float, optional
        Seconds a job may take (``local``: its process is killed; ``dask``:
        the job fails and its worker is restarted).
    fresh : bool
        Ignore (and overwrite) stored records.
    progress : bool
        Show the progress display.
    display : str
        How: ``auto`` (live on a terminal, else a line per ended job),
        ``live``, ``lines`` or ``off`` (see :class:`~toolkit.runs.display.ProgressDisplay`).
    on_record : callable, optional
        Called with each record as it arrives (stored or newly computed).
    threads : int, optional
        Torch and BLAS threads of each ``local`` worker; default: the cores
        shared among the workers running at once. The count can change the
        last digits of a result (a different blocking of the same sums), so
        a run that must reproduce another exactly gives that run's count.
    """

    n_jobs: int | None = None
    backend: str = "local"
    scheduler: str | None = None
    timeout: float | None = None
    fresh: bool = False
    progress: bool = True
    on_record: Callable[[JobResult], None] | None = None
    display: str = "auto"
    threads: int | None = None

    def check(self) -> None:
        """Raise ``ConfigError`` naming the option at fault (as the command line spells it)."""
        if self.timeout is not None and not (math.isfinite(self.timeout) and self.timeout > 0):
            # NaN too: it would never fire; no timeout is None
            raise ConfigError(f"--job-timeout must be a positive finite number of seconds, got {self.timeout:g}")
        if self.n_jobs is not None and self.n_jobs < 1:
            raise ConfigError(f"--jobs must be >= 1, got {self.n_jobs}")
        if self.threads is not None and (isinstance(self.threads, bool) or int(self.threads) != self.threads
                                         or self.threads < 1):
            raise ConfigError(f"threads per worker must be an integer >= 1, got {self.threads!r}")
        if self.display not in DISPLAY_MODES:
            raise ConfigError(f"unknown progress display {self.display!r}{did_you_mean(self.display, DISPLAY_MODES)}; "
                              f"known: {', '.join(DISPLAY_MODES)}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"unknown --backend {self.backend!r}{did_you_mean(self.backend, BACKENDS)}; "
                              f"known: {', '.join(BACKENDS)}")
        if self.backend == "dask":
            check_scheduler_address(self.scheduler)
        elif self.scheduler:
            raise ConfigError(f"--scheduler is only used with --backend dask (got --backend {self.backend})")


class RunPaths(Protocol):
    """Where a run keeps its files (:class:`toolkit.results.layout.RunDirectory` is one)."""

    @property
    def store(self) -> Path:
        """The results store's directory."""

    @property
    def logs(self) -> Path:
        """Per-job logs of the local backend."""

    @property
    def failed(self) -> Path:
        """Records of failed jobs and the progress files of the local backend's workers."""


@dataclass
class RunSummary:
    """What a run did: records of every job of the grid, counts, and the progress the run saw.

    ``started`` and ``ended`` are the Unix times of the run; ``workers`` the
    labels of the worker slots it used (``local-0``, ...; Dask workers'
    addresses; ``inline``). ``stale_code`` names, for each job taken from
    the results store whose plug-in code has changed since it ran (code its
    key does not cover: a module imported by a computed name while it ran),
    the files that changed.
    """

    records: list[JobResult]
    computed: int
    skipped: int
    failed: int
    seconds: float
    progress: RunProgress | None = None
    started: float = float("nan")
    ended: float = float("nan")
    workers: tuple[str, ...] = ()
    stale_code: dict[str, list[str]] = field(default_factory=dict)

    def describe(self) -> str:
        """Jobs computed, taken from the store, failed, and the wall time; then a line on stale plug-in code."""
        line = (f"{self.computed} job(s) computed, {self.skipped} taken from the results store, {self.failed} failed "
                f"in {self.seconds:.1f} s")
        if not self.stale_code:
            return line
        files = sorted({Path(f).name for fs in self.stale_code.values() for f in fs})
        jobs = sorted(self.stale_code)
        return (f"{line}\nnote: {len(jobs)} row(s) taken from the results store ran plug-in code that has changed "
                f"since ({', '.join(files)}; {', '.join(jobs[:3])}{', ...' if len(jobs) > 3 else ''}): "
                f"--fresh recomputes them")

    def worker_use(self) -> list[WorkerUse]:
        """Busy time and idle share of each worker over this run (:func:`toolkit.runs.schedule.worker_use`)."""
        return worker_use(self.records, self.started, self.ended, self.workers)


def _groups(specs: list[JobSpec]) -> list[list[JobSpec]]:
    out: dict[tuple, list[JobSpec]] = {}
    for i, s in enumerate(specs):
        g = ((s.group, s.dataset, s.protocol, s.seed, json.dumps(s.tag, sort_keys=True, default=str))
             if s.group else (i,))
        out.setdefault(g, []).append(s)
    return list(out.values())


def _safely(feed: Callable[..., None]) -> Callable[..., None]:
    """``feed`` whose errors are logged, never raised: progress never fails a job."""
    def call(*args: Any) -> None:
        try:
            feed(*args)
        except Exception as exc:  # noqa: BLE001
            log.debug("progress not recorded: %s: %s", type(exc).__name__, exc)
    return call


def run_jobs(specs: Iterable[JobSpec], paths: RunPaths, options: RunOptions | None = None, *,
             executor: str) -> RunSummary:
    """Run a grid of jobs, skipping those already in the store.

    Parameters
    ----------
    specs : iterable of JobSpec
    paths : RunPaths
        The store, logs and failed-jobs directories.
    options : RunOptions, optional
    executor : str
        Dotted name ``"package.module:function"`` of the function that runs
        one job (:class:`~toolkit.runs.execute.JobExecutor`); the toolkit's
        is :data:`toolkit.scoring.job.EXECUTOR`. Worker processes import it
        by that name.

    Returns
    -------
    RunSummary
        Results in the order of ``specs``.
    """
    options = options or RunOptions()
    options.check()
    resolve_executor(executor)  # a bad name fails here, before any worker starts
    specs = list({job_key(s): s for s in specs}.values())  # a job listed twice runs once
    store = ResultStore(paths.store)
    cores = os.cpu_count() or 1
    n_jobs = max(1, int(options.n_jobs or cores))
    fresh, on_record = options.fresh, options.on_record
    t_start, started = time.perf_counter(), time.time()
    by_key: dict[str, JobResult] = {}
    todo: list[JobSpec] = []
    for s in specs:
        k = job_key(s)
        rec = None if fresh else store.get(k, s.to_dict())
        if rec is not None:
            by_key[k] = rec
        else:
            if fresh:
                store.delete(k)  # an old record must never stand in for a job that now fails
            todo.append(s)
    skipped = len(by_key)
    stale_code = {}
    for s in specs:  # code the keys do not cover, changed since the stored rows ran
        rec = by_key.get(job_key(s))
        changed = changed_code(job_plugin_code(rec)) if rec is not None and s.plugins else []
        if changed:
            stale_code[job_label(s)] = changed  # control characters already escaped
            log.info("job %s was taken from the results store, but plug-in code it ran has changed since: %s",
                     rec.key, ", ".join(changed))
    if on_record:
        for rec in by_key.values():
            on_record(rec)
    groups = longest_first(_groups(todo))
    lock = threading.Lock()
    workers: tuple[str, ...] = ()
    progress = RunProgress()
    for s in specs:
        k = job_key(s)
        progress.add(k, job_label(s), stored=k in by_key)
    apply, ended = _safely(progress.apply), _safely(_record_ended(progress))

    def arrived(recs: list[JobResult]) -> None:
        with lock:
            for rec in recs:
                by_key[rec.key] = rec
                ended(rec)
                if on_record:
                    on_record(rec)

    with ProgressDisplay(progress, options.display if options.progress else "off"):
        if options.backend == "inline":
            for group in groups:
                recs: list[JobResult] = []

                def keep(rec: JobResult, recs: list[JobResult] = recs) -> None:
                    if rec.status == "ok":
                        store.put(rec)
                    ended(rec)
                    recs.append(rec)

                with ending_new_descendants():  # processes the group's plug-ins started end with it
                    execute_jobs(group, executor, keep, on_start=_safely(progress.started),
                                 on_phase=progress.phase, worker="inline")
                arrived(recs)
            workers = ("inline",) if groups else ()
        elif options.backend == "local":
            parallel = min(n_jobs, max(1, len(groups)))
            threads = int(options.threads) if options.threads is not None else max(1, cores // parallel)
            slots: queue.SimpleQueue[str] = queue.SimpleQueue()
            workers = tuple(f"local-{i}" for i in range(parallel)) if groups else ()
            for label in workers:
                slots.put(label)
            kept = {label: WorkerSlot() for label in workers}  # a worker per slot, kept between groups
            # what this process does with a group's records (progress, on_record: the early tables) runs in a
            # thread of its own, so that the slot's next group starts the moment the records are read
            arrivals = HandOff(arrived, name="run-records")

            def task(group: list[JobSpec]) -> None:
                slot = slots.get()  # at most `parallel` tasks run at once, so a slot is always free
                try:
                    recs = run_group_subprocess(group, store, paths.logs, paths.failed, options.timeout, threads,
                                                on_event=apply, worker=slot, executor=executor, slot=kept[slot])
                finally:
                    slots.put(slot)
                arrivals.put(recs)

            # leaving the block waits for every record to be handed on (then raises on_record's first error)
            with arrivals:
                try:
                    if groups:
                        # one group per dispatch, in the order given (longest first)
                        Parallel(n_jobs=parallel, backend="threading", batch_size=1)(delayed(task)(g) for g in groups)
                finally:
                    for worker_slot in kept.values():
                        worker_slot.close()
        else:
            workers = run_dask(groups, store, options.scheduler, options.timeout, arrived, on_event=apply,
                               executor=executor)
    records = [by_key[job_key(s)] for s in specs]
    failed = sum(r.status != "ok" for r in records)
    return RunSummary(records, len(todo), skipped, failed, time.perf_counter() - t_start, progress, started,
                      time.time(), workers, stale_code)


def _record_ended(progress: RunProgress) -> Callable[[JobResult], None]:
    """Tell ``progress`` that a record arrived (its status is the job's final word)."""
    def ended(rec: JobResult) -> None:
        progress.apply(JobEvent(0, rec.key, "ended", status=rec.status, error=rec.error))
    return ended
