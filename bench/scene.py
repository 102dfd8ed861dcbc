"""What the scene context costs ``compare``: neighbours per split, scene metrics per job, strata per split.

Usage::

    python bench/scene.py --data-dir /path/to/eth_ucy [--splits eth:within,zara1:within,zara2:within,zara1:loo]

Prints, per split: the seconds to make it without and with neighbours (train,
validation and test windows, 10 slots a window, as every job does), the
seconds to score a ``kalman-cv`` forecast (quick budgets) with the trajectory
metrics alone and with the scene metrics too, and the seconds to compute the
strata of ``compare --by category,difficulty`` (the Kalman reference
included). Wall times of one run each; on a busy machine they are noisy.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.data.protocols import make_split  # noqa: E402
from toolkit.predictors.registry import create_predictor  # noqa: E402
from toolkit.scoring.evaluate import score_forecast  # noqa: E402
from toolkit.scoring.strata import window_strata  # noqa: E402

SPLITS = "eth:within,zara1:within,zara2:within,zara1:loo"


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=os.environ.get("TRAJ_DATA_DIR"),
                        help="ETH/UCY directory (default: $TRAJ_DATA_DIR)")
    parser.add_argument("--splits", default=SPLITS, help=f"dataset:protocol, comma-separated (default {SPLITS})")
    args = parser.parse_args(argv)
    if not args.data_dir:
        parser.error("--data-dir is required when TRAJ_DATA_DIR is not set")
    print(f"{'split':<14} {'windows':>7} {'split s':>8} {'+nb s':>7} {'score s':>8} {'+scene s':>9} {'strata s':>9}")
    for item in args.splits.split(","):
        dataset, protocol = item.split(":")
        make_split(dataset, protocol, data_dir=args.data_dir)  # parse the files once, outside the timings
        _, plain_s = _timed(functools.partial(make_split, dataset, protocol, data_dir=args.data_dir))
        split, nb_s = _timed(functools.partial(make_split, dataset, protocol, data_dir=args.data_dir, neighbours=True))
        kalman = create_predictor("kalman-cv", quick=True).fit(split.train, split.val)
        forecast = kalman.predict(split.test.observed(), split.test.pred_len, seed=0)
        _, score_s = _timed(functools.partial(score_forecast, forecast, split.test.future))
        _, scene_s = _timed(functools.partial(score_forecast, forecast, split.test))
        _, strata_s = _timed(functools.partial(window_strata, split, ("category", "difficulty")))
        n = len(split.train) + len(split.val) + len(split.test)
        print(f"{item:<14} {n:>7} {plain_s:>8.2f} {nb_s:>7.2f} {score_s:>8.2f} {scene_s:>9.2f} {strata_s:>9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
