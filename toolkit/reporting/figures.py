"""Figures from saved results, without retraining.

A leaderboard ``<out>.csv`` written by ``compare``, ``sweep`` or
``reproduce`` has its job records under ``<out stem>.runs/``
(:class:`toolkit.results.layout.RunDirectory`); each record keeps the
forecasts of a few test windows (the first ones, the most uncertain, the most
wrong), the mean covariance per step, and per-window calibration curves
(read through :mod:`toolkit.results.result`). This module reads them back and
draws :mod:`toolkit.reporting.plots` figures.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.choices import FIGURE_KINDS
from toolkit.errors import ConfigError, DataMissingError, did_you_mean
from toolkit.metrics.calibration import NOMINAL_LEVELS
from toolkit.names import named_file
from toolkit.reporting import plots
from toolkit.reporting.modes import assign_modes
from toolkit.reporting.plots import FigureOptions
from toolkit.results.aggregate import (
    AggregateOptions,
    GroupValues,
    aggregate_jobs,
)
from toolkit.results.layout import RunDirectory
from toolkit.results.leaderboard import read_csv
from toolkit.results.result import (
    JobResult,
    Showcase,
    mean_covariance,
    rank_counts,
    showcase,
)
from toolkit.results.shift import ROLLING_METRIC, ROLLING_WINDOWS, RollingCurve, rolling_curve
from toolkit.results.store import ResultStore
from toolkit.scoring.strata import STRATIFICATIONS, STRATUM_COLUMN, partition_names, stratum_names

__all__ = ["SavedRun", "load_run", "window_figure", "mode_figure", "MODE_WINDOWS",
           "covariance_figure", "reliability_figure", "rank_figure",
           "step_figure", "sweep_figures", "strata_figure", "strata_figures", "ROLLING_FAMILY",
           "rolling_families", "rolling_figure", "rolling_figures", "all_figures", "draw_figures",
           "kept_kinds", "FIGURE_KINDS", "RELIABILITY_METRIC", "STRATA_METRICS"]

log = logging.getLogger(__name__)

_KIND_TEXT = {"first": "one of the first", "uncertain": "among the most uncertain", "wrong": "among the most wrong"}
_SWEEP_AXES = {"horizon": r"prediction horizon $T_f$ (s)", "pred_len": "predicted steps (0.4 s each)",
               "dropout": "dropout probability p", "mc_samples": "MC passes N", "inference_dropout":
               "inference dropout probability p"}


#: The metrics of the figures per stratum (``compare --by``).
STRATA_METRICS = ("ade", "coverage_95")
_STRATA_TEXT = {"category": "trajectory category (Trajnet++; sub-types of interacting overlap)",
                "difficulty": "difficulty tier (tertiles of the Kalman filter's FDE)",
                "speed": "observed-speed quintile (of the scene's test windows)"}

#: The calibration metric whose coverage curve the reliability diagram shows by default (Gaussian 2-D ellipses).
RELIABILITY_METRIC = "mace_2d"


@dataclass
class SavedRun:
    """The rows of a leaderboard and the job results behind them."""

    csv: Path
    rows: list[dict[str, Any]]
    records: list[JobResult]
    values: dict[tuple, GroupValues]

    def records_of(self, dataset: str, predictor: str) -> list[JobResult]:
        """Successful records of one (dataset, predictor), in grid order."""
        return [r for r in self.records if r.status == "ok" and r.dataset == dataset and r.predictor == predictor]

    def datasets(self) -> list[str]:
        return list(dict.fromkeys(j.dataset for j in self.records))

    def predictors(self) -> list[str]:
        return list(dict.fromkeys(j.predictor for j in self.records))

    def styles(self) -> dict[str, plots.PredictorStyle]:
        """A style per predictor of the run (:func:`toolkit.reporting.plots.predictor_styles`), the same in
        every figure of it."""
        names = [*self.predictors(), *(str(r["predictor"]) for r in self.rows if r.get("predictor"))]
        return plots.predictor_styles(names)

    def setting(self, dataset: str) -> str:
        """Dataset and protocol for figure titles: ``"eth (within)"``, ``"zara1 (random, LEAKY)"``."""
        protocols = list(dict.fromkeys(j.protocol for j in self.records if j.dataset == dataset))
        leaky = any(bool(j.fact("leaky")) for j in self.records if j.dataset == dataset)
        return f"{dataset} ({', '.join(protocols) or 'unknown protocol'}{', LEAKY' if leaky else ''})"


def load_run(csv_path: str | Path) -> SavedRun:
    """Read a leaderboard and its stored job records.

    Raises
    ------
    DataMissingError
        When the CSV or its run directory is missing.
    """
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise DataMissingError(f"no leaderboard at {csv_path}: run 'compare', 'sweep' or 'reproduce' with --out first")
    paths = RunDirectory(csv_path)
    store = ResultStore(paths.store)
    records = [r for r in (store.get(k) for k in paths.read_manifest()) if r is not None]
    _, values = aggregate_jobs(records, AggregateOptions(n_resamples=0))
    return SavedRun(csv_path, read_csv(csv_path), records, values)


WINDOW_KINDS = ("uncertain", "wrong", "first")  # the windows a record keeps for figures, besides an index


def check_window_choice(which: str | int) -> str:
    """``--window``: ``uncertain``, ``wrong``, ``first`` or a test-window index (a whole number >= 0), as its
    canonical text; ``ConfigError`` naming the option otherwise (before any figure is looked for)."""
    text = str(which).strip()
    if text in WINDOW_KINDS or (text.isascii() and text.isdigit()):
        return str(int(text)) if text.isdigit() else text
    raise ConfigError(f"--window must be {', '.join(WINDOW_KINDS)} or a test-window index (a whole number >= 0), "
                      f"got {str(which)!r}{did_you_mean(text, WINDOW_KINDS)}")


def _pick(kept: Showcase, which: str | int) -> int:
    """Position in the showcase windows of the requested window."""
    index, kind = kept.index, kept.kind
    if isinstance(which, int) or str(which).isdigit():
        hits = np.flatnonzero(index == int(which))
        if hits.size == 0:
            raise ConfigError(f"window {which} was not kept for figures; kept: {sorted(set(index.tolist()))}")
        return int(hits[0])
    hits = np.flatnonzero(kind == str(which))
    if hits.size == 0:
        raise ConfigError(f"no {which!r} window kept (a deterministic forecast has no 'uncertain' ones)")
    return int(hits[0])


def window_figure(run: SavedRun, dataset: str, predictor: str, which: str | int, path: str | Path,
                  options: FigureOptions | None = None) -> Path:
    """One window of one predictor: observed, truth, samples, mean and 2-sigma ellipses."""
    recs = run.records_of(dataset, predictor)
    if not recs:
        raise ConfigError(f"no results of {predictor!r} on {dataset!r} in {run.csv}")
    kept = showcase(recs[0])
    if kept is None:
        raise ConfigError(f"the records of {run.csv} keep no forecasts for figures")
    i = _pick(kept, which)
    kind = _KIND_TEXT.get(str(kept.kind[i]), str(kept.kind[i]))
    title = f"{predictor} on {run.setting(dataset)}: test window {int(kept.index[i])} ({kind})"
    return plots.plot_window(path, kept.obs[i], kept.truth[i], kept.mean[i],
                             kept.cov[i] if kept.cov is not None else None,
                             kept.samples[i] if kept.samples is not None else None, title=title, options=options)


#: The showcase windows of a mode figure in a report and in ``plot --kind all``, a panel each when kept.
MODE_WINDOWS = ("uncertain", "wrong")


def mode_figure(run: SavedRun, dataset: str, predictor: str, whiches: list[str | int], path: str | Path,
                options: FigureOptions | None = None) -> Path | None:
    """Sample paths of kept test windows coloured by mode, a panel per window (:func:`plots.plot_mode_paths`).

    The modes are those of :func:`toolkit.reporting.modes.assign_modes`: the
    component each path was drawn from for a mixture forecast (the legend
    gives each component's weight), endpoint clusters for plain samples.
    ``None`` for a predictor whose records keep no sample paths (a Gaussian or
    deterministic forecast): there is nothing to colour. Windows of a kind
    the record did not keep are left out (an index not kept is an error).
    """
    recs = run.records_of(dataset, predictor)
    if not recs:
        raise ConfigError(f"no results of {predictor!r} on {dataset!r} in {run.csv}")
    kept = showcase(recs[0])
    if kept is None or kept.samples is None:
        return None
    panels = []
    for which in whiches:
        if not str(which).isdigit() and str(which) not in set(kept.kind.tolist()):
            continue
        i = _pick(kept, which)
        weights = kept.weights[i] if kept.weights is not None else None
        components = kept.components[i] if kept.components is not None else None
        kind = _KIND_TEXT.get(str(kept.kind[i]), str(kept.kind[i]))
        panels.append(plots.ModePanel(kept.obs[i], kept.truth[i], kept.samples[i],
                                      assign_modes(kept.samples[i], components, weights),
                                      f"test window {int(kept.index[i])} ({kind})"))
    if not panels:
        return None
    title = f"{predictor} on {run.setting(dataset)}: sample paths by mode"
    return plots.plot_mode_paths(path, panels, title=title, options=options)


def covariance_figure(run: SavedRun, dataset: str, predictors: list[str] | None, path: str | Path,
                      options: FigureOptions | None = None) -> Path | None:
    """Sigma_xx, Sigma_yy, Sigma_xy per step (mean over the test windows) of each probabilistic predictor."""
    curves = {}
    for p in predictors or run.predictors():
        recs = run.records_of(dataset, p)
        if recs and mean_covariance(recs[0]) is not None:
            curves[p] = np.mean([mean_covariance(r) for r in recs], axis=0)
    if not curves:
        return None
    return plots.plot_covariance_components(
        path, curves, title=f"{run.setting(dataset)}: forecast covariance per step, mean over test windows",
        options=options, styles=run.styles())


def reliability_figure(run: SavedRun, dataset: str, predictors: list[str] | None, path: str | Path,
                       metric: str = RELIABILITY_METRIC, options: FigureOptions | None = None) -> Path | None:
    """Reliability diagram: mean coverage curve of each probabilistic predictor on one dataset.


    Parameters
    ----------
    metric : str
        A calibration metric key (e.g. ``mace_2d``, ``mace_axis``); the
        diagram shows the coverage curve it summarises.
    """
    curves = {}
    for (d, _protocol, p, tag), gv in run.values.items():
        if d != dataset or (predictors and p not in predictors):
            continue
        c = gv.values.get(metric)
        if c is not None and len(c):
            value = json.loads(tag).get("sweep_value")
            curves[p if value is None else f"{p} ({value})"] = c.mean(axis=0)
    if not curves:
        return None
    label = "2-D Gaussian ellipses" if metric.endswith("_2d") and "sample" not in metric else metric
    return plots.plot_reliability(path, NOMINAL_LEVELS, curves,
                                  title=f"{run.setting(dataset)}: reliability of the {label}", options=options,
                                  styles=run.styles())


def rank_figure(run: SavedRun, dataset: str, predictors: list[str] | None, path: str | Path,
                options: FigureOptions | None = None) -> Path | None:
    """Multivariate rank histogram of each probabilistic predictor on one dataset (ranks pooled over its seeds).

    The ranks are those the job records keep (:func:`toolkit.results.result.rank_counts`):
    flat for a calibrated forecaster, U-shaped when its paths are too narrow
    (under-dispersed), humped when too wide (over-dispersed).
    """
    counts: dict[str, np.ndarray] = {}
    for p in predictors or run.predictors():
        kept = [c for c in (rank_counts(r) for r in run.records_of(dataset, p)) if c is not None]
        if kept and len({c.size for c in kept}) == 1:
            counts[p] = np.sum(kept, axis=0)
    if not counts:
        return None
    return plots.plot_rank_histogram(path, counts, title=f"{run.setting(dataset)}: multivariate rank histogram",
                                     options=options, styles=run.styles())


def step_figure(run: SavedRun, dataset: str, predictors: list[str] | None, path: str | Path,
                options: FigureOptions | None = None) -> Path | None:
    """ADE and 95 % coverage per horizon step with bootstrap bands, from ``<out>.steps.csv``."""
    steps_csv = RunDirectory(run.csv).steps
    if not steps_csv.is_file():
        return None
    rows = [r for r in read_csv(steps_csv) if r["dataset"] == dataset and r.get("sweep_value") in (None, "")
            and (not predictors or r["predictor"] in predictors)]
    if not rows:
        return None
    metrics = ["ade"] + (["coverage_95"] if any(r.get("coverage_95") not in (None, "") for r in rows) else [])
    return plots.plot_step_curves(path, rows, metrics, title=f"{run.setting(dataset)}: error and coverage per step",
                                  options=options, styles=run.styles())


def sweep_figures(run: SavedRun, out_dir: str | Path, options: FigureOptions | None = None) -> list[Path]:
    """Metrics against the swept value: ADE/FDE always, CS_x/CS_y for a horizon sweep."""
    rows = [r for r in run.rows if r.get("sweep_value") not in (None, "") and r["dataset"] != "mean"]
    if not rows:
        return []
    param = rows[0].get("sweep_param", "value")
    x_label = _SWEEP_AXES.get(param, param)
    if all(str(r["sweep_value"]).lower() in ("true", "false") for r in rows):
        # a boolean parameter (cv_residual): false and true at 0 and 1
        rows = [{**r, "sweep_value": float(str(r["sweep_value"]).lower() == "true")} for r in rows]
        x_label = f"{x_label} (0 = false, 1 = true)"
    try:
        [float(r["sweep_value"]) for r in rows]
    except ValueError:
        log.warning("the swept values are not numbers: no figures against them")
        return []
    protocols = ", ".join(dict.fromkeys(str(r["protocol"]) for r in rows))
    leaky = ", LEAKY" if any(str(r.get("leaky")).lower() == "true" for r in rows) else ""
    setting = f"{', '.join(dict.fromkeys(str(r['dataset']) for r in rows))} ({protocols}{leaky})"
    out_dir = Path(out_dir)
    paths = [plots.plot_metric_against(named_file(out_dir, "sweep", param, "ade_fde", suffix=".png"), rows,
                                       "sweep_value", ["ade", "fde"],
                                       x_label=x_label, title=f"{setting}: ADE and FDE against {x_label}",
                                       options=options, styles=run.styles())]
    if any(r.get("cs_x") not in (None, "") for r in rows):
        paths.append(plots.plot_metric_against(named_file(out_dir, "sweep", param, "cs", suffix=".png"), rows,
                                               "sweep_value",
                                               ["cs_x", "cs_y"], x_label=x_label,
                                               title=f"{setting}: confidence scores against {x_label}",
                                               options=options, styles=run.styles()))
    return paths


def strata_figure(rows: list[dict[str, Any]], dataset: str, by: str, path: str | Path,
                  options: FigureOptions | None = None) -> Path | None:
    """ADE and 95 % coverage per stratum of ``by`` on one dataset, a bar per predictor with bootstrap whiskers.

    Parameters
    ----------
    rows : list of dict
        Leaderboard rows (as read from the CSV) with a ``stratum`` column.
    dataset : str
    by : str
        ``category``, ``difficulty`` or ``speed``.

    Returns
    -------
    Path or None
        ``None`` when the rows have no stratum of ``by`` on that dataset.
    """
    names = stratum_names(by)
    mine = [r for r in rows if str(r["dataset"]) == dataset and str(r.get(STRATUM_COLUMN) or "") in names
            and str(r.get("status") or "ok") == "ok" and r.get("sweep_value") in (None, "")]
    if not mine:
        return None
    protocols = ", ".join(dict.fromkeys(str(r["protocol"]) for r in mine))
    leaky = ", LEAKY" if any(str(r.get("leaky")).lower() == "true" for r in mine) else ""
    where = "mean over datasets" if dataset == "mean" else dataset
    title = f"{where} ({protocols}{leaky}): ADE and 95 % coverage per {_STRATA_TEXT[by]}"
    return plots.plot_strata_bars(path, mine, names, STRATA_METRICS, separate_after=len(partition_names(by)),
                                  title=title, options=options)


def strata_figures(csv_path: str | Path, out_dir: str | Path | None = None, *, datasets: list[str] | None = None,
                   options: FigureOptions | None = None) -> list[Path]:
    """Every figure per stratum a leaderboard CSV allows: per dataset (and the mean) and stratification.

    Needs only the CSV (written by ``compare --by``), not its run directory;
    files ``strata_<by>_<dataset>.png`` (and the other formats) in ``out_dir``
    (default ``<out stem>.figures/``).
    """
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise DataMissingError(f"no leaderboard at {csv_path}: run 'compare --by category' with --out first")
    rows = read_csv(csv_path)
    out_dir = Path(out_dir) if out_dir else RunDirectory(csv_path).figures
    if not datasets:
        datasets = list(dict.fromkeys(str(r["dataset"]) for r in rows))
        if len(datasets) == 2 and "mean" in datasets:  # the mean over one dataset is that dataset
            datasets.remove("mean")
    paths = [strata_figure(rows, d, by, named_file(out_dir, "strata", by, d, suffix=".png"), options)
             for by in STRATIFICATIONS for d in datasets]
    return [p for p in paths if p]


#: The members of a family in the rolling-coverage figure, in panel order: the predictor, then its recalibrations.
ROLLING_FAMILY = ("", "+conformal", "+aci")


def rolling_families(run: SavedRun, dataset: str) -> dict[str, list[str]]:
    """Predictors of ``dataset`` grouped by base name: ``{"kalman-cv": ["kalman-cv", "kalman-cv+aci"], ...}``.

    A family is a base predictor's members among :data:`ROLLING_FAMILY` that
    have successful records with forecast times on ``dataset``; only families
    of at least two members, one of them recalibrated, are kept (in the order
    the run first names them).
    """
    present = {p for p in run.predictors()
               if any(rolling_curve(r) is not None for r in run.records_of(dataset, p))}
    families: dict[str, list[str]] = {}
    for p in run.predictors():
        base = next((p[: -len(s)] for s in ROLLING_FAMILY[1:] if p.endswith(s)), p)
        members = [base + s for s in ROLLING_FAMILY if base + s in present]
        if len(members) >= 2 and base not in families:
            families[base] = members
    return families


def _mean_curve(curves: list[RollingCurve]) -> RollingCurve:
    """One curve for a predictor's seeds on the same test stream: the mean of their values."""
    first = curves[0]
    same = [c for c in curves if c.values.shape == first.values.shape]
    return RollingCurve(first.end, np.mean([c.values for c in same], axis=0), first.file_starts, first.size)


def rolling_figure(run: SavedRun, dataset: str, members: list[str], path: str | Path,
                   options: FigureOptions | None = None, size: int = ROLLING_WINDOWS) -> Path | None:
    """The rolling 95 % coverage of ``members`` along ``dataset``'s test stream, one panel each, side by side.

    Each panel is the coverage over ``size`` consecutive test windows in time
    order (:func:`toolkit.results.shift.rolling_curve`, as the leaderboard's
    ``coverage_95_rolling_min`` / ``_max``), the mean over seeds when a
    predictor ran several; ``None`` when fewer than two members have one.
    """
    curves = {}
    for p in members:
        found = [c for c in (rolling_curve(r, size) for r in run.records_of(dataset, p)) if c is not None]
        if found:
            curves[p] = _mean_curve(found)
    if len(curves) < 2:
        return None
    title = f"{run.setting(dataset)}: 95 % coverage over {size} consecutive test windows, in time order"
    return plots.plot_rolling_coverage(path, curves, metric=ROLLING_METRIC, title=title, options=options)


def rolling_figures(run: SavedRun, out_dir: str | Path, *, datasets: list[str] | None = None,
                    options: FigureOptions | None = None) -> list[Path]:
    """Every rolling-coverage figure of a run: per dataset and family (:func:`rolling_families`).

    Files ``rolling_<dataset>_<base>.png`` (and the other formats) in
    ``out_dir``; none for a sweep (its records mix the swept values).
    """
    if any(r.get("sweep_value") not in (None, "") for r in run.rows):
        return []
    out_dir = Path(out_dir)
    paths = [rolling_figure(run, d, members, named_file(out_dir, "rolling", d, base, suffix=".png"), options)
             for d in datasets or run.datasets() if d != "mean"
             for base, members in rolling_families(run, d).items()]
    return [p for p in paths if p]


def kept_kinds(run: SavedRun, dataset: str, predictor: str) -> set[str]:
    """Kinds of windows ("first", "uncertain", "wrong") whose forecasts a record kept."""
    recs = run.records_of(dataset, predictor)
    kept = showcase(recs[0]) if recs else None
    return set() if kept is None else set(kept.kind.tolist())


def draw_figures(
    csv_path: str | Path,
    kind: str = "all",
    out_dir: str | Path | None = None,
    *,
    datasets: list[str] | None = None,
    predictors: list[str] | None = None,
    window: str = "uncertain",
    require: bool = True,
    options: FigureOptions | None = None,
) -> list[Path]:
    """Figures of one kind (or all the saved results allow) into ``out_dir`` (default ``<out stem>.figures/``).

    Parameters
    ----------
    kind : str
        One of :data:`FIGURE_KINDS`.
    window : str
        For ``kind="window"`` and ``kind="modes"``: ``uncertain``, ``wrong``, ``first`` or a kept
        test-window index. Predictors that kept no such window are skipped unless named in
        ``predictors`` (``window``); ``modes`` skips every predictor without sample paths.
    require : bool
        Raise ``ConfigError`` when there is nothing to draw.
    options : FigureOptions, optional
        Formats and resolution (default: 200 dpi PNG and PDF).
    """
    if kind not in FIGURE_KINDS:
        raise ConfigError(f"unknown figure kind {kind!r}; known: {', '.join(FIGURE_KINDS)}")
    window = check_window_choice(window)
    run = load_run(csv_path)
    out_dir = Path(out_dir) if out_dir else RunDirectory(csv_path).figures
    sweep = any(r.get("sweep_value") not in (None, "") for r in run.rows)
    per_value = kind == "all" and sweep  # windows and covariances of a sweep would mix its values
    paths: list[Path | None] = []
    for d in datasets or run.datasets():
        if kind == "window" or (kind == "all" and not per_value):
            whiches = [window] if kind == "window" else ["uncertain", "wrong"]
            for p in predictors or run.predictors():
                for which in whiches:
                    named = kind == "window" and predictors is not None
                    if named or str(which).isdigit() or which in kept_kinds(run, d, p):
                        paths.append(window_figure(run, d, p, which,
                                                   named_file(out_dir, "window", d, p, which, suffix=".png"),
                                                   options))
        if kind == "modes" or (kind == "all" and not per_value):
            whiches = [window] if kind == "modes" else list(MODE_WINDOWS)
            for p in predictors or run.predictors():
                parts = ("modes", d, p, window) if kind == "modes" else ("modes", d, p)
                paths.append(mode_figure(run, d, p, whiches, named_file(out_dir, *parts, suffix=".png"), options))
        if kind == "covariance" or (kind == "all" and not per_value):
            paths.append(covariance_figure(run, d, predictors, named_file(out_dir, "covariance", d, suffix=".png"),
                                           options))
        if kind in ("reliability", "all"):
            paths.append(reliability_figure(run, d, predictors, named_file(out_dir, "reliability", d, suffix=".png"),
                                            options=options))
        if kind == "rank" or (kind == "all" and not per_value):
            paths.append(rank_figure(run, d, predictors, named_file(out_dir, "rank", d, suffix=".png"), options))
        if kind == "steps" or (kind == "all" and not per_value):
            paths.append(step_figure(run, d, predictors, named_file(out_dir, "steps", d, suffix=".png"), options))
    if kind == "sweep" or per_value:
        paths += sweep_figures(run, out_dir, options)
    if kind in ("strata", "all"):
        paths += strata_figures(csv_path, out_dir, datasets=datasets, options=options)
    if kind in ("rolling", "all"):
        paths += rolling_figures(run, out_dir, datasets=datasets, options=options)
    drawn = [p for p in paths if p]
    if require and not drawn:
        why = "no sample or mixture forecasts" if kind == "modes" else "no probabilistic forecasts or no sweep"
        raise ConfigError(f"nothing to draw for kind {kind!r} from {csv_path} ({why})")
    return drawn


def all_figures(csv_path: str | Path, out_dir: str | Path | None = None, *, predictors: list[str] | None = None,
                datasets: list[str] | None = None, options: FigureOptions | None = None) -> list[Path]:
    """Every figure the saved results allow (possibly none); see :func:`draw_figures`."""
    return draw_figures(csv_path, "all", out_dir, predictors=predictors, datasets=datasets, require=False,
                        options=options)
