"""Benchmark of the job runner: parallel speed-up, store overhead, Dask against local processes.

Prints, for one grid of real jobs (predictors x datasets, ``within``):

* wall time with ``--jobs 1`` and ``--jobs 2`` (local processes) and the ratio;
* the time of one results-store write and read per job (a record of the size
  the grid produces);
* the cost of progress reporting: one write of a worker's progress file (a
  reported phase), one read by the parent (a poll), and one
  ``report_phase`` call outside a run;
* wall time of the same grid on a Dask ``LocalCluster`` (2 workers, loopback).

Every run uses a fresh results directory, so nothing is skipped.

Usage::

    python bench/run_overhead.py [--data-dir DIR] [--predictors kalman-cv,gp-regression]
                                 [--datasets eth,hotel,zara1,zara2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import local_cluster  # noqa: E402
from toolkit.data.scenes import resolve_data_dir  # noqa: E402
from toolkit.experiments.compare import CompareConfig, build_jobs  # noqa: E402
from toolkit.progress import Phase, report_phase  # noqa: E402
from toolkit.results.layout import RunDirectory  # noqa: E402
from toolkit.results.store import ResultStore  # noqa: E402
from toolkit.runs.local import _ProgressWriter, read_progress  # noqa: E402
from toolkit.runs.runner import RunOptions, run_jobs  # noqa: E402
from toolkit.scoring.job import EXECUTOR  # noqa: E402


def timed_run(specs, **kw) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = run_jobs(specs, RunDirectory(Path(tmp) / "bench.csv"), RunOptions(progress=False, **kw),
                           executor=EXECUTOR)
        return time.perf_counter() - t0, summary.failed


def store_overhead(specs, repeats: int = 20) -> tuple[float, float, int]:
    """Median milliseconds of one put and one get of a real record of the grid."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = RunDirectory(Path(tmp) / "bench.csv")
        run_jobs(specs[:1], paths, RunOptions(backend="inline", progress=False), executor=EXECUTOR)
        store = ResultStore(paths.store)
        key = store.keys()[0]
        rec = store.get(key)
        size = sum(a.nbytes for a in rec.arrays.values())
        puts, gets = [], []
        for i in range(repeats):
            rec.key = f"copy{i}"
            t0 = time.perf_counter()
            store.put(rec)
            puts.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            store.get(rec.key)
            gets.append(time.perf_counter() - t0)
        return 1000 * statistics.median(puts), 1000 * statistics.median(gets), size


def progress_overhead(repeats: int = 200) -> tuple[float, float, float]:
    """Median milliseconds of one progress-file write and one read (full file), and microseconds of a silent report."""
    with tempfile.TemporaryDirectory() as tmp:
        writer = _ProgressWriter(Path(tmp) / ".k.progress.json")
        writer.started("k")
        writes, reads = [], []
        for i in range(repeats):
            t0 = time.perf_counter()
            writer.phase("k", Phase("training" if i % 2 else "validating", i, repeats, 0.5, 0.4))  # each written
            writes.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            read_progress(writer.path)
            reads.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    for i in range(100_000):
        report_phase("training", step=i)
    silent = (time.perf_counter() - t0) / 100_000
    return 1000 * statistics.median(writes), 1000 * statistics.median(reads), 1e6 * silent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", default=os.environ.get("TRAJ_DATA_DIR"))
    ap.add_argument("--predictors", default="kalman-cv,kalman-imm,gp-time,gp-regression")
    ap.add_argument("--datasets", default="eth,hotel,zara1,zara2")
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args()
    data_dir = str(resolve_data_dir(args.data_dir))
    config = CompareConfig(datasets=args.datasets.split(","), predictors=args.predictors.split(","), data_dir=data_dir)
    # one job a process, so that --jobs has jobs to spread
    specs = [s.__class__(**{**s.__dict__, "group": ""}) for s in build_jobs(config)]
    print(f"grid: {len(specs)} jobs ({args.predictors} on {args.datasets}, within), {os.cpu_count()} cores")
    t1, f1 = timed_run(specs, n_jobs=1)
    print(f"--jobs 1: {t1:7.1f} s  ({f1} failed)")
    t2, f2 = timed_run(specs, n_jobs=2)
    print(f"--jobs 2: {t2:7.1f} s  ({f2} failed)   speed-up {t1 / t2:.2f}x")
    put, get, size = store_overhead(specs)
    print(f"store per job: put {put:.1f} ms, get {get:.1f} ms (record of {size / 1e3:.0f} kB of arrays)")
    write, read, silent = progress_overhead()
    print(f"progress: file write {write:.2f} ms per reported phase, parent read {read:.2f} ms per poll, "
          f"report_phase outside a run {silent:.2f} us")
    if not args.no_dask:
        with local_cluster(2) as address:
            td, fd = timed_run(specs, backend="dask", scheduler=address)
        print(f"dask (LocalCluster, 2 workers): {td:7.1f} s  ({fd} failed)   local --jobs 2 / dask = {t2 / td:.2f}")


if __name__ == "__main__":
    main()
