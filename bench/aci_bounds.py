"""What ACI's long-run guarantee costs on the benchmark's test streams: the clipped update (finite regions, as
``+aci`` runs) against Gibbs & Candes' unclipped one (the whole plane below the finest level) and against
one clipped step per arrival frame.

For each predictor and leave-one-scene-out split it fits the predictor on the
training scenes (networks come from the model cache when their recipe was
trained before: point ``TRAJ_CACHE_DIR`` at it), scores the validation and
test windows (squared Mahalanobis distance per step, as ``+aci`` does) and
replays the delayed-feedback ACI of :func:`toolkit.predictors.online.delayed_aci_thresholds`
on the test stream three times: clipped (``unbounded=False``, what ``+aci``
forecasts with), unclipped (``unbounded=True``), and clipped with one step
per arrival frame (``update="frame"``, ``+aci``'s ``update`` parameter). It
prints the 95 % coverage of each, the share of window-steps whose region is the whole plane
(unclipped) or is the largest known score (clipped: ``alpha_t`` finer than the known
scores resolve), and the windows per
forecast frame (how batched the feedback is).

Usage::

    python bench/aci_bounds.py [--predictors kalman-cv,kalman-adaptive] [--scenes eth,hotel,univ,zara1,zara2]
                               [--params '{"speed_norm": true}'] [--quick] [--gamma 0.01] [--window 100]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.data.protocols import make_split  # noqa: E402
from toolkit.metrics.coverage import mahalanobis_sq  # noqa: E402
from toolkit.predictors.online import DEFAULT_GAMMA, DEFAULT_WINDOW, delayed_aci_thresholds, stream_schedule  # noqa: E402
from toolkit.predictors.registry import create_predictor  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--predictors", default="kalman-cv,kalman-adaptive")
    parser.add_argument("--scenes", default="eth,hotel,univ,zara1,zara2")
    parser.add_argument("--params", default="{}", help="JSON overrides for every predictor (e.g. speed_norm)")
    parser.add_argument("--quick", action="store_true", help="small training budgets")
    parser.add_argument("--gamma", type=float, default=DEFAULT_GAMMA)
    parser.add_argument("--window", type=int, default=DEFAULT_WINDOW)
    parser.add_argument("--coverage", type=float, default=0.95)
    args = parser.parse_args(argv)
    overrides = json.loads(args.params)
    print(f"delayed ACI, gamma {args.gamma}, {args.window} known scores per step, target {100 * args.coverage:.0f} %")
    head = (f"{'scene':6} {'predictor':18} {'windows':>7} {'per frame':>9} {'clipped':>8} {'top':>6} "
            f"{'unclipped':>9} {'plane':>6} {'per frame':>9} {'seconds':>7}")
    print(head)
    print("-" * len(head))
    for scene in args.scenes.split(","):
        split = make_split(scene, "loo")
        test, val = split.test, split.val
        schedule = stream_schedule(test)
        _, per_frame = np.unique(np.stack([schedule.file_rank, schedule.forecast_time]), axis=1, return_counts=True)
        for name in args.predictors.split(","):
            t0 = time.perf_counter()
            predictor = create_predictor(name, quick=args.quick, overrides=overrides)
            predictor.fit(split.train, val)
            horizon = test.pred_len
            scores = mahalanobis_sq(predictor.predict(test.observed(), horizon, seed=0), test.future)
            calibration = mahalanobis_sq(predictor.predict(val.observed(), horizon, seed=0), val.future)
            clipped, alphas = delayed_aci_thresholds(scores, calibration, schedule, coverage=args.coverage,
                                                     gamma=args.gamma, window=args.window)
            unbounded, _ = delayed_aci_thresholds(scores, calibration, schedule, coverage=args.coverage,
                                                  gamma=args.gamma, window=args.window, unbounded=True)
            frame, _ = delayed_aci_thresholds(scores, calibration, schedule, coverage=args.coverage,
                                              gamma=args.gamma, window=args.window, update="frame")
            known = min(args.window, len(calibration)) if args.window else len(calibration)
            at_top = np.ceil((1 - alphas) * (known + 1)) > known
            print(f"{scene:6} {name:18} {len(test):7d} {per_frame.mean():9.1f} "
                  f"{100 * np.mean(scores <= clipped):7.1f}% {100 * np.mean(at_top):5.1f}% "
                  f"{100 * np.mean(scores <= unbounded):8.1f}% {100 * np.mean(np.isinf(unbounded)):5.1f}% "
                  f"{100 * np.mean(scores <= frame):8.1f}% "
                  f"{time.perf_counter() - t0:7.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
