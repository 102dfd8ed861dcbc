"""The standard benchmark, leave-one-scene-out, cold: where the time goes, how busy the workers are,
how fast training is.

Runs ``compare --protocol loo`` through the library (:func:`toolkit.experiments.compare.run_compare`)
with a fresh temporary model cache and output directory, then prints

* wall time, CPU time (this process and its children), the stages of the
  run (planning, jobs, aggregation) and the parallel efficiency
  ``CPU busy / (wall x workers)``;
* the time per phase summed over jobs, read from the job records' timings
  and training facts: process start-up, data and windows, predictor set-up
  (imports), training per network architecture and scene, other fitting,
  prediction, scoring, record building; and the stages of this process;
* each worker's busy time and idle share (the runner starts the longest
  jobs first);
* per network architecture trained in the grid (``lstm``, ``cnn``,
  ``cnn-lstm``): the epoch time of a bare PyTorch loop over the same network
  (built by :func:`bayes.models.build_network`, preloaded tensors, the same
  batch size, Adam and MSE, nothing else) against the toolkit's epoch time
  from the records, and both throughputs as a share of this machine's
  ``torch.matmul`` throughput at the network's own layer shapes (FLOPs per
  window counted from the layers, training ~ 3 x forward);

and with ``--warm`` the wall time of a rerun from the (now filled) model
and forecast caches into a new output (it only scores), and whether it
reproduces the cold leaderboard.

Usage::

    python bench/loo.py [--datasets eth,hotel,univ,zara1,zara2] [--predictors cv,kalman-cv,lstm,cnn]
                        [--quick] [--jobs 2] [--backend local|dask] [--scheduler tcp://...] [--warm]

The full grid (every predictor, five scenes, full budgets) takes 30 minutes
or more on two cores; ``--quick`` on two scenes is a few minutes.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import best_of, cpu_seconds, local_cluster  # noqa: E402
from toolkit.data.scenes import SCENES, resolve_data_dir  # noqa: E402
from toolkit.experiments.compare import CompareConfig, CompareOutput, parse_list, run_compare  # noqa: E402
from toolkit.predictors.registry import registered_predictors  # noqa: E402
from toolkit.progress import set_quiet  # noqa: E402
from toolkit.results.result import JobResult, job_timings  # noqa: E402
from toolkit.runs.runner import RunOptions  # noqa: E402

#: Point-head network variants whose training the bare loop reproduces (MSE, one network).
POINT_NETWORKS = {"lstm": "lstm", "lstm-mc": "lstm", "cnn": "cnn", "cnn-mc": "cnn", "cnn-lstm": "cnn-lstm",
                  "cnn-lstm-mc": "cnn-lstm"}
#: Leaderboard columns that are clocks, creation times or cache facts (they differ between a cold and a warm run).
CLOCK_COLUMNS = ("fit_seconds", "predict_seconds", "created_at", "forecast_cached")
#: Keys of ``fit_info`` that are clocks or say where a model came from (they differ between a cold and a warm run).
CLOCK_FIT_INFO = ("fit_seconds", "train_seconds", "cache", "cache_hit")


def pct(part: float, whole: float) -> str:
    return f"{100 * part / whole:5.1f} %" if whole > 0 else "    - "


# ------------------------------------------------------------------ the runs
def measured_run(config: CompareConfig, out: Path, run: RunOptions) -> dict[str, Any]:
    """Run the grid once; wall and CPU time around it."""
    load0, cpu0, t0 = os.getloadavg()[0], cpu_seconds(), time.perf_counter()
    output = run_compare(config, out=out, run=run)
    wall = time.perf_counter() - t0
    cpu1 = cpu_seconds()
    return {"output": output, "wall": wall, "cpu": {k: cpu1[k] - cpu0[k] for k in cpu0},
            "load": (load0, os.getloadavg()[0])}


def without_clocks(info: Any) -> Any:
    """``fit_info`` without its clocks and cache facts, at any depth (a mean row holds one per dataset)."""
    if isinstance(info, dict):
        return {k: without_clocks(v) for k, v in info.items() if k not in CLOCK_FIT_INFO}
    return info


def same_leaderboard(a: Path, b: Path) -> bool:
    """The two CSVs agree in every column but the clocks (and the clocks and cache facts inside ``fit_info``)."""
    import json

    import pandas as pd

    def plain(path: Path) -> pd.DataFrame:
        df = pd.read_csv(path).drop(columns=list(CLOCK_COLUMNS))
        df["fit_info"] = [json.dumps(without_clocks(json.loads(x)), sort_keys=True) if isinstance(x, str) else x
                          for x in df["fit_info"]]
        return df

    try:
        pd.testing.assert_frame_equal(plain(a), plain(b))
    except AssertionError:
        return False
    return True


# ------------------------------------------------------------------ the report of a run
def computed(records: list[JobResult]) -> list[JobResult]:
    return [r for r in records if job_timings(r)]


def print_run(label: str, result: dict[str, Any], workers: int) -> None:
    output: CompareOutput = result["output"]
    summary = output.summary
    wall, cpu = result["wall"], result["cpu"]
    total_cpu = cpu["parent"] + cpu["children"]
    jobs_wall = output.seconds.get("jobs", summary.seconds)
    recs = computed(summary.records)
    job_cpu = sum(float(job_timings(r).get("cpu", 0.0)) for r in recs)
    print(f"\n== {label}: {summary.describe()}")
    print(f"wall {wall:.1f} s; CPU {total_cpu:.1f} s (this process {cpu['parent']:.1f} s, its children "
          f"{cpu['children']:.1f} s) = {total_cpu / wall:.2f} cores busy of {workers} workers")
    stages = ", ".join(f"{k} {v:.1f} s ({pct(v, wall).strip()})" for k, v in output.seconds.items())
    print(f"stages of the run: {stages}")
    print(f"parallel efficiency, CPU busy / (wall x workers): {total_cpu / (wall * workers):.2f} "
          f"(whole run); job CPU / (jobs stage x workers): {job_cpu / (jobs_wall * workers):.2f}")
    print(f"load average (1 min) at start and end: {result['load'][0]:.1f}, {result['load'][1]:.1f} on "
          f"{os.cpu_count()} cores (other processes take their share of the CPU)")


def print_phases(output: CompareOutput) -> None:
    recs = computed(output.summary.records)
    phases: dict[str, float] = defaultdict(float)
    training: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0.0, 0.0])  # (arch, scene): trained, cache
    spans = 0.0
    for r in recs:
        t, facts = job_timings(r), r.facts
        fit, predict = float(facts.get("fit_seconds") or 0.0), float(facts.get("predict_seconds") or 0.0)
        for key in ("process_start", "plugins", "data", "create", "score", "record"):
            phases[key] += float(t.get(key, 0.0))
        info = facts.get("fit_info") or {}
        if info.get("arch"):
            cell = training[(info["arch"], r.spec["dataset"])]
            cell[0 if info.get("cache") == "trained" else 1] += fit
            phases["train (networks)"] += fit
        else:
            phases["fit (others)"] += fit
        phases["predict"] += predict
        spans += float(t["ended"]) - float(t["started"]) + float(t.get("process_start", 0.0))
    names = {"process_start": "process start-up", "plugins": "plug-in imports", "data": "data and windows",
             "create": "predictor set-up (imports)", "score": "scoring (checks, metrics)",
             "record": "record building (row, showcase)"}
    order = ["process_start", "plugins", "data", "create", "train (networks)", "fit (others)", "predict", "score",
             "record"]
    total = sum(phases.values())
    print(f"\nphases summed over the {len(recs)} computed jobs ({total:.1f} s; the jobs' spans sum to {spans:.1f} s):")
    for key in order:
        print(f"  {names.get(key, key):34s} {phases[key]:8.1f} s  {pct(phases[key], total)}")
    for key in ("plan", "aggregate"):
        if key in output.seconds:
            label = {"plan": "planning (this process)", "aggregate": "aggregation and files (this process)"}[key]
            print(f"  {label:34s} {output.seconds[key]:8.1f} s")
    if training:
        scenes = sorted({s for _, s in training})
        archs = sorted({a for a, _ in training})
        print("training per architecture and scene held out (s; fits from the model cache in brackets):")
        print(f"  {'':10s}" + "".join(f"{s:>16s}" for s in scenes) + f"{'sum':>10s}")
        for a in archs:
            cells = []
            for s in scenes:
                trained, cached = training.get((a, s), (0.0, 0.0))
                cells.append(f"{trained:8.1f} [{cached:4.1f}]")
            print(f"  {a:10s}" + "".join(f"{c:>16s}" for c in cells)
                  + f"{sum(training[(a, s)][0] + training[(a, s)][1] for s in scenes if (a, s) in training):10.1f}")


def print_workers(output: CompareOutput) -> None:
    summary = output.summary
    use = summary.worker_use()
    if not use:
        return
    wall = summary.ended - summary.started
    print(f"\nworkers over the jobs stage ({wall:.1f} s; longest jobs started first):")
    for w in use:
        print(f"  {w.worker:24s} {w.jobs:3d} jobs  busy {w.busy:7.1f} s  idle {100 * w.idle_share:5.1f} %")
    ends = [max(float(job_timings(r)["ended"]) for r in computed(summary.records)
                if job_timings(r).get("worker") == w.worker) for w in use if w.jobs]
    if len(ends) > 1:
        print(f"  the workers' last jobs ended {max(ends) - min(ends):.1f} s apart "
              f"({pct(max(ends) - min(ends), wall).strip()} of the stage)")
    longest = max(computed(summary.records), key=lambda r: float(r.seconds or 0.0), default=None)
    if longest is not None:
        print(f"  longest job: {longest.spec['predictor']} on {longest.spec['dataset']}, {longest.seconds:.1f} s "
              f"({pct(longest.seconds, wall).strip()} of the stage)")


# ------------------------------------------------------------------ networks: bare loop, FLOPs, matmul
def layer_shapes(net, obs_len: int, batch: int) -> list[tuple[str, float, list[tuple[int, int, int]]]]:
    """Per layer: name, forward FLOPs per window, and the matrix products ``(M, K, N)`` of one batch.

    Read from one forward pass of one window through hooks on ``Linear``,
    ``LSTM`` and ``Conv1d`` layers (``batch_first`` LSTMs of one layer; a
    convolution as the product of its unfolded input and its weights).
    """
    import torch
    from torch import nn

    found: list[tuple[str, float, list[tuple[int, int, int]]]] = []

    def hook(name):
        def record(module, inputs, output):
            x = inputs[0]
            if isinstance(module, nn.Linear):
                rows = x.numel() // module.in_features
                found.append((name, 2.0 * rows * module.in_features * module.out_features,
                              [(batch * rows, module.in_features, module.out_features)]))
            elif isinstance(module, nn.LSTM):
                steps, h, n_in = x.shape[1], module.hidden_size, module.input_size
                found.append((name, steps * 2.0 * 4 * h * (n_in + h),
                              [(batch * steps, n_in, 4 * h)] + [(batch, h, 4 * h)] * steps))
            elif isinstance(module, nn.Conv1d):
                out = output if isinstance(output, torch.Tensor) else output[0]
                k = module.in_channels * module.kernel_size[0]
                found.append((name, 2.0 * k * module.out_channels * out.shape[-1],
                              [(batch * out.shape[-1], k, module.out_channels)]))
        return record

    handles = [m.register_forward_hook(hook(n)) for n, m in net.named_modules()
               if isinstance(m, (nn.Linear, nn.LSTM, nn.Conv1d))]
    try:
        with torch.no_grad():
            net(torch.zeros(1, obs_len, 4))
    finally:
        for h in handles:
            h.remove()
    return found


def matmul_rate(m: int, k: int, n: int, repeats: int) -> float:
    """FLOP per CPU-second of ``torch.matmul`` of a ``(m, k)`` by a ``(k, n)`` float32 matrix (best of ``repeats``)."""
    import torch

    a, b = torch.randn(m, k), torch.randn(k, n)
    calls = max(1, int(2e8 // (2 * m * k * n)))  # about 0.2 GFLOP per timing

    def run():
        for _ in range(calls):
            torch.matmul(a, b)

    run()
    return 2.0 * m * k * n * calls / best_of(repeats, run, clock=time.process_time)


def bare_epoch(net, n: int, obs_len: int, pred_len: int, batch: int, repeats: int) -> tuple[float, float]:
    """Wall and CPU seconds of one epoch of a minimal training loop (Adam, MSE, dropout masks) over ``n`` windows.

    The tensors are made before the clock starts; the epoch is the loop over
    shuffled mini-batches and nothing else (no validation, no copies).
    """
    import torch
    from torch.nn import functional as F

    x, y = torch.randn(n, obs_len, 4), torch.randn(n, pred_len, net.n_outputs)
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(1)
    net.train()

    def epoch():
        perm = torch.randperm(n)
        for start in range(0, n, batch):
            idx = perm[start:start + batch]
            optimiser.zero_grad(set_to_none=True)
            loss = F.mse_loss(net(x[idx], generator), y[idx])
            loss.backward()
            optimiser.step()

    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        epoch()
        best_wall, best_cpu = min(best_wall, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu


def print_networks(output: CompareOutput, threads: int, repeats: int, max_windows: int) -> None:
    import torch

    from bayes.models import ARCHITECTURES, build_network

    trained: dict[str, list[JobResult]] = defaultdict(list)
    for r in computed(output.summary.records):
        info = r.facts.get("fit_info") or {}
        if r.spec["predictor"] in POINT_NETWORKS and info.get("cache") == "trained" and info.get("epochs_run"):
            trained[POINT_NETWORKS[r.spec["predictor"]]].append(r)
    if not trained:
        print("\n(no point-head network was trained in this grid: no training-speed figures)")
        return
    torch.set_num_threads(threads)
    print(f"\n== training speed per architecture ({threads} torch thread(s), as each worker had); CPU seconds "
          "unless marked wall, as other load on the machine\n   inflates wall time (the bare loop runs after the grid)")
    peak = matmul_rate(1024, 1024, 1024, repeats)
    print(f"torch.matmul 1024 x 1024 x 1024: {peak / 1e9:.1f} GFLOP per CPU-second")
    header = (f"{'network':9s} {'windows':>7s} {'batch':>5s} {'toolkit':>8s} {'toolkit':>8s} {'bare':>7s} {'bare':>7s} "
              f"{'toolkit/':>8s} {'fwd':>8s} {'matmul at':>9s} {'toolkit':>8s} {'bare':>6s}")
    units = (f"{'':9s} {'':>7s} {'':>5s} {'s/epoch':>8s} {'wall':>8s} {'s/epoch':>7s} {'wall':>7s} {'bare':>8s} "
             f"{'MFLOP/w':>8s} {'shapes':>9s} {'% of it':>8s} {'%':>6s}")
    print(header + "\n" + units + "  (matmul at shapes: GFLOP per CPU-second)")
    for arch, recs in sorted(trained.items()):
        # the largest training set of this architecture in the grid
        rec = max(recs, key=lambda r: int(r.facts["fit_info"].get("n_train") or 0))
        info, params, timing = rec.facts["fit_info"], rec.facts.get("params") or {}, job_timings(rec)
        obs_len, pred_len = int(rec.spec["obs_len"]), int(rec.spec["pred_len"])
        batch = int(params.get("batch_size", 32))
        accepted = set(inspect.signature(ARCHITECTURES[arch].__init__).parameters) - {"self", "obs_len", "pred_len"}
        kwargs = {k: v for k, v in params.items() if k in accepted}
        torch.manual_seed(0)
        net = build_network(arch, obs_len, pred_len, **kwargs)
        layers = layer_shapes(net, obs_len, batch)
        forward = sum(f for _, f, _ in layers)
        # the machine's matmul time for one batch at these shapes, summed over the layers' products
        seconds = 0.0
        for _, _, products in layers:
            for m, k, n in set(products):
                seconds += products.count((m, k, n)) * 2.0 * m * k * n / matmul_rate(m, k, n, repeats)
        at_shapes = batch * forward / seconds
        n_train, epochs = int(info.get("n_train") or 0), int(info["epochs_run"])
        train_wall = float(info["train_seconds"])
        # the CPU time of the training loop: the fit's CPU time, in the share of the fit that was training
        fit_wall = float(rec.facts.get("fit_seconds") or train_wall)
        train_cpu = float(timing.get("fit_cpu", float("nan"))) * min(1.0, train_wall / fit_wall)
        toolkit_wall, toolkit_cpu = train_wall / epochs, train_cpu / epochs
        n_bare = min(n_train, max_windows)
        bare_wall, bare_cpu = (t * n_train / n_bare for t in bare_epoch(net, n_bare, obs_len, pred_len, batch,
                                                                           repeats))
        share_toolkit = 3 * forward * n_train / toolkit_cpu / at_shapes
        share_bare = 3 * forward * n_train / bare_cpu / at_shapes
        print(f"{arch:9s} {n_train:7d} {batch:5d} {toolkit_cpu:8.2f} {toolkit_wall:8.2f} {bare_cpu:7.2f} "
              f"{bare_wall:7.2f} {toolkit_cpu / bare_cpu:8.2f} {forward / 1e6:8.3f} {at_shapes / 1e9:9.2f} "
              f"{100 * share_toolkit:7.1f}% {100 * share_bare:5.1f}%")
    scaled = any(int(r.facts["fit_info"].get("n_train") or 0) > max_windows for rs in trained.values() for r in rs)
    print("  toolkit: train_seconds / epochs_run of the record with the most training windows (an epoch there also "
          "scores the\n  validation windows and keeps the best weights); its CPU time is the fit's, in the share of "
          "the fit spent training;\n  bare: one epoch of the minimal loop"
          + (f" (on {max_windows} windows, scaled)" if scaled else "")
          + "; %: 3 x forward FLOPs x windows per CPU-second over the matmul rate at the layers' shapes")


# ------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=os.environ.get("TRAJ_DATA_DIR"),
                        help="ETH/UCY data directory (default: $TRAJ_DATA_DIR, else the toolkit's own)")
    parser.add_argument("--datasets", default=",".join(SCENES), help="scenes (default: all five)")
    parser.add_argument("--predictors", default="", help="predictors (default: every registered one)")
    parser.add_argument("--quick", action="store_true", help="small budgets (--quick of compare)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel jobs / Dask workers")
    parser.add_argument("--backend", choices=("local", "dask"), default="local")
    parser.add_argument("--scheduler", help="dask: a running scheduler (its workers must see the data and "
                                            "$TRAJ_CACHE_DIR); default: a LocalCluster of --jobs worker processes")
    parser.add_argument("--warm", action="store_true",
                        help="then rerun from the model and forecast caches into a new output")
    parser.add_argument("--keep", metavar="DIR",
                        help="keep the model cache (DIR/models) and the leaderboards (DIR/cold, DIR/warm) in DIR "
                             "instead of a temporary directory; DIR must not hold a model cache yet")
    parser.add_argument("--repeats", type=int, default=2, help="repeats of each speed measurement (best of)")
    parser.add_argument("--bare-windows", type=int, default=10000,
                        help="at most this many windows in the bare loop's epoch (scaled to the full set)")
    args = parser.parse_args(argv)
    set_quiet(True)
    data_dir = str(resolve_data_dir(args.data_dir))
    predictors = parse_list(args.predictors) or list(registered_predictors())
    datasets = parse_list(args.datasets)
    workers = max(1, args.jobs)
    cores = os.cpu_count() or 1
    if args.keep and (Path(args.keep) / "models").exists():
        parser.error(f"--keep {args.keep}: {Path(args.keep) / 'models'} exists; "
                     "the cold run needs an empty model cache")
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
    place = contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="traj-bench-loo-")
    with place as tmp:
        # a cold model cache of its own; set before any worker process starts, so that they all see it
        os.environ["TRAJ_CACHE_DIR"] = str(Path(tmp) / "models")
        config = CompareConfig(datasets=datasets, predictors=predictors, protocol="loo", data_dir=data_dir,
                               quick=args.quick)
        print(f"LOO grid: {', '.join(datasets)} x {len(predictors)} predictors ({', '.join(predictors)}), "
              f"{'quick' if args.quick else 'full'} budgets; backend {args.backend}, {workers} workers, {cores} cores; "
              f"times are noisy on a shared machine")
        with contextlib.ExitStack() as stack:
            scheduler = args.scheduler
            if args.backend == "dask" and scheduler is None:
                scheduler = stack.enter_context(local_cluster(workers))
            run = RunOptions(n_jobs=workers, backend=args.backend, scheduler=scheduler, progress=False)
            cold = measured_run(config, Path(tmp) / "cold" / "leaderboard.csv", run)
            print_run("cold run (empty model cache)", cold, workers)
            print_phases(cold["output"])
            print_workers(cold["output"])
            warm = measured_run(config, Path(tmp) / "warm" / "leaderboard.csv", run) if args.warm else None
        threads = max(1, cores // workers) if args.backend == "local" else 1
        print_networks(cold["output"], threads, args.repeats, args.bare_windows)
        if warm is not None:
            print_run("warm run (model cache filled, new output)", warm, workers)
            print(f"warm / cold wall time: {warm['wall'] / cold['wall']:.2f}; the warm leaderboard equals the cold "
                  f"one but for clocks and cache facts: "
                  f"{same_leaderboard(cold['output'].paths.leaderboard, warm['output'].paths.leaderboard)}")
    failed = cold["output"].summary.failed + (warm["output"].summary.failed if warm else 0)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
