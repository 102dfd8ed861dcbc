"""The job runner: a grid of (dataset, protocol, predictor, configuration, seed) jobs.

Every job has a stable key (a hash of its full configuration, the toolkit
version and a fingerprint of the data files). Its record enters the results
store (:mod:`toolkit.runs.store`) the moment it finishes; re-running the same grid
skips the jobs already stored, so a run killed at any moment and started
again ends with the same leaderboard.

Backends
--------
``local`` (default)
    ``n_jobs`` jobs at a time, each in a fresh Python process started by a
    joblib thread pool. A job that raises, hangs past ``timeout`` seconds, is
    killed (out of memory, a signal) or returns an invalid forecast fails
    alone, with a one-line reason; torch's thread count in each process is
    ``cores // n_jobs`` so that workers do not oversubscribe the cores.
``dask``
    The same jobs on an existing ``dask.distributed`` cluster (``scheduler``
    address); results come back to this process, which writes the store.
``inline``
    In this process, one after the other (no isolation; for debugging).

Predictors that share a trained model (e.g. ``lstm`` and ``lstm-mc``) run
in one process, one after the other, so that the model is trained once.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from toolkit.errors import ConfigError
from toolkit.runs.dask import run_dask
from toolkit.runs.execute import execute_jobs
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.local import run_group_subprocess
from toolkit.runs.store import JobRecord, ResultStore

__all__ = ["run_jobs", "RunSummary", "BACKENDS"]

BACKENDS = ("local", "dask", "inline")


@dataclass
class RunSummary:
    """What a run did: records of every job of the grid, and counts."""

    records: list[JobRecord]
    computed: int
    skipped: int
    failed: int
    seconds: float


def _groups(specs: list[JobSpec]) -> list[list[JobSpec]]:
    out: dict[tuple, list[JobSpec]] = {}
    for i, s in enumerate(specs):
        g = (s.group, s.dataset, s.protocol, s.seed, json.dumps(s.tag, sort_keys=True, default=str)) if s.group else (i,)
        out.setdefault(g, []).append(s)
    return list(out.values())


def run_jobs(
    specs: Iterable[JobSpec],
    out_dir: str | Path,
    *,
    n_jobs: int | None = None,
    backend: str = "local",
    scheduler: str | None = None,
    timeout: float | None = None,
    fresh: bool = False,
    progress: bool = True,
    on_record: Callable[[JobRecord], None] | None = None,
) -> RunSummary:
    """Run a grid of jobs, skipping those already in the store under ``out_dir/store``.

    Parameters
    ----------
    specs : iterable of JobSpec
    out_dir : str or Path
        Holds ``store/``, ``logs/`` and ``failed/``.
    n_jobs : int, optional
        Parallel jobs (``local``); default: the number of cores.
    backend : str
        ``local``, ``dask`` or ``inline``.
    scheduler : str, optional
        Address of the Dask scheduler (``dask``).
    timeout : float, optional
        Seconds a job (a group of jobs sharing a model) may take (``local``:
        the process is killed; ``dask``: the job is given up).
    fresh : bool
        Ignore (and overwrite) stored records.
    progress : bool
        Show the progress display.
    on_record : callable, optional
        Called with each record as it arrives (stored or newly computed).

    Returns
    -------
    RunSummary
        Records in the order of ``specs``.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    specs = list({job_key(s): s for s in specs}.values())  # a job listed twice runs once
    out_dir = Path(out_dir)
    store = ResultStore(out_dir / "store")
    cores = os.cpu_count() or 1
    n_jobs = max(1, int(n_jobs or cores))
    t_start = time.perf_counter()
    by_key: dict[str, JobRecord] = {}
    todo: list[JobSpec] = []
    for s in specs:
        k = job_key(s)
        rec = None if fresh else store.get(k)
        if rec is not None:
            by_key[k] = rec
        else:
            if fresh:
                store.delete(k)  # an old record must never stand in for a job that now fails
            todo.append(s)
    skipped = len(by_key)
    if on_record:
        for rec in by_key.values():
            on_record(rec)
    groups = _groups(todo)
    from toolkit.progress import progress_bar

    lock = threading.Lock()
    counts = {"done": skipped, "failed": 0, "running": 0}
    bar = progress_bar(total=len(specs), desc="jobs", unit="job", disable=not progress)
    bar.update(skipped)

    def arrived(recs: list[JobRecord]) -> None:
        with lock:
            for rec in recs:
                by_key[rec.key] = rec
                counts["done"] += 1
                counts["failed"] += rec.status != "ok"
                if on_record:
                    on_record(rec)
            bar.update(len(recs))
            bar.set_postfix(done=counts["done"], running=counts["running"], failed=counts["failed"])

    if backend == "inline":
        for group in groups:
            recs: list[JobRecord] = []

            def keep(rec: JobRecord) -> None:
                if rec.status == "ok":
                    store.put(rec)
                recs.append(rec)

            execute_jobs(group, keep)
            arrived(recs)
    elif backend == "local":
        from joblib import Parallel, delayed

        threads = max(1, cores // min(n_jobs, max(1, len(groups))))

        def task(group: list[JobSpec]) -> None:
            with lock:
                counts["running"] += 1
            try:
                recs = run_group_subprocess(group, store, out_dir, timeout, threads)
            finally:
                with lock:
                    counts["running"] -= 1
            arrived(recs)

        if groups:
            Parallel(n_jobs=min(n_jobs, len(groups)), backend="threading")(delayed(task)(g) for g in groups)
    else:
        run_dask(groups, store, scheduler, timeout, arrived)
    bar.close()
    records = [by_key[job_key(s)] for s in specs]
    failed = sum(r.status != "ok" for r in records)
    return RunSummary(records, len(todo), skipped, failed, time.perf_counter() - t_start)
