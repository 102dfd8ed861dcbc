"""Fit and predict time of the classical baselines on the largest leave-one-out test scene.

Usage::

    python bench/baselines.py --data-dir /path/to/eth_ucy [--dataset univ] [--quick]

Prints, per predictor, the fit seconds, the predict seconds and the test
windows forecast per second, on ``make_split(dataset, "loo")``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from toolkit.data.protocols import make_split  # noqa: E402
from toolkit.predictors.registry import create_predictor  # noqa: E402

PREDICTORS = ("cv", "kalman-cv", "kalman-imm", "gp-time", "gp-regression")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=os.environ.get("TRAJ_DATA_DIR"),
                        help="ETH/UCY directory (default: $TRAJ_DATA_DIR)")
    parser.add_argument("--dataset", default="univ", help="test scene of the loo split (default: univ)")
    parser.add_argument("--predictors", default=",".join(PREDICTORS), help="comma-separated names")
    parser.add_argument("--quick", action="store_true", help="use each predictor's quick_params")
    args = parser.parse_args(argv)
    if not args.data_dir:
        parser.error("--data-dir is required when TRAJ_DATA_DIR is not set")

    split = make_split(args.dataset, "loo", data_dir=args.data_dir)
    counts = split.counts()
    print(f"{args.dataset} loo: {counts['train']} train, {counts['val']} val, {counts['test']} test windows")
    obs = split.test.observed()
    horizon = split.test.pred_len
    header = f"{'predictor':<15}{'fit s':>9}{'predict s':>11}{'windows/s':>12}{'ADE m':>8}"
    print(header)
    print("-" * len(header))
    for name in args.predictors.split(","):
        model = create_predictor(name.strip(), quick=args.quick)
        start = time.perf_counter()
        model.fit(split.train, split.val)
        fit_s = time.perf_counter() - start
        start = time.perf_counter()
        forecast = model.predict(obs, horizon, seed=0)
        predict_s = time.perf_counter() - start
        ade = float(np.linalg.norm(forecast.mean - split.test.future, axis=-1).mean())
        rate = len(obs) / predict_s if predict_s > 0 else float("inf")
        print(f"{name:<15}{fit_s:>9.2f}{predict_s:>11.2f}{rate:>12.0f}{ade:>8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
