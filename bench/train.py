"""Speed of the MC-dropout networks: training and MC-inference throughput, and a full-recipe run.

Usage::

    python bench/train.py [--data-dir DIR] [--threads 2] [--skip-full]

Prints, for each network (LSTM, 1D CNN, CNN-LSTM):

* training throughput (windows per second) at batch 32 and at a larger batch,
  on the ZARA2 training windows of the ``within`` protocol;
* MC-inference throughput (forecasts per second at N = 30 passes) on the
  ZARA2 test windows, for several numbers of rows per network call and for
  a plain loop over the passes (the measurement behind
  ``bayes.predictors.MC_ROWS_PER_CALL``);

then the wall time of the full recipe (defaults of every predictor: up to
100 epochs, early stopping) of the six variants on ETH, ZARA1 and ZARA2
under ``within``, from a cold model cache (a temporary directory) and then
warm (memory cache cleared, as in a new process), broken down into data,
train, predict and evaluate, and the ADE/FDE obtained next to the paper's
Table 1.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bayes import cache  # noqa: E402
from bayes.models import build_network  # noqa: E402
from bayes.predictors import mc_passes  # noqa: E402
from bayes.training import Normaliser, TrainConfig, train_network  # noqa: E402
from toolkit.data.protocols import make_split  # noqa: E402
from toolkit.evaluation.evaluate import evaluate  # noqa: E402
from toolkit.experiments.paper import PAPER_TABLE1  # noqa: E402
from toolkit.predictors.registry import create_predictor  # noqa: E402
from toolkit.progress import Phase, describe_phase, phase_reporter  # noqa: E402

ARCHS = ("lstm", "cnn", "cnn-lstm")
VARIANTS = ("lstm", "lstm-mc", "cnn", "cnn-mc", "cnn-lstm", "cnn-lstm-mc")
DATASETS = ("eth", "zara1", "zara2")

#: The paper's Table 1, ADE / FDE in metres.
PAPER = PAPER_TABLE1


def _best_of(repeats: int, fn) -> float:
    """Smallest wall time of ``repeats`` calls (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_throughput(data_dir: str, large_batch: int, epochs: int, repeats: int) -> None:
    split = make_split("zara2", "within", data_dir=data_dir)
    norm = Normaliser.fit(split.train)
    x, y = norm.inputs(split.train), norm.targets(split.train)
    x_test = norm.inputs(split.test)
    print(f"\n== training throughput (ZARA2 within: {len(x)} training windows, {epochs} epochs, best of {repeats})")
    print(f"{'network':10s} {'batch 32':>12s} {f'batch {large_batch}':>12s}   (windows/s)")
    nets = {}
    for arch in ARCHS:
        rates = []
        for batch in (32, large_batch):
            def run():
                torch.manual_seed(0)
                net = build_network(arch, 8, 12)
                train_network(net, x, y, None, None, TrainConfig(epochs=epochs, batch_size=batch, patience=epochs))
                nets[arch] = net
            rates.append(len(x) * epochs / _best_of(repeats, run))
        print(f"{arch:10s} {rates[0]:12.0f} {rates[1]:12.0f}")
    n_samples = 30
    rows_options = (256, 512, 1024, 2048, 4096, len(x_test) * n_samples)
    print(f"\n== MC-inference throughput (N = {n_samples}, {len(x_test)} ZARA2 test windows, best of {repeats}),"
          " forecasts/s")
    header = " ".join(f"{f'rows {r}':>11s}" for r in rows_options)
    print(f"{'network':10s} {'loop N':>11s} {header}")
    for arch in ARCHS:
        net = nets[arch]

        def loop():
            generator = torch.Generator().manual_seed(0)
            with torch.no_grad():
                for _ in range(n_samples):
                    net(x_test, generator)

        cells = [len(x_test) / _best_of(repeats, loop)]
        for rows in rows_options:
            cells.append(len(x_test) / _best_of(repeats, lambda: mc_passes(net, x_test, n_samples, 0, rows)))
        print(f"{arch:10s} " + " ".join(f"{c:11.0f}" for c in cells))


def full_run(data_dir: str, cache_dir: str, label: str) -> dict:
    """Evaluate the six variants on the three datasets; return timings and scores."""
    timing = {"data": 0.0, "train": 0.0, "predict": 0.0, "evaluate": 0.0}
    scores: dict[str, dict[str, tuple[float, float]]] = {v: {} for v in VARIANTS}
    cache_use: dict[str, int] = {}
    t_all = time.perf_counter()
    for dataset in DATASETS:
        t0 = time.perf_counter()
        split = make_split(dataset, "within", data_dir=data_dir)
        timing["data"] += time.perf_counter() - t0
        for name in VARIANTS:
            predictor = create_predictor(name, overrides={"cache_dir": cache_dir})
            t0 = time.perf_counter()
            result = evaluate(predictor, split)
            total = time.perf_counter() - t0
            if result.status != "ok":
                raise SystemExit(f"{name} on {dataset} failed: {result.error}")
            timing["train"] += result.fit_seconds
            timing["predict"] += result.predict_seconds
            timing["evaluate"] += total - result.fit_seconds - result.predict_seconds
            scores[name][dataset] = (float(np.mean(result.per_window["ade"])), float(np.mean(result.per_window["fde"])))
            source = result.fit_info.get("cache", "?")
            cache_use[source] = cache_use.get(source, 0) + 1
            if source == "trained":
                print(f"  {label}: {name:12s} {dataset:6s} trained {result.fit_info['epochs_run']:3d} epochs "
                      f"(best {result.fit_info['best_epoch']}) in {result.fit_seconds:6.1f} s", flush=True)
    wall = time.perf_counter() - t_all
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in timing.items())
    print(f"{label}: {wall:.1f} s wall ({parts}); fits by source: {cache_use}")
    return {"wall": wall, "timing": timing, "scores": scores}


def print_scores(scores: dict) -> None:
    print("\n== ADE / FDE (m), within protocol, seed 0   [paper's Table 1, its own split]")
    print(f"{'predictor':12s} " + " ".join(f"{d:>24s}" for d in DATASETS))
    for name in VARIANTS:
        cells = []
        for d in DATASETS:
            ade, fde = scores[name][d]
            pa, pf = PAPER[name][d]
            cells.append(f"{ade:.2f}/{fde:.2f} [{pa:.2f}/{pf:.2f}]")
        print(f"{name:12s} " + " ".join(f"{c:>24s}" for c in cells))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=os.environ.get("TRAJ_DATA_DIR"),
                        help="ETH/UCY data directory (default: $TRAJ_DATA_DIR)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--large-batch", type=int, default=256, help="the larger training batch (default 256)")
    parser.add_argument("--epochs", type=int, default=2, help="epochs per throughput measurement (default 2)")
    parser.add_argument("--repeats", type=int, default=2, help="repeats per throughput measurement (default 2)")
    parser.add_argument("--skip-throughput", action="store_true", help="only the full-recipe run")
    parser.add_argument("--skip-full", action="store_true", help="only the throughput measurements")
    parser.add_argument("--progress", action="store_true", help="print each training epoch (phase and losses)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    with phase_reporter(_print_epoch if args.progress else None):
        return _run(args)


def _print_epoch(phase: Phase) -> None:
    if phase.name == "training" and phase.step is not None:
        print(f"    {describe_phase(phase)}", flush=True)


def _run(args: argparse.Namespace) -> int:
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs")
    if not args.skip_throughput:
        bench_throughput(args.data_dir, args.large_batch, args.epochs, args.repeats)
    if not args.skip_full:
        print("\n== full recipe, six variants x ETH, ZARA1, ZARA2 (within)")
        with tempfile.TemporaryDirectory(prefix="traj-bench-") as cache_dir:
            cache.clear_memory_cache()
            cold = full_run(args.data_dir, cache_dir, "cold cache")
            cache.clear_memory_cache()  # a later process starts with an empty memory cache
            warm = full_run(args.data_dir, cache_dir, "warm cache")
        print(f"\ntargets: cold < 300 s -> {cold['wall']:.1f} s; warm < 30 s -> {warm['wall']:.1f} s")
        print_scores(cold["scores"])
        same = all(cold["scores"][n] == warm["scores"][n] for n in VARIANTS)
        print(f"warm run reproduces the cold run's scores exactly: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
