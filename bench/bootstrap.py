"""Time and peak memory of the leaderboard's bootstrap on a finished run, strata included.

Reads the job records of a run (the results store beside its leaderboard
CSV), adds the strata of their test windows as ``compare --by`` does, and
times the aggregation alone: the rows over all windows and per stratum, with
their pedestrian-bootstrap intervals (:func:`toolkit.results.aggregate.aggregate_jobs`),
then the per-step table and the paired differences to a baseline. Run it on
a run made with ``--bootstrap 0`` (the jobs' cost) and the same ``--by``:

    python cli.py compare --protocol loo --datasets eth,hotel,zara1,zara2 \
        --predictors cv,kalman-cv,gp-time --by category --bootstrap 0 --out /tmp/grid/lb.csv
    python bench/bootstrap.py /tmp/grid/lb.csv --by category --baseline cv

Prints the wall and CPU seconds of each step and the peak of memory the
aggregation allocated (``tracemalloc``, in a second pass, as numpy reports
its arrays to it) and the process's peak resident size. ``--save FILE``
writes the rows (JSON), so that two checkouts can be compared number for
number (``--check FILE``).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.experiments.compare import stratified_jobs  # noqa: E402
from toolkit.results.aggregate import AggregateOptions, aggregate_jobs, baseline_rows, step_table  # noqa: E402
from toolkit.results.layout import RunDirectory  # noqa: E402
from toolkit.results.store import ResultStore  # noqa: E402
from toolkit.scoring.strata import check_by  # noqa: E402


def _records(csv: Path) -> list:
    store = ResultStore(RunDirectory(csv).store)
    return [r for r in (store.get(k) for k in store.keys()) if r is not None]


def _aggregate(jobs, options, baseline):
    rows, values = aggregate_jobs(jobs, options)
    steps = step_table(values, options)
    base = baseline_rows(values, baseline, options=options) if baseline else []
    return rows, steps, base


def _plain(rows):
    return json.loads(json.dumps(rows, default=str, sort_keys=True))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", type=Path, help="the leaderboard CSV of a finished run")
    parser.add_argument("--by", default="category")
    parser.add_argument("--baseline", default="cv")
    parser.add_argument("--bootstrap", type=int, default=1000, help="resamples (default 1000, as compare)")
    parser.add_argument("--no-memory", action="store_true", help="skip the tracemalloc pass")
    parser.add_argument("--save", type=Path, help="write the rows as JSON")
    parser.add_argument("--check", type=Path, help="compare the rows with a file written by --save")
    args = parser.parse_args()
    t0 = time.perf_counter()
    records = _records(args.csv)
    if not records:
        print(f"no readable job records in the results store of {args.csv} (run it with this checkout)")
        return 1
    jobs = stratified_jobs(records, check_by(args.by))
    print(f"{len(records)} records, strata by {args.by}: read and stratified in {time.perf_counter() - t0:.1f} s")
    options = AggregateOptions(n_resamples=args.bootstrap)
    timings = {}
    for name, step in (("aggregate (rows, strata, intervals)", lambda: aggregate_jobs(jobs, options)),
                       ("everything (+ per-step table, paired differences)",
                        lambda: _aggregate(jobs, options, args.baseline))):
        w0, c0 = time.perf_counter(), time.process_time()
        out = step()
        timings[name] = (time.perf_counter() - w0, time.process_time() - c0)
        print(f"{name}: {timings[name][0]:.1f} s wall, {timings[name][1]:.1f} s CPU")
    rows, steps, base = out
    print(f"{len(rows)} leaderboard rows, {len(steps)} step rows, {len(base)} baseline rows")
    if not args.no_memory:
        tracemalloc.start()
        _aggregate(jobs, options, args.baseline)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(f"peak memory allocated by the aggregation (tracemalloc): {peak / 2**20:.0f} MiB")
    print(f"peak resident size of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    result = {"rows": _plain(rows), "steps": _plain(steps), "baseline": _plain(base)}
    if args.save:
        args.save.write_text(json.dumps(result))
        print(f"rows written to {args.save}")
    if args.check:
        return _check(json.loads(args.check.read_text()), result)
    return 0


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _check(before: dict, after: dict) -> int:
    clock = {"created_at", "toolkit_version", "fit_seconds", "predict_seconds", "fit_info", "forecast_cached"}
    differ = 0
    for part in ("rows", "steps", "baseline"):
        a, b = before[part], after[part]
        if len(a) != len(b):
            print(f"{part}: {len(a)} rows before, {len(b)} after")
            differ += 1
            continue
        for i, (ra, rb) in enumerate(zip(a, b)):
            for k in set(ra) | set(rb):
                if k not in clock and not _same(ra.get(k), rb.get(k)):
                    differ += 1
                    if differ <= 10:
                        print(f"{part} row {i} {k}: {ra.get(k)!r} -> {rb.get(k)!r}")
    print("every number the same" if not differ else f"{differ} cells differ")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
