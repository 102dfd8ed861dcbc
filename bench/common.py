"""Helpers shared by the benchmark scripts: best-of timing, CPU time of a process tree, a local Dask cluster.

The scripts run from a checkout (``python bench/NAME.py``); each puts the
repository root on ``sys.path`` before importing this module.
"""

from __future__ import annotations

import contextlib
import os
import resource
import time
from collections.abc import Callable, Iterator

__all__ = ["best_of", "cpu_seconds", "local_cluster"]


def best_of(repeats: int, fn: Callable[[], object], clock: Callable[[], float] = time.perf_counter) -> float:
    """Smallest time of ``repeats`` calls (the least disturbed by other load).

    ``clock`` is wall time by default; ``time.process_time`` measures this
    process's CPU time instead, which other processes on a shared machine
    disturb far less (for one thread, the time the work itself took).
    """
    best = float("inf")
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def cpu_seconds() -> dict[str, float]:
    """CPU seconds (user + system) so far of this process and of its children.

    ``children`` counts the children that ended (``RUSAGE_CHILDREN``, e.g.
    the local backend's workers) plus, when psutil is installed, those still
    running (e.g. the worker processes of a local Dask cluster).
    """
    own = resource.getrusage(resource.RUSAGE_SELF)
    ended = resource.getrusage(resource.RUSAGE_CHILDREN)
    children = ended.ru_utime + ended.ru_stime
    try:
        import psutil
    except ImportError:
        psutil = None
    if psutil is not None:
        for child in psutil.Process(os.getpid()).children(recursive=True):
            with contextlib.suppress(psutil.Error):
                t = child.cpu_times()
                children += t.user + t.system
    return {"parent": own.ru_utime + own.ru_stime, "children": children}


@contextlib.contextmanager
def local_cluster(n_workers: int) -> Iterator[str]:
    """A Dask ``LocalCluster`` of ``n_workers`` worker processes (one thread each) on loopback; yields its address."""
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def run_resumable_table(configs: list, out, *, jobs: int, fresh: bool, bootstrap: int, threads: int | None = None):
    """Run a benchmark table's configurations as one resumable grid (finished jobs are kept in the results
    store beside ``out``), returning the :class:`~toolkit.experiments.compare.CompareOutput` and a summary line:
    jobs computed / from the store / failed, wall and CPU time (this process and its workers).

    ``threads``: torch and BLAS threads per worker (:attr:`toolkit.runs.runner.RunOptions.threads`; default the
    cores shared among the workers)."""
    from toolkit.experiments.compare import run_grid
    from toolkit.results.aggregate import AggregateOptions
    from toolkit.runs.runner import RunOptions

    t0, cpu0 = time.perf_counter(), cpu_seconds()
    options = RunOptions(n_jobs=jobs, fresh=fresh, progress=True, threads=threads)
    output = run_grid(configs, out=out, force=True, run=options,
                      aggregate=AggregateOptions(n_resamples=bootstrap))
    cpu = sum(cpu_seconds().values()) - sum(cpu0.values())
    summary = output.summary
    line = (f"{summary.computed} job(s) computed, {summary.skipped} from the store, {summary.failed} failed; "
            f"wall {time.perf_counter() - t0:.0f} s, CPU {cpu:.0f} s (this process and its workers); "
            f"leaderboard: {out}")
    return output, line
