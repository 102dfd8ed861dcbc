"""The CPU time of a grid's jobs, one after the other in this process: what scoring costs, apart from the runner.

Runs every job of ``compare`` (the given protocol, datasets and predictors)
through the job executor in this one process, after one job that reads the
first split and imports what the jobs need, and prints the CPU seconds
(``time.process_time``) and wall seconds per dataset and in all. With the
model and forecast caches filled (``TRAJ_CACHE_DIR``), the jobs only score.
It runs with one thread and the workers' ``MALLOC_*`` settings
(:data:`toolkit.runs.local.MALLOC_SETTINGS`), as a worker of ``--jobs 2``
does on two cores.

A shared machine's speed drifts by tens of per cent within minutes, so two
versions of the code are compared side by side, one core each, at the same
moment::

    (cd old-checkout && python bench/job_cpu.py --datasets zara2) &
    (cd new-checkout && python bench/job_cpu.py --datasets zara2) & wait

Usage::

    python bench/job_cpu.py [--protocol loo] [--datasets eth,hotel,univ,zara1,zara2] [--predictors all]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# one thread per process, as each of the runner's workers on two cores with --jobs 2
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

from toolkit.runs.local import MALLOC_SETTINGS  # noqa: E402

# the memory settings of the runner's workers, which glibc reads when the process starts: started again with them
if __name__ == "__main__" and any(name not in os.environ for name in MALLOC_SETTINGS):
    os.execve(sys.executable, [sys.executable, *sys.argv], {**MALLOC_SETTINGS, **os.environ})

from toolkit.experiments.compare import CompareConfig, build_jobs  # noqa: E402
from toolkit.runs.execute import JobContext  # noqa: E402
from toolkit.scoring.job import execute_job  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default="loo")
    parser.add_argument("--datasets", default="eth,hotel,univ,zara1,zara2")
    parser.add_argument("--predictors", default="all")
    args = parser.parse_args(argv)
    datasets = [d for d in args.datasets.split(",") if d]
    config = CompareConfig(protocol=args.protocol, datasets=datasets, predictors=args.predictors.split(","))
    specs = build_jobs(config)
    context = JobContext()
    execute_job(specs[0], context)  # reads the first split, imports the predictors' modules
    per_dataset: dict[str, list[float]] = {}
    cpu0, wall0 = time.process_time(), time.perf_counter()
    failed = []
    for spec in specs:
        c, w = time.process_time(), time.perf_counter()
        result = execute_job(spec, context)
        if result.status != "ok":
            failed.append(f"{spec.dataset}/{spec.predictor}: {result.error}")
        totals = per_dataset.setdefault(spec.dataset, [0.0, 0.0, 0])
        totals[0] += time.process_time() - c
        totals[1] += time.perf_counter() - w
        totals[2] += 1
    for dataset, (cpu, wall, n) in per_dataset.items():
        print(f"{dataset:8s} {n:4d} jobs {cpu:8.1f} CPU-s {wall:8.1f} s wall")
    print(f"{'all':8s} {len(specs):4d} jobs {time.process_time() - cpu0:8.1f} CPU-s "
          f"{time.perf_counter() - wall0:8.1f} s wall")
    for line in failed:
        print(f"failed: {line}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
