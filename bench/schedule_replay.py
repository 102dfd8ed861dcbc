"""How well the runner's order packs a grid: finished runs' job times replayed on a number of workers.

The runner starts groups of jobs (the jobs of one process) longest first by
an estimate of their cost (:mod:`toolkit.runs.schedule`), each worker taking
the next group when it is free. This script reads the records of finished
runs (their results stores), takes each group's measured time (its jobs'
seconds and the process start-up), and replays the run on ``--workers``
workers in three orders:

* the runner's estimated order (:func:`toolkit.runs.schedule.longest_first`
  on the groups' window counts), as the run would start them today;
* the measured times longest first (what the rule would do knowing them);
* no scheduling: the groups in the order of the stores' files,

and prints each replay's span (the time until the last worker is done), its
ratio to the lower bound ``max(total / workers, longest group)``, the idle
share of the workers, and the rank correlation (Spearman's) of the
estimate with the measured times. Nothing is run: the figures are those of the measured jobs.

Usage::

    python bench/schedule_replay.py STORE [STORE ...] [--workers 2] [--datasets eth,univ] [--predictors cv,lstm-ens]

``STORE`` is a results store (``<out>.runs/store``), or the ``.runs`` folder
or the CSV beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.runs.jobs import JobSpec  # noqa: E402
from toolkit.runs.runner import _groups  # noqa: E402
from toolkit.runs.schedule import group_cost, longest_first  # noqa: E402


def store_dir(path: str) -> Path:
    """The results store of a path: the store itself, the ``.runs`` folder, or the leaderboard CSV beside it."""
    p = Path(path)
    for candidate in (p, p / "store", p.with_name(p.name + ".runs") / "store", p.with_suffix(".runs") / "store"):
        if candidate.is_dir() and any(candidate.glob("*.json")):
            return candidate
    raise SystemExit(f"error: no results store at {path} (give <out>.runs/store, its .runs folder or the CSV)")


def measured_jobs(stores: list[Path], datasets: set[str] | None = None,
                  predictors: set[str] | None = None) -> list[tuple[JobSpec, float]]:
    """(configuration, seconds including its process's start-up) of the finished jobs of the stores.

    ``datasets`` and ``predictors`` keep the jobs of those only (a smaller grid replayed from a larger one).
    """
    jobs = []
    for store in stores:
        for f in sorted(store.glob("*.json")):
            record = json.loads(f.read_text())
            if record.get("status") != "ok":
                continue
            timings = record.get("facts", {}).get("timings", {})
            seconds = float(record.get("seconds") or 0.0) + float(timings.get("process_start", 0.0) or 0.0)
            spec = JobSpec.from_dict(record["spec"])
            if (datasets and spec.dataset not in datasets) or (predictors and spec.predictor not in predictors):
                continue
            jobs.append((spec, seconds))
    return jobs


def replay(durations: list[float], workers: int) -> tuple[float, float]:
    """Span and idle share of list scheduling: each group, in the given order, goes to the worker free first."""
    free = [0.0] * workers
    for d in durations:
        w = int(np.argmin(free))
        free[w] += d
    span = max(free)
    return span, 1.0 - sum(durations) / (span * workers) if span > 0 else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stores", nargs="+", help="results stores (or their .runs folders, or the CSVs)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--datasets", default="", help="replay the jobs of these datasets only (comma-separated)")
    parser.add_argument("--predictors", default="", help="replay the jobs of these predictors only")
    args = parser.parse_args()
    keep = [set(filter(None, v.split(","))) or None for v in (args.datasets, args.predictors)]
    jobs = measured_jobs([store_dir(s) for s in args.stores], *keep)
    if not jobs:
        raise SystemExit("error: no finished jobs in the stores")
    seconds = {id(spec): s for spec, s in jobs}
    groups = _groups([spec for spec, _ in jobs])
    measured = [sum(seconds[id(s)] for s in g) for g in groups]
    estimated = [group_cost(g) for g in groups]
    total, longest = sum(measured), max(measured)
    bound = max(total / args.workers, longest)
    print(f"{len(jobs)} jobs in {len(groups)} groups, {total:.0f} s of work; {args.workers} workers: lower bound "
          f"{bound:.0f} s (total / workers {total / args.workers:.0f} s, longest group {longest:.0f} s)")
    by_id = {id(g): m for g, m in zip(groups, measured)}
    orders = {
        "the runner's estimate, longest first": [by_id[id(g)] for g in longest_first(groups)],
        "measured times, longest first": sorted(measured, reverse=True),
        "no scheduling (the stores' file order)": measured,
    }
    print(f"{'order':40s} {'span s':>8s} {'/ bound':>8s} {'idle':>7s}")
    for name, durations in orders.items():
        span, idle = replay(durations, args.workers)
        print(f"{name:40s} {span:8.0f} {span / bound:8.3f} {100 * idle:6.1f}%")
    rho = float(spearmanr(estimated, measured).statistic) if len(groups) > 1 else 1.0
    print(f"rank correlation of the estimate with the measured group times: {rho:.3f}")
    worst = sorted(zip(measured, estimated, groups), key=lambda t: -t[0])[:5]
    scale = sum(measured) / sum(estimated)
    print("the longest groups (measured s; estimate in s at the grid's mean rate):")
    for m, e, g in worst:
        print(f"  {g[0].dataset:8s} {', '.join(s.predictor for s in g)[:70]:70s} {m:7.0f} {e * scale:7.0f}")


if __name__ == "__main__":
    main()
