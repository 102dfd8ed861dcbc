"""Cost of a deep ensemble: one Gaussian-head network against the vectorised ensemble of M of them.

Usage::

    python bench/ensemble.py [--data-dir DIR] [--members 5] [--epochs 3] [--threads 1] [--repeats 2]

Prints, for each architecture, the training throughput in windows per second
(a window counts once, however many members it trains) of one network
trained by :func:`bayes.training.train_network` and of the ensemble trained by
:func:`bayes.ensemble.train_ensemble`, and the cost ratio: ensemble time over
one network's time (``M`` would be the cost of training the members one by
one). ZARA2 ``within`` training windows, batch 32, Gaussian NLL, no dropout,
no early stopping.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import best_of  # noqa: E402
from bayes.ensemble import Ensemble, train_ensemble  # noqa: E402
from bayes.models import GAUSSIAN_OUTPUTS, build_network  # noqa: E402
from bayes.training import Normaliser, TrainConfig, train_network  # noqa: E402
from toolkit.data.protocols import make_split  # noqa: E402
from toolkit.progress import set_quiet  # noqa: E402

ARCHS = ("lstm", "cnn", "cnn-lstm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=os.environ.get("TRAJ_DATA_DIR"))
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    set_quiet(True)
    split = make_split("zara2", "within", data_dir=args.data_dir)
    norm = Normaliser.fit(split.train)
    x, y = norm.inputs(split.train), norm.targets(split.train)
    config = TrainConfig(epochs=args.epochs, patience=args.epochs, batch_size=32, loss="gaussian_nll")
    print(f"== training throughput, ZARA2 within: {len(x)} windows, {args.epochs} epochs, batch 32, "
          f"{args.threads} thread(s), best of {args.repeats}")
    print(f"{'network':10s} {'one net':>10s} {f'ensemble M={args.members}':>14s} {'cost ratio':>11s}   (windows/s)")
    for arch in ARCHS:
        def one():
            torch.manual_seed(0)
            train_network(build_network(arch, 8, 12, dropout=0.0, n_outputs=GAUSSIAN_OUTPUTS), x, y, None, None,
                          config)

        def ensemble():
            members = Ensemble.build(arch, 8, 12, args.members, 0, dropout=0.0, n_outputs=GAUSSIAN_OUTPUTS)
            train_ensemble(members, x, y, None, None, config)

        t_one, t_ens = best_of(args.repeats, one), best_of(args.repeats, ensemble)
        rate_one, rate_ens = len(x) * args.epochs / t_one, len(x) * args.epochs / t_ens
        print(f"{arch:10s} {rate_one:10.0f} {rate_ens:14.0f} {t_ens / t_one:11.2f}")


if __name__ == "__main__":
    main()
