"""Speed of the networks: training and inference per family, the ensemble's cost, faster recipes, the full recipe.

Usage::

    python bench/train.py [--data-dir DIR] [--device cpu|cuda] [--threads 2] [--epochs 2] [--repeats 2]
                          [--members 5] [--large-batch 256] [--recipe-archs lstm,cnn,cnn-lstm]
                          [--recipe-epochs 10] [--recipe-seeds 0]
                          [--skip-throughput] [--skip-inference] [--skip-recipes] [--skip-full]

Prints, on the chosen device (``--device``, default ``cpu``; the same figures
on every device):

* **training throughput** in windows per second (a window counts once,
  however many members it trains) on the ZARA2 training windows of the
  ``within`` protocol, per architecture and family: deterministic (point
  head, MSE, dropout p = 0.2) at batch 32 and at ``--large-batch``,
  heteroscedastic (Gaussian head, NLL, p = 0.2), one Gaussian-head network
  without dropout, and the ensemble of ``--members`` of them trained as one
  grouped network (:func:`bayes.ensemble.train_ensemble`), with the
  ensemble's **cost ratio**: its time over that one network's time (``M``
  would be the cost of training the members one by one); then the
  mixture-density head (``<arch>-mdn``'s recipe: ``K`` modes, p = 0.2, the
  mixture's NLL, the CNN's rank-64 bottleneck) and, for the LSTM, the conditional VAE (``lstm-cvae``'s:
  p = 0, the ELBO), each with its time over the heteroscedastic network's
  at batch 32 (those three measured in alternation, round after round, so
  that a change of the machine's load falls on both sides of a ratio, and
  the two ratios of CPU time, which other processes on a shared machine
  stretch far less than wall time);
* **inference throughput** in forecasts per second on the ZARA2 test
  windows: MC dropout at N = 30 passes by rows per network call and by a
  plain loop over the passes (the measurement behind
  ``bayes.predictors.MC_ROWS_PER_CALL``); then whole ``predict`` calls of
  ``<arch>-mc``, ``<arch>-het-mc`` (N = 30 passes batched like MC passes,
  then the mixture) and ``<arch>-ens`` (the members one after the other,
  each batched over the windows), and, for the record, the ensemble's
  network passes grouped over the members as in training;
* **recipes**: for each optional faster recipe (batch 32, the default;
  ``--large-batch``; ``compile``, i.e. ``torch.compile``), the training
  speed (windows/s, training wall time including any compiling) beside the
  accuracy it reaches with the same seeds: ``<arch>-mc`` trained for
  ``--recipe-epochs`` epochs on ZARA1 ``within`` and scored on its test
  windows (ADE, FDE, coverage_95), the mean over ``--recipe-seeds``;
* the wall time of the **full recipe** (defaults of every predictor: up to
  100 epochs, early stopping) of the six MC-dropout study variants on ETH,
  ZARA1 and ZARA2 under ``within``, from a cold model cache (a temporary
  directory) and then warm (memory cache cleared, as in a new process),
  broken down into data, train, predict and evaluate, and the ADE/FDE
  obtained next to the paper's Table 1.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.func import functional_call, stack_module_state

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bayes import cache  # noqa: E402
from bayes.cvae import TrajectoryCVAE  # noqa: E402
from bayes.ensemble import Ensemble, _grouped_template, train_ensemble  # noqa: E402
from bayes.mdn import DEFAULT_MODES, build_mdn  # noqa: E402
from bayes.models import GAUSSIAN_OUTPUTS, build_network  # noqa: E402
from bayes.predictors import MC_ROWS_PER_CALL, _batched, mc_passes  # noqa: E402
from bayes.training import Normaliser, TrainConfig, train_network  # noqa: E402
from bench.common import best_of  # noqa: E402
from toolkit.data.protocols import make_split  # noqa: E402
from toolkit.errors import ConfigError  # noqa: E402
from toolkit.experiments.paper import PAPER_TABLE1  # noqa: E402
from toolkit.predictors.devices import resolve_device  # noqa: E402
from toolkit.predictors.registry import create_predictor  # noqa: E402
from toolkit.progress import Phase, describe_phase, phase_reporter  # noqa: E402
from toolkit.scoring.evaluate import evaluate  # noqa: E402

ARCHS = ("lstm", "cnn", "cnn-lstm")
VARIANTS = ("lstm", "lstm-mc", "cnn", "cnn-mc", "cnn-lstm", "cnn-lstm-mc")
DATASETS = ("eth", "zara1", "zara2")
N_PASSES = 30
#: Training windows the inference predictors are fitted on (their speed does not depend on their weights).
INFERENCE_FIT_WINDOWS = 512

#: The paper's Table 1, ADE / FDE in metres.
PAPER = PAPER_TABLE1


def _best_of(repeats: int, fn) -> float:
    """:func:`bench.common.best_of` (wall time) of ``fn`` with the GPU's queued work finished inside each call."""

    def call() -> None:
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()

    return best_of(repeats, call)


def _interleaved_best(repeats: int, *fns) -> tuple[list[float], list[float]]:
    """The best wall time and the best CPU time of this process of each of ``fns`` over ``repeats`` rounds,
    each round calling every one in turn.

    For the cost ratios: the calls of the two sides of a ratio alternate, so that a change of the machine's
    load during the measurement falls on both, and the ratios are of CPU time, which other processes on a
    shared machine stretch far less than wall time.
    """
    wall, cpu = [float("inf")] * len(fns), [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            if torch.cuda.is_available():
                torch.cuda.synchronize()
            wall[i] = min(wall[i], time.perf_counter() - t0)
            cpu[i] = min(cpu[i], time.process_time() - c0)
    return wall, cpu


# ------------------------------------------------------------------ training
def bench_training(data_dir: str, device: str, large_batch: int, epochs: int, repeats: int, members: int) -> dict:
    """Training windows/s per architecture and family, and the ensemble's cost ratio; returns the trained nets."""
    split = make_split("zara2", "within", data_dir=data_dir)
    norm = Normaliser.fit(split.train)
    x, y = norm.inputs(split.train).to(device), norm.targets(split.train).to(device)
    print(f"\n== training throughput (ZARA2 within: {len(x)} training windows, {epochs} epochs, no early stopping, "
          f"best of {repeats}), windows/s")
    print(f"{'network':10s} {'det b32':>9s} {f'det b{large_batch}':>9s} {'het b32':>9s} {'het p=0':>9s} "
          f"{f'ens M={members}':>9s} {'ens cost':>9s} {f'mdn K={DEFAULT_MODES}':>9s} {'mdn cost':>9s} "
          f"{'cvae':>9s} {'cvae cost':>9s}")
    print(f"{'':10s} {'(p 0.2)':>9s} {'(p 0.2)':>9s} {'(p 0.2)':>9s} {'one net':>9s} {'(p 0)':>9s} "
          f"{'x one net':>9s} {'(p 0.2)':>9s} {'cpu x het':>9s} {'(p 0)':>9s} {'cpu x het':>9s}")
    nets = {}
    for arch in ARCHS:  # untimed warm-up: the first calls of a process pay for allocations and thread pools
        train_network(build_network(arch, 8, 12).to(device), x[:256], y[:256], None, None, TrainConfig(epochs=1))
    for arch in ARCHS:
        def single(batch: int, gaussian: bool, dropout: float, arch: str = arch, timed: bool = True):
            def run():
                with torch.random.fork_rng(devices=[]):
                    torch.manual_seed(0)
                    net = build_network(arch, 8, 12, dropout=dropout,
                                        n_outputs=GAUSSIAN_OUTPUTS if gaussian else 2).to(device)
                train_network(net, x, y, None, None, TrainConfig(
                    epochs=epochs, batch_size=batch, patience=epochs, loss="gaussian_nll" if gaussian else "mse"))
                nets[(arch, gaussian, dropout)] = net
            return _best_of(repeats, run) if timed else run

        def ensemble(arch: str = arch):
            group = Ensemble.build(arch, 8, 12, members, 0, dropout=0.0, n_outputs=GAUSSIAN_OUTPUTS).to(device)
            train_ensemble(group, x, y, None, None,
                           TrainConfig(epochs=epochs, batch_size=32, patience=epochs, loss="gaussian_nll"))

        mdn_rank = create_predictor(f"{arch}-mdn").resolved_mdn_rank()

        # the -mdn predictors' recipe: K modes, dropout 0.2, the mixture's NLL, the rank of the predictor's head
        def mdn(arch: str = arch, mdn_rank: int = mdn_rank):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                net = build_mdn(arch, 8, 12, DEFAULT_MODES, mdn_rank, dropout=0.2).to(device)
            train_network(net, x, y, None, None,
                          TrainConfig(epochs=epochs, batch_size=32, patience=epochs, loss="mdn_nll"))

        def cvae():  # lstm-cvae's recipe: no dropout, the ELBO
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                net = TrajectoryCVAE(8, 12, dropout=0.0).to(device)
            train_network(net, x, y, None, None,
                          TrainConfig(epochs=epochs, batch_size=32, patience=epochs, loss="elbo"))

        # the heteroscedastic network at batch 32 and the heads costed against it, in alternation
        paired, paired_cpu = _interleaved_best(repeats, single(32, True, 0.2, timed=False), mdn,
                                               *([cvae] if arch == "lstm" else []))  # the CVAE: the LSTM's only
        times = [single(32, False, 0.2), single(large_batch, False, 0.2), paired[0],
                 single(32, True, 0.0), _best_of(repeats, ensemble), *paired[1:]]
        rates = [len(x) * epochs / t for t in times]
        cells = [f"{r:9.0f}" for r in rates[:5]] + [f"{times[4] / times[3]:9.2f}", f"{rates[5]:9.0f}",
                                                     f"{paired_cpu[1] / paired_cpu[0]:9.2f}"]
        cells += ([f"{rates[6]:9.0f}", f"{paired_cpu[2] / paired_cpu[0]:9.2f}"] if len(times) > 6
                  else [f"{'-':>9s}"] * 2)
        print(f"{arch:10s} " + " ".join(cells), flush=True)
    return nets


# ----------------------------------------------------------------- inference
def _mc_rows(nets: dict, x_test: torch.Tensor, repeats: int) -> None:
    rows_options = (256, 512, 1024, 2048, 4096, len(x_test) * N_PASSES)
    print(f"\n-- MC passes of the point-head networks (N = {N_PASSES}) by rows per network call "
          f"(MC_ROWS_PER_CALL = {MC_ROWS_PER_CALL}), forecasts/s")
    header = " ".join(f"{f'rows {r}':>11s}" for r in rows_options)
    print(f"{'network':10s} {'loop N':>11s} {header}")
    for arch in ARCHS:
        net = nets[(arch, False, 0.2)]

        def loop(net=net):
            generator = torch.Generator(device=x_test.device).manual_seed(0)
            with torch.no_grad():
                for _ in range(N_PASSES):
                    net(x_test, generator)

        cells = [len(x_test) / _best_of(repeats, loop)]
        for rows in rows_options:
            cells.append(len(x_test) / _best_of(repeats, functools.partial(mc_passes, net, x_test, N_PASSES, 0, rows)))
        print(f"{arch:10s} " + " ".join(f"{c:11.0f}" for c in cells))


def _grouped_member_passes(ensemble: Ensemble, x: torch.Tensor) -> np.ndarray:
    """The members' outputs ``(n, M, pred_len, k)`` from one forward grouped over the members (as in training)."""
    members = list(ensemble.members)
    m = len(members)
    params, _ = stack_module_state(members)
    template = _grouped_template(members[0], m)
    per_call = max(1, MC_ROWS_PER_CALL // m)
    outs = []
    with torch.no_grad():
        for start in range(0, len(x), per_call):
            chunk = x[start:start + per_call]
            rows = chunk.unsqueeze(0).expand(m, -1, -1, -1).reshape(-1, *chunk.shape[1:])
            out = functional_call(template, params, (rows,))
            outs.append(out.view(m, len(chunk), *out.shape[1:]).transpose(0, 1))
    return torch.cat(outs).cpu().numpy()


def _member_loop(ens, x: torch.Tensor) -> np.ndarray:
    """The members' outputs ``(n, M, pred_len, k)``, one member after another."""
    return np.stack([_batched(m, x) for m in ens.net_.members], axis=1)


def bench_inference(data_dir: str, device: str, repeats: int, members: int, nets: dict | None) -> None:
    """Forecasts/s of MC dropout, heteroscedastic MC dropout and ensembles on the ZARA2 test windows."""
    split = make_split("zara2", "within", data_dir=data_dir)
    obs = split.test.observed()
    print(f"\n== inference throughput ({len(obs)} ZARA2 test windows, 12 steps, best of {repeats}), forecasts/s")
    if nets is not None:
        x_test = Normaliser.fit(split.train).inputs(split.test).to(device)
        _mc_rows(nets, x_test, repeats)
    train = split.train.subset(np.arange(len(split.train)) < INFERENCE_FIT_WINDOWS)
    print(f"\n-- whole predict calls (N = {N_PASSES} passes, M = {members} members, 100 mixture paths; "
          f"networks fitted for 1 epoch on {len(train)} windows)")
    print(f"{'network':10s} {'-mc':>9s} {'-het-mc':>9s} {'-ens':>9s}   {'ens members: loop / grouped':>28s}")
    with tempfile.TemporaryDirectory(prefix="traj-bench-") as cache_dir:
        for arch in ARCHS:
            cells, fitted = [], {}
            for suffix in ("mc", "het-mc", "ens"):
                overrides = {"epochs": 1, "patience": 1, "mc_samples": N_PASSES, "members": members,
                             "cache_dir": cache_dir, "device": device}
                p = create_predictor(f"{arch}-{suffix}", overrides=overrides).fit(train, split.val)
                fitted[suffix] = p
                cells.append(len(obs) / _best_of(repeats, functools.partial(p.predict, obs, 12, seed=0)))
            ens = fitted["ens"]
            x = ens.normaliser_.inputs(obs).to(ens.device_)
            t_loop = _best_of(repeats, functools.partial(_member_loop, ens, x))
            t_grouped = _best_of(repeats, functools.partial(_grouped_member_passes, ens.net_, x))
            same = np.array_equal(np.stack([_batched(m, x) for m in ens.net_.members], axis=1),
                                  _grouped_member_passes(ens.net_, x))
            print(f"{arch:10s} " + " ".join(f"{c:9.0f}" for c in cells)
                  + f"   {len(obs) / t_loop:12.0f} / {len(obs) / t_grouped:6.0f}"
                  + f" ({'bit-identical' if same else 'rounds differently'})")


# ------------------------------------------------------------------- recipes
def recipes(large_batch: int) -> list[tuple[str, dict]]:
    """The optional faster recipes beside the default: (label, predictor overrides)."""
    return [("batch 32 (default)", {}), (f"batch {large_batch}", {"batch_size": large_batch}),
            ("compile", {"compile": True})]


def bench_recipes(data_dir: str, device: str, archs: list[str], epochs: int, seeds: list[int],
                  large_batch: int) -> None:
    """Speed and accuracy of every recipe, same seeds, ZARA1 within, ``<arch>-mc``."""
    split = make_split("zara1", "within", data_dir=data_dir)
    print(f"\n== recipes: <arch>-mc on ZARA1 within ({len(split.train)} training windows, {len(split.test)} test), "
          f"{epochs} epochs (patience {epochs}), seeds {','.join(map(str, seeds))}: training speed beside accuracy")
    print(f"{'network':10s} {'recipe':20s} {'windows/s':>10s} {'train s':>8s} {'ADE':>6s} {'FDE':>6s} {'cov95':>6s}")
    with tempfile.TemporaryDirectory(prefix="traj-bench-") as cache_dir:
        for arch in archs:
            for label, overrides in recipes(large_batch):
                speed, wall, scores = [], [], []
                for seed in seeds:
                    cache.clear_memory_cache()
                    p = create_predictor(f"{arch}-mc", overrides={
                        "epochs": epochs, "patience": epochs, "seed": seed, "cache_dir": cache_dir, "retrain": True,
                        "device": device, **overrides})
                    result = evaluate(p, split, seed=seed)
                    if result.status != "ok":
                        raise SystemExit(f"{arch}-mc with {label} failed: {result.error}")
                    info = result.fit_info
                    speed.append(info["n_train"] * info["epochs_run"] / info["train_seconds"])
                    wall.append(info["train_seconds"])
                    scores.append([float(np.mean(result.per_window[k])) for k in ("ade", "fde", "coverage_95")])
                ade, fde, cov = np.mean(scores, axis=0)
                print(f"{arch:10s} {label:20s} {np.mean(speed):10.0f} {np.mean(wall):8.1f} {ade:6.3f} {fde:6.3f} "
                      f"{cov:6.1f}", flush=True)


# --------------------------------------------------------------- full recipe
def full_run(data_dir: str, cache_dir: str, label: str, device: str) -> dict:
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
            predictor = create_predictor(name, overrides={"cache_dir": cache_dir, "device": device})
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
    parser.add_argument("--device", default="cpu", help="cpu (default) or cuda: where the networks run")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--large-batch", type=int, default=256, help="the larger training batch (default 256)")
    parser.add_argument("--epochs", type=int, default=2, help="epochs per throughput measurement (default 2)")
    parser.add_argument("--repeats", type=int, default=2, help="repeats per throughput measurement (default 2)")
    parser.add_argument("--members", type=int, default=5, help="ensemble members (default 5)")
    parser.add_argument("--recipe-archs", default=",".join(ARCHS), help="architectures of the recipe comparison")
    parser.add_argument("--recipe-epochs", type=int, default=10,
                        help="training epochs per recipe (default 10, the --quick budget)")
    parser.add_argument("--recipe-seeds", default="0", help="comma-separated seeds of the recipes (default 0)")
    parser.add_argument("--skip-throughput", action="store_true", help="no training-throughput measurements")
    parser.add_argument("--skip-inference", action="store_true", help="no inference-throughput measurements")
    parser.add_argument("--skip-recipes", action="store_true", help="no recipe comparison")
    parser.add_argument("--skip-full", action="store_true", help="no full-recipe run")
    parser.add_argument("--progress", action="store_true", help="print each training epoch (phase and losses)")
    args = parser.parse_args(argv)
    if args.device not in ("cpu", "cuda"):
        parser.error(f"--device must be cpu or cuda, got {args.device!r}")
    try:
        device = resolve_device(args.device, "--device")
    except ConfigError as exc:
        parser.error(str(exc))
    torch.set_num_threads(args.threads)
    with phase_reporter(_print_epoch if args.progress else None):
        return _run(args, device)


def _print_epoch(phase: Phase) -> None:
    if phase.name == "training" and phase.step is not None:
        print(f"    {describe_phase(phase)}", flush=True)


def _run(args: argparse.Namespace, device: str) -> int:
    print(f"torch {torch.__version__}, device {device}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs")
    nets = None
    if not args.skip_throughput:
        nets = bench_training(args.data_dir, device, args.large_batch, args.epochs, args.repeats, args.members)
    if not args.skip_inference:
        bench_inference(args.data_dir, device, args.repeats, args.members, nets)
    if not args.skip_recipes:
        archs = [a.strip() for a in args.recipe_archs.split(",") if a.strip()]
        seeds = [int(s) for s in args.recipe_seeds.split(",") if s.strip()]
        bench_recipes(args.data_dir, device, archs, args.recipe_epochs, seeds, args.large_batch)
    if not args.skip_full:
        print("\n== full recipe, six variants x ETH, ZARA1, ZARA2 (within)")
        with tempfile.TemporaryDirectory(prefix="traj-bench-") as cache_dir:
            cache.clear_memory_cache()
            cold = full_run(args.data_dir, cache_dir, "cold cache", device)
            cache.clear_memory_cache()  # a later process starts with an empty memory cache
            warm = full_run(args.data_dir, cache_dir, "warm cache", device)
        print(f"\ntargets: cold < 300 s -> {cold['wall']:.1f} s; warm < 30 s -> {warm['wall']:.1f} s")
        print_scores(cold["scores"])
        same = all(cold["scores"][n] == warm["scores"][n] for n in VARIANTS)
        print(f"warm run reproduces the cold run's scores exactly: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
