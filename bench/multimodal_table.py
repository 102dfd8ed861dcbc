"""Multimodal contenders: the leave-one-scene-out table of sampled and mixture forecasters beside the reference rows.

Runs ``compare --protocol loo`` on the five scenes at the paper recipe (the
predictors' own budgets; ``--quick`` for a fast look) for

* the reference rows ``cv``, ``kalman-cv``, ``cnn-mc+conformal`` and ``lstm-ens``;
* the multimodal rows: ``cv-sampler``, the mixture-density heads
  ``lstm-mdn``, ``cnn-mdn``, ``cnn-lstm-mdn`` and the conditional VAE
  ``lstm-cvae`` (each only if registered), and the same rows recalibrated
  by split conformal regions on the validation windows (``+conformal``; a
  mixture stays a mixture, :func:`toolkit.predictors.recalibration.scale_forecast`),
  whose trained models are the plain rows';

then, under the constant-velocity repository's window rule (``--windows
cvm``), ``cv`` and ``cv-sampler`` per scene, to set beside that repository's
printed OUR and OUR-S numbers.

It prints per row the mean ADE/FDE, best-of-20 (``min_ade_20``,
``min_fde_20``), KDE-NLL, the Gaussian NLL and the mixture's exact NLL where
a density exists, 95 % coverage (mean and worst scene) and the training time
summed over the five scenes; then per scene the multimodal rows' best of 20,
95 % coverage and 95 % HDR coverage, with the number of scenes whose
coverage lies in [90, 97] %; then the ``cvm`` rows per scene; then the CPU
time of the run.

Two coverages: ``coverage_95`` is the leaderboard's, the share of steps whose
truth lies in the 95 % ellipse of the forecast's moment Gaussian; ``hdr95``
is the share inside the 95 % highest-density region of the forecast's paths
(their Gaussian KDE per step: the ``sample_2d`` calibration curve behind
``mace_sample_2d`` at level 0.95, read from the job records), which follows
the modes of a multimodal forecast where one ellipse cannot.

The run is resumable: finished jobs are kept in ``<out>.runs/store`` and a
rerun of the same command computes only what is missing (``--fresh``
recomputes); ``--print-only`` prints the tables of ``--out``'s CSV again. The
paper recipe took 2 h wall (3.5 CPU-hours) on two cores::

    nohup python bench/multimodal_table.py --out results/multimodal/leaderboard.csv > multimodal.log 2>&1 &
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import run_resumable_table  # noqa: E402
from toolkit.experiments.compare import CompareConfig  # noqa: E402
from toolkit.predictors.registry import registered_predictors  # noqa: E402

SCENES = ["eth", "hotel", "univ", "zara1", "zara2"]
REFERENCE = ["cv", "kalman-cv", "cnn-mc+conformal", "lstm-ens"]
MULTIMODAL = ["cv-sampler", "lstm-mdn", "cnn-mdn", "cnn-lstm-mdn", "lstm-cvae"]
CALIBRATED = ["lstm-mdn+conformal", "cnn-mdn+conformal", "cnn-lstm-mdn+conformal", "lstm-cvae+conformal"]
#: The band of 95 % coverage a calibrated row is to keep on a scene (in %).
COVERAGE_BAND = (90.0, 97.0)
#: The constant-velocity repository's printed OUR (ADE/FDE) per scene and its OUR-S means (best of 20).
CVM_PRINTED = {"eth": (0.585, 1.159), "hotel": (0.278, 0.512), "univ": (0.466, 1.026),
               "zara1": (0.346, 0.764), "zara2": (0.314, 0.695), "mean": (0.398, 0.831)}
OUR_S_PRINTED = (0.289, 0.562)


def available(names: list[str]) -> list[str]:
    known = set(registered_predictors())
    return [n for n in names if n.split("+")[0] in known]


def configs(quick: bool) -> list[CompareConfig]:
    loo = CompareConfig(datasets=SCENES, predictors=available(REFERENCE + MULTIMODAL + CALIBRATED),
                        protocol="loo",
                        quick=quick, tags={"windows_rule": "sgan"})
    cvm = CompareConfig(datasets=SCENES, predictors=available(["cv", "cv-sampler"]), protocol="loo",
                        quick=quick, windows="cvm", tags={"windows_rule": "cvm"})
    return [loo, cvm]


def _num(row: dict, key: str) -> float:
    value = row.get(key)
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _f(value: float, digits: int = 3) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def train_seconds(row: dict) -> float:
    info = row.get("fit_info")
    if isinstance(info, str):
        try:
            info = json.loads(info)
        except ValueError:
            info = None
    if isinstance(info, dict) and isinstance(info.get("train_seconds"), (int, float)):
        return float(info["train_seconds"])
    return _num(row, "fit_seconds")


def hdr_coverage(records: list) -> dict[tuple[str, str, str], float]:
    """95 % HDR coverage (%) per (window rule, predictor, dataset) of job records: the mean over test windows of
    the ``sample_2d`` calibration curve at level 0.95 (KDE highest-density regions of the forecast's paths,
    :func:`toolkit.metrics.calibration.sample_region_coverage`)."""
    import numpy as np

    from toolkit.metrics.calibration import NOMINAL_LEVELS

    level = int(np.flatnonzero(np.isclose(NOMINAL_LEVELS, 0.95))[0])
    out: dict[tuple[str, str, str], float] = {}
    for r in records:
        name = r.metric_arrays.get("mace_sample_2d")
        if r.status == "ok" and name in r.arrays:
            covered = r.arrays[name][:, level]
            out[(r.tags.get("windows_rule", ""), r.predictor, r.dataset)] = float(100.0 * covered.mean())
    return out


def stored_records(out: Path) -> list:
    """The job records in the results store of the run whose leaderboard is ``out``."""
    from toolkit.results.layout import RunDirectory
    from toolkit.results.store import ResultStore

    store = ResultStore(RunDirectory(out).store)
    return [r for r in (store.get(k) for k in store.keys()) if r is not None]


def print_tables(rows: list[dict], hdr: dict[tuple[str, str, str], float] | None = None) -> None:
    hdr = hdr or {}
    by_key: dict[tuple[str, str], dict[str, dict]] = {}
    for r in rows:
        by_key.setdefault((r.get("windows_rule", ""), r["predictor"]), {})[r["dataset"]] = r
    cols = [("ade", "ADE"), ("fde", "FDE"), ("min_ade_20", "mADE20"), ("min_fde_20", "mFDE20"),
            ("kde_nll", "KDE-NLL"), ("nll", "NLL"), ("mixture_nll", "mixNLL"), ("coverage_95", "cov95"),
            ("coverage_95_worst", "worst")]
    head = f"{'predictor':22} " + " ".join(f"{label:>8}" for _, label in cols) + f" {'hdr95':>8} {'train s':>8}"
    print("LOO, paper windows (sgan), five scenes: mean rows")
    print(head)
    print("-" * len(head))
    for (rule, predictor), per in by_key.items():
        if rule != "sgan":
            continue
        mean = per.get("mean", {})
        if mean.get("status") not in (None, "ok"):
            print(f"{predictor:22} failed: {mean.get('error', '')}")
            continue
        train = sum(train_seconds(per[s]) for s in SCENES if s in per)
        scenes_hdr = [hdr.get((rule, predictor, s), math.nan) for s in SCENES]
        mean_hdr = sum(scenes_hdr) / len(scenes_hdr)
        print(f"{predictor:22} " + " ".join(f"{_f(_num(mean, k)):>8}" for k, _ in cols)
              + f" {_f(mean_hdr):>8} {train:8.0f}")
    print(f"\nLOO, paper windows, per scene: min_ade_20 / min_fde_20; coverage_95 / hdr95 (%); scenes in "
          f"[{COVERAGE_BAND[0]:g}, {COVERAGE_BAND[1]:g}] by coverage_95 / by hdr95")
    head = f"{'predictor':22} " + " ".join(f"{scene:>24}" for scene in SCENES) + f" {'in band':>8}"
    print(head)
    print("-" * len(head))
    for (rule, predictor), per in by_key.items():
        if rule != "sgan" or predictor not in MULTIMODAL + CALIBRATED:
            continue
        cells, inside, inside_hdr = [], 0, 0
        for scene in SCENES:
            r = per.get(scene, {})
            cov, region = _num(r, "coverage_95"), hdr.get((rule, predictor, scene), math.nan)
            inside += COVERAGE_BAND[0] <= cov <= COVERAGE_BAND[1]
            inside_hdr += COVERAGE_BAND[0] <= region <= COVERAGE_BAND[1]
            cells.append(f"{_f(_num(r, 'min_ade_20'))}/{_f(_num(r, 'min_fde_20'))}; {_f(cov, 1):>4}/{_f(region, 1):>4}")
        print(f"{predictor:22} " + " ".join(f"{c:>24}" for c in cells) + f" {inside:>4d}/{inside_hdr:<3d}")
    print("\nLOO, constant-velocity repository's windows (cvm): ADE / FDE (cv); cv-sampler's best of 20: ADE / FDE "
          "with the FDE's path chosen by its own FDE as that repository does (min_ade_20 / min_fde_ind_20), and "
          "the FDE of the best-ADE path (min_fde_20)")
    head = f"{'scene':8} {'cv':>15} {'printed OUR':>15} {'cv-sampler':>15} {'min_fde_20':>10}"
    print(head)
    print("-" * len(head))
    cv, sampler = by_key.get(("cvm", "cv"), {}), by_key.get(("cvm", "cv-sampler"), {})
    for scene in SCENES + ["mean"]:
        a, b = cv.get(scene, {}), sampler.get(scene, {})
        printed = CVM_PRINTED[scene]
        print(f"{scene:8} {_f(_num(a, 'ade')):>7}/{_f(_num(a, 'fde')):<7} {printed[0]:>7.3f}/{printed[1]:<7.3f} "
              f"{_f(_num(b, 'min_ade_20')):>7}/{_f(_num(b, 'min_fde_ind_20')):<7} {_f(_num(b, 'min_fde_20')):>10}")
    print(f"(printed OUR-S, best of 20, mean over scenes: {OUR_S_PRINTED[0]:.3f}/{OUR_S_PRINTED[1]:.3f})")


def read_rows(path: Path) -> list[dict]:
    """The rows of a leaderboard CSV this script wrote (to print its tables again: ``--print-only``)."""
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/multimodal/leaderboard.csv"))
    parser.add_argument("--quick", action="store_true", help="small budgets for a fast look")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--fresh", action="store_true", help="recompute finished jobs")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch and BLAS threads per worker (default: the cores shared among the workers; "
                             "1 beside other work on the machine)")
    parser.add_argument("--bootstrap", type=int, default=0, help="bootstrap resamples (default 0: no intervals)")
    parser.add_argument("--print-only", action="store_true", help="print the tables of --out's CSV, run nothing")
    args = parser.parse_args(argv)
    if args.print_only:
        if not args.out.is_file():
            print(f"error: no leaderboard at {args.out}: run without --print-only first", file=sys.stderr)
            return 2
        print_tables(read_rows(args.out), hdr_coverage(stored_records(args.out)))
        return 0
    output, line = run_resumable_table(configs(args.quick), args.out, jobs=args.jobs, fresh=args.fresh,
                                       bootstrap=args.bootstrap, threads=args.threads)
    print_tables(output.rows, hdr_coverage(output.summary.records))
    print("\n" + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
