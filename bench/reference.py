"""Make the reference bundle: every built-in predictor at the paper recipe, LOO on five scenes and ``within`` on three.

Runs the grid ``compare --protocol loo`` on eth, hotel, univ, zara1 and
zara2 and ``compare --protocol within`` on eth, zara1 and zara2 (every
registered predictor, or those of ``--predictors``) into one persistent run
directory (``--out``, default ``results/reference/leaderboard.csv``), then
writes the bundle (``--bundle``, default the one the package ships,
``toolkit/results/bundle/reference.zip``; see
:mod:`toolkit.results.reference` and docs/reference.md) and prints the CPU
time of the run. The run is resumable: finished jobs are kept in
``<out>.runs/store`` and the same command again computes only what is
missing (``--fresh`` recomputes everything). The full grid takes hours on
two cores; start it in the background::

    nohup python bench/reference.py > reference.log 2>&1 &

``--quick`` makes a bundle of the quick recipe (small budgets), marked so
in its manifest and written beside the run (``<out dir>/reference-quick.zip``)
unless ``--bundle`` says where, so that it never replaces the shipped one by
accident. ``--check PROTOCOL:DATASET:PREDICTOR`` computes that one
cell again, cold (a new run directory, empty model and forecast caches, the
bundle's recipe and seeds), and compares it with the bundle: it prints
``equal`` or the metrics that differ (exit status 1).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

from threadpoolctl import threadpool_info, threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import cpu_seconds  # noqa: E402
from toolkit.data.scenes import resolve_data_dir  # noqa: E402
from toolkit.errors import ToolkitError  # noqa: E402
from toolkit.experiments.compare import CompareConfig, run_grid  # noqa: E402
from toolkit.experiments.reference import dataset_fingerprints, window_settings  # noqa: E402
from toolkit.predictors.sets import resolve_predictors  # noqa: E402
from toolkit.results.aggregate import AggregateOptions, kept_rows  # noqa: E402
from toolkit.results.reference import SHIPPED_BUNDLE, cell_differences, read_bundle, write_bundle  # noqa: E402
from toolkit.runs.jobs import data_fingerprint  # noqa: E402
from toolkit.runs.runner import RunOptions  # noqa: E402

#: The protocols of the bundle and their datasets: leave-one-scene-out on every scene, and the Quickstart's.
GRID = {"loo": ["eth", "hotel", "univ", "zara1", "zara2"], "within": ["eth", "zara1", "zara2"]}
SEEDS = [0]


def configs(predictors: list[str], quick: bool, grid: dict[str, list[str]] | None = None,
            seeds: list[int] | None = None, overrides: dict | None = None) -> list[CompareConfig]:
    return [CompareConfig(datasets=list(datasets), predictors=list(predictors), protocol=protocol, quick=quick,
                          seeds=list(seeds or SEEDS), overrides=dict(overrides or {}))
            for protocol, datasets in (grid or GRID).items()]


def blas_threads() -> int:
    """The BLAS threads of this process, which aggregates the rows: its bootstrap's matrix products round
    differently with another count (OpenBLAS's default is one per core)."""
    return max((int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"), default=1)


def aggregation_threads(count: int | None) -> contextlib.AbstractContextManager:
    """This process's BLAS limited to ``count`` threads while the rows are aggregated (no limit for ``None``)."""
    return contextlib.nullcontext() if count is None else threadpool_limits(limits=int(count), user_api="blas")


def make_bundle(out: Path, bundle: Path, predictors: list[str], *, quick: bool, jobs: int, fresh: bool,
                command: str) -> int:
    grid = configs(predictors, quick)
    options = AggregateOptions()
    # every worker runs with the same thread count, kept in the manifest for --check to reproduce
    threads = max(1, (os.cpu_count() or 1) // max(1, jobs))
    t0, cpu0 = time.perf_counter(), cpu_seconds()
    output = run_grid(grid, out=out, force=True, aggregate=options,
                      run=RunOptions(n_jobs=jobs, fresh=fresh, progress=True, threads=threads))
    cpu = sum(cpu_seconds().values()) - sum(cpu0.values())
    wall = time.perf_counter() - t0
    for r in output.rows:
        if r["status"] != "ok" and r["dataset"] != "mean":
            print(f"failed (left out of the bundle): {r['predictor']} on {r['dataset']} ({r['protocol']}): "
                  f"{r['error']}")
    # the CPU time of the jobs themselves, whichever run computed them (a resumed run takes most from the store)
    jobs_cpu = sum(float((r.facts.get("timings") or {}).get("cpu") or 0.0) for r in output.summary.records)
    kept = kept_rows(output.summary.records, options)
    kept.cells = [c for c in kept.cells if c.row.facts.get("status") == "ok"]
    cells = kept.cells
    first = grid[0]
    manifest = {
        "data_fingerprint": data_fingerprint(resolve_data_dir(first.data_dir)),
        "settings": window_settings(first),
        "protocols": {c.protocol: {"datasets": list(c.datasets), "windows": dataset_fingerprints(c)} for c in grid},
        "recipe": {"name": "quick" if quick else "paper", "quick": quick, "overrides": dict(first.overrides)},
        "seeds": list(first.seeds),
        "bootstrap": {"n_resamples": options.n_resamples, "level": options.level, "seed": options.seed},
        "command": command,
        "run": {"jobs": len(output.summary.records), "jobs_cpu_seconds": round(jobs_cpu, 1),
                "threads_per_worker": threads, "aggregate_blas_threads": blas_threads(),
                "last_run": {"computed": output.summary.computed, "wall_seconds": round(wall, 1),
                             "cpu_seconds": round(cpu, 1)}},
    }
    write_bundle(bundle, kept, manifest)
    summary = output.summary
    print(f"{summary.computed} job(s) computed, {summary.skipped} from the store, {summary.failed} failed; "
          f"wall {wall:.0f} s, CPU {cpu:.0f} s (this process and its workers); the jobs' own CPU time "
          f"{jobs_cpu:.0f} s (whichever run computed them)")
    print(f"bundle: {bundle} ({bundle.stat().st_size / 1e6:.2f} MB, {len(cells)} cells, "
          f"{len(manifest['protocols'])} protocols); leaderboard: {out}")
    return 0


def check_cell(bundle_path: Path, cell: str, jobs: int = 1, backend: str = "local",
               aggregate_threads: int | None = None) -> tuple[bool, str]:
    """Compute one cell of a bundle again, cold, and compare: ``(equal, message)``.

    Cold: a new run directory (no results store), an empty model cache and no
    forecast cache, and the bundle's torch and BLAS threads per worker (its
    manifest's ``run.threads_per_worker``; the thread count can change the
    last digits); ``backend="inline"`` runs the job in this process, with
    this process's threads. The rows are aggregated with ``aggregate_threads``
    BLAS threads, by default those of the process that made the bundle
    (``run.aggregate_blas_threads``) when its manifest says how many; the
    limit holds in this process for the whole run, so an inline job runs
    with it too.
    """
    try:
        protocol, dataset, predictor = cell.split(":")
    except ValueError:
        raise ToolkitError(f"--check wants PROTOCOL:DATASET:PREDICTOR, got {cell!r}") from None
    bundle = read_bundle(bundle_path)
    shipped = [c for c in bundle.cells if (c.row.labels["protocol"], c.row.labels["dataset"],
                                           c.row.labels["predictor"]) == (protocol, dataset, predictor)]
    if not shipped:
        held = ", ".join(":".join(c) for c in bundle.manifest["cells"][:6])
        return False, f"{bundle_path} holds no cell {cell} (it holds {held}, ...)"
    recipe = bundle.manifest["recipe"]
    grid = configs([predictor], bool(recipe["quick"]), {protocol: [dataset]}, bundle.manifest["seeds"],
                   recipe.get("overrides"))
    b = bundle.manifest["bootstrap"]
    options = AggregateOptions(n_resamples=int(b["n_resamples"]), level=float(b["level"]), seed=int(b["seed"]))
    saved = {k: os.environ.get(k) for k in ("TRAJ_CACHE_DIR", "TRAJ_FORECAST_CACHE")}
    aggregated_with = (aggregate_threads if aggregate_threads is not None
                       else bundle.manifest.get("run", {}).get("aggregate_blas_threads"))
    with tempfile.TemporaryDirectory(prefix="reference-check-") as tmp, aggregation_threads(aggregated_with):
        os.environ["TRAJ_CACHE_DIR"] = str(Path(tmp) / "cache")  # no model trained before
        os.environ["TRAJ_FORECAST_CACHE"] = "off"  # no forecast read back
        try:
            output = run_grid(grid, out=Path(tmp) / "leaderboard.csv", force=True, aggregate=options,
                              run=RunOptions(n_jobs=jobs, fresh=True, progress=False, backend=backend,
                                             threads=bundle.manifest.get("run", {}).get("threads_per_worker")))
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    again = kept_rows(output.summary.records, options).cells
    if not again or again[0].row.facts.get("status") != "ok":
        return False, f"{cell}: the cell failed when computed again: {again[0].row.facts.get('error') if again else ''}"
    differ = cell_differences(shipped[0], again[0])
    return (not differ), f"{cell}: " + ("equal" if not differ else f"differs in {', '.join(differ)}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/reference/leaderboard.csv"),
                        help="the run's leaderboard; its results store keeps finished jobs")
    parser.add_argument("--bundle", type=Path, default=None,
                        help="the bundle to write or --check (default: the shipped one; with --quick, "
                             "<out dir>/reference-quick.zip)")
    parser.add_argument("--predictors", default="", help="comma-separated names or sets (default: all)")
    parser.add_argument("--quick", action="store_true", help="the quick recipe (small budgets)")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--fresh", action="store_true", help="recompute finished jobs")
    parser.add_argument("--check", metavar="PROTOCOL:DATASET:PREDICTOR", action="append", default=[],
                        help="compute this cell again, cold, and compare it with the bundle (repeatable)")
    parser.add_argument("--aggregate-blas-threads", type=int, default=None, metavar="N",
                        help="with --check: aggregate with N BLAS threads (default: the count the bundle's "
                             "manifest holds, else this process's)")
    args = parser.parse_args(argv)
    if args.aggregate_blas_threads is not None and args.aggregate_blas_threads < 1:
        parser.error(f"--aggregate-blas-threads must be >= 1, got {args.aggregate_blas_threads}")
    if args.bundle is None:
        args.bundle = args.out.parent / "reference-quick.zip" if args.quick and not args.check else SHIPPED_BUNDLE
    try:
        if args.check:
            results = [check_cell(args.bundle, c, args.jobs, aggregate_threads=args.aggregate_blas_threads)
                       for c in args.check]
            for _, message in results:
                print(message)
            return 0 if all(ok for ok, _ in results) else 1
        predictors = resolve_predictors([p for p in args.predictors.split(",") if p.strip()])
        command = shlex.join(["python", "bench/reference.py", *argv])
        return make_bundle(args.out, args.bundle, predictors, quick=args.quick, jobs=args.jobs, fresh=args.fresh,
                           command=command)
    except ToolkitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
