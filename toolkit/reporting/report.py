"""Self-contained HTML reports: the leaderboard of a saved run, and the machinery the reproduction report shares.

A report is rendered from Jinja2 templates (``templates/`` beside this
module) with autoescaping; prose written in Markdown (findings, notes) is
rendered by markdown-it-py. Figures are drawn from the saved run
(:mod:`toolkit.reporting.figures`) into ``<report stem>.figures/`` and
embedded as data URIs, so the HTML file stands alone. The tables are built
from the same view as the terminal (:mod:`toolkit.reporting.view`): one name
per metric, best values marked by the metric table's direction, 95 %
bootstrap intervals under each value, leaky protocols flagged ``LEAKY``; a
click on a header sorts (a few lines of inline JavaScript, nothing fetched).
"""

from __future__ import annotations

import base64
import logging
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from toolkit._io import atomic_write_text
from toolkit.errors import ConfigError
from toolkit.metrics.table import COLUMN_METRICS, ROLLING_WINDOWS, MetricSpec
from toolkit.names import named_file
from toolkit.reporting.figures import (
    MODE_WINDOWS,
    SavedRun,
    covariance_figure,
    kept_kinds,
    load_run,
    mode_figure,
    rank_figure,
    reliability_figure,
    rolling_families,
    rolling_figure,
    step_figure,
    strata_figures,
    sweep_figures,
    window_figure,
)
from toolkit.reporting.modes import MAX_ENDPOINT_MODES, MAX_MODES, MIN_MODE_SHARE, SPLIT_RATIO, mode_rule
from toolkit.reporting.plots import MAX_BANDS, FigureOptions
from toolkit.reporting.view import (
    LEAKY_NOTE,
    Group,
    best_rows,
    failures,
    format_interval,
    format_value,
    group_rows,
    metric_legend,
    notes,
    select_metrics,
)
from toolkit.results.aggregate import ALL_WINDOWS
from toolkit.results.leaderboard import is_missing, read_leaderboard
from toolkit.results.result import Showcase, showcase

__all__ = ["ReportFigure", "FigureSection", "FIGURE_SECTIONS", "table_model", "render_template", "markdown_html",
           "embed", "figure_context", "leaderboard_figures", "FigureProgress", "run_rows", "write_leaderboard_report"]

log = logging.getLogger(__name__)

_TEMPLATES = Path(__file__).with_name("templates")


@dataclass
class ReportFigure:
    """A figure file with the sentence that explains it."""

    path: Path
    caption: str
    alt: str


@dataclass
class FigureSection:
    """A titled grid of figures with an introduction (Markdown)."""

    anchor: str
    title: str
    intro: str
    figures: list[ReportFigure]
    wide: bool = False


def _environment():
    import jinja2

    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(_TEMPLATES)),
                              autoescape=jinja2.select_autoescape(["html", "j2"], default_for_string=True),
                              undefined=jinja2.StrictUndefined, trim_blocks=False, lstrip_blocks=False,
                              keep_trailing_newline=True)


def render_template(name: str, **context: Any) -> str:
    """Render one of the report templates (``templates/<name>``); HTML templates autoescape."""
    import jinja2

    env = _environment()
    if not name.endswith(".html.j2"):
        env.autoescape = False
    try:
        return env.get_template(name).render(**context)
    except jinja2.TemplateError as exc:  # a template bug, not a user error: keep the traceback
        raise RuntimeError(f"report template {name} failed: {exc}") from exc


def markdown_html(text: str, *, inline: bool = False) -> Any:
    """Markdown rendered to HTML by markdown-it-py (raw HTML in the text is escaped), marked safe for templates."""
    from markdown_it import MarkdownIt
    from markupsafe import Markup

    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    return Markup(md.renderInline(text) if inline else md.render(text))


def _png_size(data: bytes) -> tuple[int, int]:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return struct.unpack(">II", data[16:24])
    return (0, 0)


def embed(figure: ReportFigure, number: int) -> dict[str, Any]:
    """What a template needs to show a figure inline: a data URI, its size, number and caption."""
    data = Path(figure.path).read_bytes()
    suffix = Path(figure.path).suffix.lower().lstrip(".")
    mime = {"png": "image/png", "svg": "image/svg+xml"}.get(suffix)
    if mime is None:
        raise ConfigError(f"figures embedded in a report must be PNG or SVG, got {figure.path}; "
                          "put png first in --figure-format")
    width, height = _png_size(data)
    # show figures at their size at 100 dpi: sharp on high-density screens, not huge on others
    scale = 0.5 if width > 1000 else 1.0
    return {"data_uri": f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}",
            "width": int(width * scale) or "", "height": int(height * scale) or "", "number": number,
            "caption": figure.caption, "alt": figure.alt, "anchor": f"figure-{number}"}


def _cell(spec: MetricSpec, row: dict[str, Any], best: bool, intervals: bool) -> dict[str, Any]:
    value = row.get(spec.key)
    badness = spec.badness(None if is_missing(value) else float(value))
    if is_missing(value):
        sort = ""
    elif badness is None:
        sort = repr(float(value))
    else:
        sort = repr(badness)
    return {"text": format_value(spec, value), "sort": sort, "best": best,
            "interval": format_interval(spec, row) if intervals else ""}


def table_model(group: Group, specs: Sequence[MetricSpec], *, intervals: bool = True) -> dict[str, Any]:
    """A display group as the report templates take it: header, cells with sort keys, marks and intervals.

    Sort keys rank best first (lower badness first, see
    :meth:`toolkit.metrics.table.MetricSpec.badness`); empty cells sort last.
    """
    best = {m.key: best_rows(group.rows, m) for m in specs}
    rows = []
    for i, r in enumerate(group.rows):
        failed = str(r.get("status") or "ok") != "ok"
        rows.append({
            "predictor": str(r["predictor"]), "failed": failed, "error": r.get("error") or "",
            "n": "" if is_missing(r.get("n_windows")) else str(r["n_windows"]),
            "n_sort": "" if is_missing(r.get("n_windows")) else str(-int(r["n_windows"])),
            "cells": [{"text": "failed", "sort": "", "best": False, "interval": ""} if failed
                      else _cell(m, r, i in best[m.key], intervals) for m in specs],
        })
    heading = group.title.replace(f" · {LEAKY_NOTE}", "")
    return {"anchor": group.anchor, "heading": heading, "leaky": group.leaky, "rows": rows,
            "metrics": [{"key": m.key, "title": text} for m, (_, text) in zip(specs, metric_legend(specs))]}


#: The figure sections of a report, in order.
FIGURE_SECTIONS = ("sweep", "strata", "rolling", "reliability", "steps", "windows", "covariance")

_WINDOW_CAPTION = {
    "uncertain": "the test window where its final-step uncertainty is largest",
    "wrong": "the test window where its final position is furthest off",
}


#: Told of each figure written: its file and the seconds it took.
FigureProgress = Callable[[Path, float], None]


def _timed(progress: FigureProgress | None, draw: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Call a figure function; tell ``progress`` of each file it returns (one path, a list, or ``None``)."""
    t0 = time.perf_counter()
    out = draw(*args, **kwargs)
    if progress is not None:
        paths = [p for p in (out if isinstance(out, list) else [out]) if p]
        for p in paths:
            progress(Path(p), (time.perf_counter() - t0) / len(paths))
    return out


def leaderboard_figures(run: SavedRun, fig_dir: Path, options: FigureOptions | None = None, *,
                        datasets: Sequence[str] | None = None, predictors: Sequence[str] | None = None,
                        max_windows: int = 4, kinds: Sequence[str] = FIGURE_SECTIONS,
                        progress: FigureProgress | None = None) -> list[FigureSection]:
    """Reliability diagrams, per-step curves, covariances and sample windows of a saved run, with captions.

    Parameters
    ----------
    run : SavedRun
    fig_dir : Path
        Where the figure files go.
    max_windows : int
        Sample windows per dataset (the predictors best by ADE first).
    kinds : sequence of str
        Which of :data:`FIGURE_SECTIONS` to draw.
    progress : callable, optional
        Called with each figure file and its seconds as soon as it is written.
    """
    unknown = [k for k in kinds if k not in FIGURE_SECTIONS]
    if unknown:
        raise ConfigError(f"unknown figure sections {unknown}; known: {', '.join(FIGURE_SECTIONS)}")
    datasets = list(datasets or run.datasets())
    chosen = list(predictors) if predictors else None
    if any(r.get("sweep_value") not in (None, "") for r in run.rows):
        # windows, covariances and per-step curves of a sweep would mix its values
        kinds = [k for k in kinds if k in ("sweep", "reliability")]
    reliability, steps, covariance, windows = [], [], [], []
    strata = [] if "strata" not in kinds else [
        ReportFigure(path, f"ADE and 95 % coverage per {_strata_text(path)} on "
                     f"{path.stem.split('_', 2)[2]}: a bar per predictor with its 95 % bootstrap interval over the "
                     "pedestrians of the stratum (deterministic predictors have no coverage); the dotted line is "
                     "the nominal 95 %, n the test windows of each stratum.", f"figure per stratum {path.stem}")
        for path in _timed(progress, strata_figures, run.csv, fig_dir,
                           datasets=[*datasets, "mean"] if len(datasets) > 1 else datasets, options=options)]
    rolling = []
    if "rolling" in kinds and not any(r.get("sweep_value") not in (None, "") for r in run.rows):
        for d in datasets:
            for base, members in rolling_families(run, d).items():
                path = _timed(progress, rolling_figure, run, d, members,
                              named_file(fig_dir, "rolling", d, base, suffix=".png"), options)
                if path:
                    rolling.append(ReportFigure(
                        path, f"95 % coverage over {ROLLING_WINDOWS} consecutive test windows of {run.setting(d)} "
                        "in time order (file after file, dashed lines where the next source file starts), at the "
                        f"last window of each run: {', '.join(members)} side by side (+conformal: thresholds "
                        "fixed on validation windows; +aci: learning online from delayed truths). The dotted line "
                        "is the nominal 95 %; each title gives the lowest and highest value (the leaderboard's "
                        "coverage_95_rolling_min and _max).", f"rolling coverage of {base}, {d}"))
    swept = [] if "sweep" not in kinds else [
        ReportFigure(path, f"{_sweep_metrics(path)} against the swept value, one panel per metric and dataset, "
                     "deterministic networks solid and their MC variants dashed, with 95 % bootstrap bands; "
                     "dotted lines mark nominal values.", f"sweep figure {path.stem}")
        for path in _timed(progress, sweep_figures, run, fig_dir, options)]
    for d in datasets:
        setting = run.setting(d)
        path = None
        if "reliability" in kinds:
            path = _timed(progress, reliability_figure, run, d, chosen,
                          named_file(fig_dir, "reliability", d, suffix=".png"), options=options)
        if path:
            reliability.append(ReportFigure(
                path, f"Reliability on {setting}: observed coverage of the 2-D Gaussian ellipses against their "
                f"nominal level, one line per probabilistic predictor. On the dotted diagonal a forecaster is "
                f"calibrated; the shaded area between its curve and the diagonal is its miscalibration area "
                f"(above the diagonal under-confident, below over-confident), shaded in panels of at most "
                f"{MAX_BANDS} curves; with many predictors, a panel per family.", f"reliability diagram, {d}"))
        sweep_run = any(r.get("sweep_value") not in (None, "") for r in run.rows)  # ranks would mix values
        path = None
        if "reliability" in kinds and not sweep_run:
            path = _timed(progress, rank_figure, run, d, chosen, named_file(fig_dir, "rank", d, suffix=".png"),
                          options)
        if path:
            reliability.append(ReportFigure(
                path, f"Multivariate rank histogram on {setting}: the rank of each test window's true path among "
                f"the predictor's sample paths (average pre-rank over the 2 x horizon coordinates), one panel per "
                f"probabilistic predictor. A calibrated forecaster gives a flat histogram (the dashed line); a U "
                f"shape means the truth falls outside its paths too often (under-dispersed, too confident), a hump "
                f"that it sits in their middle too often (over-dispersed, too cautious).",
                f"rank histogram, {d}"))
        path = None
        if "steps" in kinds:
            path = _timed(progress, step_figure, run, d, chosen, named_file(fig_dir, "steps", d, suffix=".png"),
                          options)
        if path:
            steps.append(ReportFigure(
                path, f"Per-step error and coverage on {setting}: displacement error of the mean path and the share "
                f"of test windows whose truth lies in the 95 % ellipse, at each prediction time, with 95 % "
                f"bootstrap bands over pedestrians in panels of at most {MAX_BANDS} lines (with many "
                f"predictors, a row of panels per family); the dotted line is the nominal 95 %.",
                f"per-step curves, {d}"))
        path = None
        if "covariance" in kinds:
            path = _timed(progress, covariance_figure, run, d, chosen,
                          named_file(fig_dir, "covariance", d, suffix=".png"), options)
        if path:
            covariance.append(ReportFigure(
                path, f"Forecast covariance on {setting}: the variances along x and y and the covariance per step, "
                f"averaged over the test windows, one line per probabilistic predictor (m²).",
                f"covariance per step, {d}"))
        if "windows" not in kinds:
            continue
        ranked = [str(r["predictor"]) for r in _ranked_rows(run, d) if not chosen or r["predictor"] in chosen]
        for p in ranked[:max_windows]:
            kinds_kept = kept_kinds(run, d, p)
            which = "uncertain" if "uncertain" in kinds_kept else "wrong" if "wrong" in kinds_kept else None
            if which is None:
                continue
            path = _timed(progress, window_figure, run, d, p, which,
                          named_file(fig_dir, "window", d, p, which, suffix=".png"), options)
            kept = _kept(run, d, p)
            drawn = ["observed steps (blue)", "ground truth (green)", "mean forecast (black, dashed)"]
            if kept is not None and kept.samples is not None:
                drawn.append("sample paths (orange)")
            if kept is not None and kept.cov is not None:
                drawn.append("the 2σ ellipse of each step (red)")
            windows.append(ReportFigure(path, f"{p} on {setting}, {_WINDOW_CAPTION[which]}: {', '.join(drawn)}.",
                                        f"sample window of {p}, {d}"))
        multimodal = [p for p in ranked if (k := _kept(run, d, p)) is not None and k.samples is not None]
        for p in multimodal[:max_windows]:
            path = _timed(progress, mode_figure, run, d, p, list(MODE_WINDOWS),
                          named_file(fig_dir, "modes", d, p, suffix=".png"), options)
            if path:
                windows.append(ReportFigure(path, f"{p} on {setting}: {_mode_caption(_kept(run, d, p))}",
                                            f"sample paths by mode of {p}, {d}"))
    sections = [
        FigureSection("sweep", "Metrics against the swept value", "Each point is one value of the sweep.", swept,
                      wide=True),
        FigureSection("strata", "Results per stratum",
                      "Rows per stratum of the test windows (`compare --by`): the same test windows for every "
                      "predictor, cut by their true paths and neighbours, or by their observed speed.", strata,
                      wide=True),
        FigureSection("rolling", "Rolling coverage along the test stream",
                      "Calibration under shift: whether a predictor's 95 % holds all along a scene's test stream, "
                      "not only on average, beside its offline (+conformal) and online (+aci) recalibrations.",
                      rolling, wide=True),
        FigureSection("reliability", "Reliability diagrams and rank histograms",
                      "How often the truth falls inside the forecast's central regions, against how often it "
                      "should; and where the whole true path ranks among the forecast's sample paths.",
                      reliability),
        FigureSection("steps", "Error and coverage per step",
                      "Errors grow and coverage usually decays with the prediction horizon; bands are 95 % "
                      "bootstrap intervals over pedestrians.", steps, wide=True),
        FigureSection("windows", "Sample windows",
                      "One test window per predictor (best ADE first): the most uncertain one where the forecast has "
                      "a covariance, else the one with the largest final error. Then, for the predictors whose "
                      "forecasts are sample paths or mixtures (best ADE first, as many), their most uncertain and "
                      "most wrong windows with each path coloured by its mode.", windows),
        FigureSection("covariance", "Covariance per step", "The forecasts' spread along the horizon.", covariance,
                      wide=True),
    ]
    return [s for s in sections if s.figures]


def _mode_caption(kept: Showcase | None) -> str:
    """What a mode figure shows and by which rule its paths were coloured."""
    head = ("the observed steps (grey), the ground truth (black) and the sample paths kept for figures, each "
            "coloured by its mode, in the test window where the forecast's final-step uncertainty is largest (left) "
            "and where its final position is furthest off (right). ")
    if kept is not None and mode_rule(kept.components, None if kept.weights is None else kept.weights[0]) \
            == "component":
        return head + ("A mixture forecast: each path is coloured by the component it was drawn from (component k "
                       "in colour k in every window), the legend giving each component's mixture weight.")
    more = (f" (a mixture of more than {MAX_MODES} components, such as one per MC pass, is treated so too)"
            if kept is not None and kept.components is not None else "")
    return head + (f"Plain samples{more}: modes are clusters of the paths' endpoints by seeded k-means, K from 1 to "
                   f"{MAX_ENDPOINT_MODES}: the K whose clustering's within-cluster sum of squares is the smallest "
                   f"fraction of the one with K - 1 clusters, if that fraction is at most {SPLIT_RATIO:g} and every "
                   f"cluster holds at least {100 * MIN_MODE_SHARE:.0f} % of the paths (else one mode); the legend "
                   "gives each mode's share of the paths.")


def _strata_text(path: Path) -> str:
    if path.stem.startswith("strata_category"):
        return "trajectory category (to the right of the line: the overlapping sub-types of interacting)"
    if path.stem.startswith("strata_speed"):
        return "observed-speed quintile (cut at the quintiles of the scene's test windows' mean observed speed)"
    return "difficulty tier (tertiles of the Kalman filter's FDE)"


def _sweep_metrics(path: Path) -> str:
    return "The confidence scores CS_x and CS_y" if path.stem.endswith("_cs") else "ADE and FDE"


def _ranked_rows(run: SavedRun, dataset: str) -> list[dict[str, Any]]:
    groups = group_rows([r for r in run_rows(run) if r["dataset"] == dataset
                         and str(r.get("stratum") or ALL_WINDOWS) == ALL_WINDOWS])
    return [r for g in groups for r in g.rows if str(r.get("status") or "ok") == "ok"]


def run_rows(run: SavedRun) -> list[dict[str, Any]]:
    """The typed leaderboard rows of a saved run."""
    return read_leaderboard(run.csv)


def _kept(run: SavedRun, dataset: str, predictor: str) -> Showcase | None:
    recs = run.records_of(dataset, predictor)
    return showcase(recs[0]) if recs else None


def figure_context(sections: Sequence[FigureSection]) -> list[dict[str, Any]]:
    """Figure sections as templates take them: numbered figures with data URIs, introductions as HTML."""
    out, number = [], 0
    for s in sections:
        figures = []
        for f in s.figures:
            number += 1
            figures.append(embed(f, number))
        out.append({"anchor": s.anchor, "title": s.title, "intro_html": markdown_html(s.intro), "figures": figures,
                    "wide": s.wide})
    return out


def write_leaderboard_report(
    csv_path: str | Path,
    out: str | Path,
    *,
    metrics: Sequence[str] | None = None,
    intervals: bool = True,
    figures: bool = True,
    options: FigureOptions | None = None,
    title: str | None = None,
    progress: FigureProgress | None = None,
) -> Path:
    """Write one self-contained HTML leaderboard of a saved run.

    Parameters
    ----------
    csv_path : str or Path
        A leaderboard (or sweep) CSV written by ``compare``, ``sweep`` or
        ``reproduce``; its run directory provides the figures.
    out : str or Path
        The HTML file (written atomically); figures go to ``<out stem>.figures/``.
    metrics : sequence of str, optional
        Metric keys, or ``["all"]``; default: the headline metrics of each
        protocol.
    intervals : bool
        Show the bootstrap interval under each value.
    figures : bool
        Draw and embed figures (needs the run directory).
    options : FigureOptions, optional
        Formats and resolution of the figure files; the first format is
        embedded (default PNG at 200 dpi, plus PDF).
    progress : callable, optional
        Called with each figure file and its seconds as soon as it is written.

    Returns
    -------
    Path
        The HTML file.

    Raises
    ------
    DataMissingError
        When the CSV (or, with ``figures``, its run directory) is missing.
    """
    csv_path, out = Path(csv_path), Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"the report must be an .html file, got {out}")
    rows = read_leaderboard(csv_path)
    if not rows:
        raise ConfigError(f"{csv_path} has no rows to report")
    chosen = select_metrics(metrics) if metrics else None
    groups = group_rows(rows, metrics=chosen)
    tables, shown = [], {}
    for g in groups:
        specs = select_metrics(metrics, g.protocol, g.rows)
        shown.update({m.key: m for m in specs})
        tables.append(table_model(g, specs, intervals=intervals))
    sections: list[FigureSection] = []
    if figures:
        run = load_run(csv_path)
        sections = leaderboard_figures(run, out.parent / f"{out.stem}.figures", options, progress=progress)
    figure_sections = figure_context(sections)
    toc = [{"anchor": "leaderboard", "title": "Leaderboard",
            "children": [{"anchor": t["anchor"], "title": t["heading"] + (" (LEAKY)" if t["leaky"] else "")}
                         for t in tables]},
           {"anchor": "metrics", "title": "Metrics", "children": []}]
    toc += [{"anchor": s["anchor"], "title": s["title"], "children": []} for s in figure_sections]
    created = max((str(r.get("created_at") or "") for r in rows), default="")
    version = next((str(r["toolkit_version"]) for r in rows if r.get("toolkit_version")), "")
    html = render_template(
        "leaderboard.html.j2",
        title=title or f"Leaderboard: {csv_path.stem}",
        subtitle=f"{csv_path.name}, {len(rows)} rows; results of {created or 'an unknown time'}, toolkit "
                 f"{version or 'unknown'}; report written {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC.",
        version=version, toc=toc, tables=tables, leaky_note=LEAKY_NOTE,
        notes_html=markdown_html("; ".join(notes(intervals)).replace("*", r"\*") + ".", inline=True),
        failures=failures(groups),
        legend_entries=metric_legend([m for m in COLUMN_METRICS if m.key in shown]),
        figure_sections=figure_sections,
    )
    return atomic_write_text(out, html)
