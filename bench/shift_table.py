"""Calibration under scene shift: the leave-one-scene-out table of speed-normalised and online-recalibrated rows.

Runs ``compare --protocol loo`` on the five scenes at the paper recipe (the
predictors' own budgets; ``--quick`` for a fast look) for reference rows and
the rows that address the step-length shift of ETH: networks with
``speed_norm`` (with and without ``cv_residual``) and the online
recalibration ``+aci`` beside the offline ``+conformal``. A variant's
parameters go to every predictor of its configuration that takes them and
label its rows (leaderboard tag columns), so one CSV holds them all. Then it
prints, per row: mean ADE/FDE, 95 % coverage per scene, the worst scene's
coverage, the rolling coverage's minimum on ETH and the mean NLL, with the
CPU time of the run.

The run is resumable: finished jobs are kept in ``<out>.runs/store`` and a
rerun of the same command computes only what is missing (``--keep`` is the
default; ``--fresh`` recomputes). It takes hours at the paper recipe on two
cores; start it in the background::

    nohup python bench/shift_table.py --out results/shift/leaderboard.csv > shift.log 2>&1 &

``--only NAME,...`` limits the run to some of the variants below (``base``,
``cv_residual``, ``speed_norm``, ``speed_norm+cv_residual``, and each of them
with ``/frame``: its ``+aci`` rows with one ACI step per arrival frame,
``update="frame"``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import run_resumable_table  # noqa: E402
from toolkit.experiments.compare import CompareConfig  # noqa: E402

SCENES = ["eth", "hotel", "univ", "zara1", "zara2"]

#: (variant, predictor parameters, predictors): the reference rows first, then the rows against the shift.
VARIANTS: list[tuple[str, dict, list[str]]] = [
    ("base", {}, ["cv", "kalman-adaptive", "kalman-adaptive+conformal", "kalman-adaptive+aci",
                  "kalman-adaptive+conformal-speed", "lstm-het-mc", "lstm-het-mc+aci", "cnn-ens",
                  "cnn-ens+conformal", "cnn-ens+aci"]),
    ("cv_residual", {"cv_residual": True}, ["lstm-het-mc", "lstm-het-mc+conformal", "lstm-het-mc+aci"]),
    ("speed_norm+cv_residual", {"speed_norm": True, "cv_residual": True},
     ["lstm-het-mc", "lstm-het-mc+conformal", "lstm-het-mc+aci", "cnn-het", "cnn-het+aci"]),
    ("speed_norm", {"speed_norm": True},
     ["lstm-het-mc", "lstm-het-mc+aci", "cnn-het", "cnn-het+conformal", "cnn-het+aci", "cnn-ens",
      "cnn-ens+conformal", "cnn-ens+aci"]),
    # the online rows again with one ACI step per arrival frame (the models are those above, from the cache)
    ("base/frame", {"update": "frame"}, ["kalman-adaptive+aci", "lstm-het-mc+aci", "cnn-ens+aci"]),
    ("cv_residual/frame", {"cv_residual": True, "update": "frame"}, ["lstm-het-mc+aci"]),
    ("speed_norm+cv_residual/frame", {"speed_norm": True, "cv_residual": True, "update": "frame"},
     ["lstm-het-mc+aci", "cnn-het+aci"]),
    ("speed_norm/frame", {"speed_norm": True, "update": "frame"}, ["lstm-het-mc+aci", "cnn-het+aci", "cnn-ens+aci"]),
]


def configs(only: set[str] | None, quick: bool) -> list[CompareConfig]:
    out = []
    for name, params, predictors in VARIANTS:
        if only and name not in only:
            continue
        tags = {"variant": name}
        out.append(CompareConfig(datasets=SCENES, predictors=predictors, protocol="loo", quick=quick,
                                 overrides=dict(params), tags=tags))
    return out


def _f(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def print_table(rows: list[dict]) -> None:
    by_key: dict[tuple[str, str], dict[str, dict]] = {}
    for r in rows:
        by_key.setdefault((r.get("variant", ""), r["predictor"]), {})[r["dataset"]] = r
    head = (f"{'variant':30} {'predictor':32} {'ADE':>6} {'FDE':>6} "
            + " ".join(f"{s:>6}" for s in SCENES) + f" {'worst':>6} {'ETHmin':>6} {'NLL':>7}")
    print(head)
    print("-" * len(head))
    for (variant, predictor), per in by_key.items():
        mean = per.get("mean", {})
        if mean.get("status") not in (None, "ok"):
            print(f"{variant:30} {predictor:32} failed: {mean.get('error', '')}")
            continue
        covs = " ".join(f"{_f(per.get(s, {}).get('coverage_95'), 1):>6}" for s in SCENES)
        eth_min = per.get("eth", {}).get("coverage_95_rolling_min")
        print(f"{variant:30} {predictor:32} {_f(mean.get('ade')):>6} {_f(mean.get('fde')):>6} {covs} "
              f"{_f(mean.get('coverage_95_worst'), 1):>6} {_f(eth_min, 1):>6} {_f(mean.get('nll')):>7}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/shift/leaderboard.csv"))
    parser.add_argument("--only", default="", help="comma-separated variants (default: all)")
    parser.add_argument("--quick", action="store_true", help="small budgets for a fast look")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--fresh", action="store_true", help="recompute finished jobs")
    parser.add_argument("--bootstrap", type=int, default=0, help="bootstrap resamples (default 0: no intervals)")
    args = parser.parse_args(argv)
    only = {v for v in args.only.split(",") if v} or None
    unknown = (only or set()) - {v[0] for v in VARIANTS}
    if unknown:
        parser.error(f"unknown variant(s): {', '.join(sorted(unknown))}")
    output, line = run_resumable_table(configs(only, args.quick), args.out, jobs=args.jobs, fresh=args.fresh,
                                       bootstrap=args.bootstrap)
    print_table(output.rows)
    print("\n" + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
