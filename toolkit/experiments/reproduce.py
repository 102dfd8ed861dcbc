"""The reproduction report: the seed paper's Table 1 setting under its split and ours.

Runs the six network variants (and constant velocity as a reference) on ETH,
ZARA1 and ZARA2, 8 -> 12 steps, p = 0.2, N = 30, under the paper's
``random`` split and the leakage-free ``within`` protocol, puts our ADE/FDE
beside the published ones, and writes a self-contained HTML report (figures
embedded) and a Markdown one (figures as files next to it).
"""

from __future__ import annotations

import io
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import atomic_write_text
from toolkit.data.splits import SplitSettings, build_split
from toolkit.experiments.compare import CompareConfig, CompareOutput, GridPlan, plan_grid, run_grid
from toolkit.experiments.paper import PAPER_CITATION, PAPER_SETTING, PAPER_TABLE1
from toolkit.metrics.table import COLUMN_METRICS
from toolkit.reporting.figures import load_run
from toolkit.reporting.plots import FigureOptions
from toolkit.reporting.report import (
    FigureSection,
    figure_context,
    leaderboard_figures,
    markdown_html,
    render_template,
    table_model,
)
from toolkit.reporting.view import (
    LEAKY_NOTE,
    ViewOptions,
    failures,
    group_rows,
    metric_legend,
    notes,
    render_leaderboard,
    select_metrics,
)
from toolkit.results.aggregate import AggregateOptions
from toolkit.results.layout import ReportDirectory
from toolkit.runs.runner import RunOptions

__all__ = ["ReproduceResult", "run_reproduce", "plan_reproduce", "comparison_rows", "format_comparison",
           "comparison_title", "findings_markdown", "PROTOCOLS_COMPARED", "REFERENCE_PREDICTORS", "COMPARISON_COLUMNS"]

log = logging.getLogger(__name__)

PROTOCOLS_COMPARED = ("random", "within")
REFERENCE_PREDICTORS = ("cv",)


@dataclass
class ReproduceResult:
    """Comparison rows, the two leaderboards, the report files, and the findings stated in the report."""

    comparison: list[dict[str, Any]]
    outputs: dict[str, CompareOutput]
    report_html: Path
    report_md: Path
    figures: list[Path]
    speeds: dict[str, dict[str, float]]
    findings: list[str]


def comparison_rows(rows_by_protocol: dict[str, list[dict[str, Any]]],
                    reference: Sequence[str] = REFERENCE_PREDICTORS) -> list[dict[str, Any]]:
    """Our ADE/FDE beside the paper's, per (protocol, predictor, dataset), with the differences.

    The paper's predictors come first, then the ``reference`` ones the paper
    did not publish (their ``paper_*`` and ``*_diff`` entries are ``None``).
    Each row carries our bootstrap intervals (``ade_lo``...) and the
    protocol's ``leaky`` flag.
    """
    out = []
    for protocol, rows in rows_by_protocol.items():
        index = {(r["dataset"], r["predictor"]): r for r in rows}
        datasets = list(dict.fromkeys(d for per in PAPER_TABLE1.values() for d in per))
        ran = list(dict.fromkeys(r["predictor"] for r in rows))
        names = [p for p in PAPER_TABLE1 if p in ran or not ran] + [p for p in reference if p in ran]
        leaky = any(bool(r.get("leaky")) for r in rows)
        for predictor in names:
            for dataset in datasets:
                r = index.get((dataset, predictor))
                if r is None and predictor not in PAPER_TABLE1:
                    continue
                ok = bool(r) and r.get("status") == "ok"
                p_ade, p_fde = PAPER_TABLE1.get(predictor, {}).get(dataset, (None, None))
                entry = {"protocol": protocol, "predictor": predictor, "dataset": dataset, "leaky": leaky,
                         "paper_ade": p_ade, "paper_fde": p_fde, "status": (r or {}).get("status", "missing")}
                for key in ("ade", "fde", "cs_x", "cs_y", "coverage_95"):
                    for suffix in ("", "_lo", "_hi"):
                        entry[key + suffix] = r.get(key + suffix) if ok else None
                entry["ade_diff"] = None if entry["ade"] is None or p_ade is None else entry["ade"] - p_ade
                entry["fde_diff"] = None if entry["fde"] is None or p_fde is None else entry["fde"] - p_fde
                out.append(entry)
    return out


def _f(v: Any, fmt: str = "{:.2f}") -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


#: Columns of the comparison: (key in a comparison row, header, format).
COMPARISON_COLUMNS = [
    ("ade", "ade", "{:.2f}"), ("paper_ade", "paper ade", "{:.2f}"), ("ade_diff", "\u0394 ade", "{:+.2f}"),
    ("fde", "fde", "{:.2f}"), ("paper_fde", "paper fde", "{:.2f}"), ("fde_diff", "\u0394 fde", "{:+.2f}"),
    ("cs_x", "cs_x", "{:.1f}"), ("cs_y", "cs_y", "{:.1f}"),
]

#: What the comparison's columns mean.
COMPARISON_LEGEND = [
    ("ade, fde", "ours: average and final displacement error of the mean path (m), mean over the test windows"),
    ("paper ade, paper fde", "the paper's Table 1 (m); empty for predictors the paper did not run"),
    ("\u0394 ade, \u0394 fde", "ours minus the paper's (m); negative: ours is lower"),
    ("cs_x, cs_y", "ours: share of future steps within 2 sigma along x, y (%); nominal 95.45"),
]


def comparison_title(protocol: str, leaky: bool) -> str:
    """The heading of one protocol's comparison, flagged when leaky."""
    title = f"{protocol}: ours beside the paper"
    return f"{title} · {LEAKY_NOTE}" if leaky else title


def format_comparison(rows: list[dict[str, Any]], *, width: int = 100, color: bool = False) -> str:
    """Terminal tables, one per protocol: ours / paper / difference of ADE and FDE, and CS, per predictor and dataset.

    Leaky protocols are flagged ``LEAKY`` in their title; a legend of the columns follows.
    """
    from rich import box
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    buf = io.StringIO()
    console = Console(file=buf, width=width, force_terminal=color, no_color=not color,
                      color_system="standard" if color else None, highlight=False, emoji=False)
    for protocol in dict.fromkeys(r["protocol"] for r in rows):
        members = [r for r in rows if r["protocol"] == protocol]
        leaky = any(r["leaky"] for r in members)
        console.print(Text(comparison_title(protocol, leaky), style="bold red" if leaky else "bold"))
        table = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, collapse_padding=True)
        table.add_column("predictor", no_wrap=True)
        table.add_column("dataset", no_wrap=True)
        for _, header, _ in COMPARISON_COLUMNS:
            table.add_column(header, justify="right", no_wrap=True)
        for r in members:
            cells = [_f(r[k], fmt) for k, _, fmt in COMPARISON_COLUMNS]
            if r["status"] != "ok":
                cells[0] = r["status"]
            table.add_row(r["predictor"], r["dataset"], *cells)
        console.print(table)
        console.print()
    legend = Table.grid(padding=(0, 2))
    legend.add_column(no_wrap=True, style="bold")
    legend.add_column(overflow="fold")
    for key, text in COMPARISON_LEGEND:
        legend.add_row(key, text)
    console.print(legend)
    return "\n".join(line.rstrip() for line in buf.getvalue().rstrip().splitlines())


def _speeds(data_dir: str | Path | None, datasets: list[str]) -> dict[str, dict[str, float]]:
    """Mean walking speed (m/s) of the train and test windows per dataset and protocol."""
    out: dict[str, dict[str, float]] = {}
    for protocol in PROTOCOLS_COMPARED:
        for d in datasets:
            s = build_split(SplitSettings(d, protocol, data_dir=str(data_dir or "")))
            speed = lambda w: float(np.mean(np.linalg.norm(np.diff(w.obs, axis=1), axis=-1)) / w.dt)  # noqa: E731
            out[f"{d}/{protocol}"] = {"train": speed(s.train), "test": speed(s.test),
                                      "n_train": len(s.train), "n_test": len(s.test)}
    return out


def _findings(comparison: list[dict[str, Any]], speeds: dict[str, dict[str, float]]) -> list[str]:
    """Plain statements computed from the numbers."""
    lines = []
    for protocol in PROTOCOLS_COMPARED:
        rows = [r for r in comparison if r["protocol"] == protocol and r["ade_diff"] is not None]
        if not rows:
            continue
        diffs = np.array([r["ade_diff"] for r in rows])
        close = int(np.sum(np.abs(diffs) <= 0.10))
        lines.append(
            f"Under `{protocol}`, our ADE is within 0.10 m of the paper's in {close} of {len(rows)} entries; "
            f"the mean difference is {diffs.mean():+.2f} m (ours minus paper; negative means ours is lower)."
        )
        for d in ("eth", "zara1", "zara2"):
            dd = [r["ade_diff"] for r in rows if r["dataset"] == d]
            if dd:
                lines.append(f"  - {d.upper()}: mean ADE difference {np.mean(dd):+.2f} m.")
    for protocol in PROTOCOLS_COMPARED:
        wins = total = 0
        for r in comparison:
            if r["protocol"] != protocol or not r["predictor"].endswith("-mc") or r["ade"] is None:
                continue
            det = next((x for x in comparison if x["protocol"] == protocol and x["dataset"] == r["dataset"]
                        and x["predictor"] == r["predictor"][:-3] and x["ade"] is not None), None)
            if det is not None:
                total += 1
                wins += r["ade"] < det["ade"]
        if total:
            paper_wins = sum(PAPER_TABLE1[f"{n}-mc"][d][0] < PAPER_TABLE1[n][d][0]
                             for n in ("lstm", "cnn", "cnn-lstm") for d in PAPER_TABLE1[n])
            lines.append(f"Under `{protocol}`, the MC variant has a lower ADE than its deterministic network in "
                         f"{wins} of {total} (network, dataset) pairs; in the paper's table, in {paper_wins} of 9.")
    for key, s in speeds.items():
        d, protocol = key.split("/")
        if protocol == "within" and s["test"] > 1.3 * s["train"]:
            lines.append(
                f"{d.upper()} under `within`: the {int(s['n_train'])} training windows walk at "
                f"{s['train']:.2f} m/s on average, the {int(s['n_test'])} test windows at {s['test']:.2f} m/s; "
                f"a network trained on the slow part cannot extrapolate to the fast one, which the paper's random "
                f"split hides by mixing both into training."
            )
    return lines


_PROTOCOL_TEXT = (
    "The paper shuffles each scene's stride-1 windows and splits them 80/20 (`random`). Windows of one "
    "pedestrian overlap by up to 19 of their 20 steps, so nearly every test window has near-copies in "
    "training: the split measures interpolation within known tracks, and it is leaky. `within` trains on the "
    "scene's first part (its `train/` file, last 10 % of frames for validation) and tests on its later "
    "`val/` file: no test frame is seen in training. Numbers under `within` are the honest ones; numbers "
    "under `random` are the ones comparable with the paper."
)


def findings_markdown(findings: Sequence[str]) -> str:
    """The findings as a Markdown list; lines indented by two spaces become sub-items of the line before."""
    return "\n".join(line if line.startswith("  ") else f"- {line}" for line in findings)


def _comparison_tables(comparison: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The comparison as the report templates take it: one sortable table per protocol, intervals under ours."""
    tables = []
    for protocol in dict.fromkeys(r["protocol"] for r in comparison):
        members = [r for r in comparison if r["protocol"] == protocol]
        leaky = any(r["leaky"] for r in members)
        rows = []
        for r in members:
            cells = [{"text": r["predictor"], "sort": None, "interval": ""},
                     {"text": r["dataset"], "sort": None, "interval": ""}]
            for key, _, fmt in COMPARISON_COLUMNS:
                v = r.get(key)
                lo, hi = r.get(f"{key}_lo"), r.get(f"{key}_hi")
                interval = f"[{_f(lo, fmt)}, {_f(hi, fmt)}]" if lo is not None and hi is not None else ""
                cells.append({"text": _f(v, fmt), "sort": "" if v is None else repr(float(v)), "interval": interval})
            rows.append({"cells": cells, "failed": r["status"] != "ok"})
        tables.append({"anchor": f"comparison-{protocol}", "heading": f"{protocol}: ours beside the paper",
                       "leaky": leaky, "columns": ["predictor", "dataset"] + [h for _, h, _ in COMPARISON_COLUMNS],
                       "rows": rows})
    return tables


def _comparison_markdown(comparison: list[dict[str, Any]]) -> str:
    out = []
    for table in _comparison_tables(comparison):
        out += [f"### {table['heading']}" + (f" · {LEAKY_NOTE}" if table["leaky"] else ""), "",
                "| " + " | ".join(table["columns"]) + " |", "|:--|:--|" + "--:|" * (len(table["columns"]) - 2)]
        out += ["| " + " | ".join(c["text"] for c in row["cells"]) + " |" for row in table["rows"]]
        out.append("")
    out += [f"- {key}: {text}" for key, text in COMPARISON_LEGEND]
    return "\n".join(out)


def _figure_sections(report: ReportDirectory, datasets: list[str], options: FigureOptions | None
                     ) -> list[FigureSection]:
    """Per protocol: reliability diagrams, per-step curves and one sample window per dataset."""
    sections = []
    for protocol in PROTOCOLS_COMPARED:
        run = load_run(report.leaderboard(protocol).leaderboard)
        flag = " (LEAKY)" if any(bool(r.fact("leaky")) for r in run.records) else ""
        for s in leaderboard_figures(run, report.figures / protocol, options, datasets=datasets,
                                     max_windows=1, kinds=("reliability", "steps", "windows")):
            s.anchor = f"{protocol}-{s.anchor}"
            s.title = f"{protocol}{flag}: {s.title[0].lower()}{s.title[1:]}"
            sections.append(s)
    return sections


def _write_reports(report: ReportDirectory, comparison, outputs: dict[str, CompareOutput], findings, sections,
                   seconds) -> tuple[Path, Path]:
    """``report.html`` (self-contained) and ``report.md`` (figures as files beside it), from one set of templates."""
    rows = [r for o in outputs.values() for r in o.rows]
    groups = group_rows(rows)
    leaderboards, shown = [], {}
    for g in groups:
        specs = select_metrics(None, g.protocol, g.rows)
        shown.update({m.key: m for m in specs})
        leaderboards.append(table_model(g, specs, intervals=True))
    setting = (f"Setting: observe {PAPER_SETTING['obs_len']} steps, predict {PAPER_SETTING['pred_len']} (0.4 s a "
               f"step), dropout p = {PAPER_SETTING['dropout']}, N = {PAPER_SETTING['mc_samples']} MC passes; "
               f"{', '.join(d.upper() for d in PAPER_SETTING['datasets'])}; constant velocity (`cv`) as a reference "
               "the paper did not run.")
    comparison_tables = _comparison_tables(comparison)
    figure_sections = figure_context(sections)
    toc = [{"anchor": "comparison", "title": "Ours beside the paper",
            "children": [{"anchor": t["anchor"], "title": t["heading"] + (" (LEAKY)" if t["leaky"] else "")}
                         for t in comparison_tables]},
           {"anchor": "findings", "title": "What the numbers say", "children": []},
           {"anchor": "protocols", "title": "The protocols", "children": []},
           {"anchor": "leaderboard", "title": "Leaderboards",
            "children": [{"anchor": t["anchor"], "title": t["heading"] + (" (LEAKY)" if t["leaky"] else "")}
                         for t in leaderboards]},
           {"anchor": "metrics", "title": "Metrics", "children": []}]
    toc += [{"anchor": s["anchor"], "title": s["title"], "children": []} for s in figure_sections]
    common = dict(title="Reproduction of the MC-dropout paper's Table 1", citation=PAPER_CITATION,
                  seconds=f"{seconds:.0f}", leaky_note=LEAKY_NOTE, legend_entries=metric_legend(
                      [m for m in COLUMN_METRICS if m.key in shown]), comparison_legend=COMPARISON_LEGEND)
    html_text = render_template(
        "reproduce.html.j2", **common, version=_version(rows), toc=toc,
        subtitle=f"Source of the published numbers: {PAPER_CITATION}.",
        setting_html=markdown_html(setting), findings_html=markdown_html(findings_markdown(findings)),
        protocols_html=markdown_html(_PROTOCOL_TEXT), comparison_tables=comparison_tables,
        leaderboards=leaderboards, failures=failures(groups), figure_sections=figure_sections,
        notes_html=markdown_html("; ".join(notes(True)).replace("*", r"\*") + ".", inline=True),
    )
    html_path = atomic_write_text(report.html, html_text)
    number = 0
    md_figures = []
    for s in sections:
        items = []
        for f in s.figures:
            number += 1
            items.append({"path": Path(f.path).relative_to(report.root).as_posix(), "alt": f.alt, "caption": f.caption,
                          "number": number})
        md_figures.append({"title": s.title, "intro": s.intro, "figures": items})
    md_text = render_template(
        "reproduce.md.j2", **common, setting=setting, findings=findings_markdown(findings),
        protocols=_PROTOCOL_TEXT, comparison=_comparison_markdown(comparison),
        leaderboards=render_leaderboard(rows, ViewOptions(fmt="markdown", intervals=True)),
        figure_sections=md_figures,
    )
    md_path = atomic_write_text(report.markdown, md_text)
    return html_path, md_path


def _version(rows: list[dict[str, Any]]) -> str:
    return next((str(r["toolkit_version"]) for r in rows if r.get("toolkit_version")), "")


def _configs(datasets: list[str], predictors: list[str] | None, seed: int, data_dir: str | Path | None, quick: bool,
             overrides: dict[str, Any] | None) -> dict[str, CompareConfig]:
    """The comparison of each protocol compared, in Table 1's setting."""
    predictors = predictors or list(PAPER_TABLE1) + list(REFERENCE_PREDICTORS)
    params = {"dropout": PAPER_SETTING["dropout"], "mc_samples": PAPER_SETTING["mc_samples"], **(overrides or {})}
    return {protocol: CompareConfig(datasets=datasets, predictors=predictors, protocol=protocol,
                                    obs_len=PAPER_SETTING["obs_len"], pred_len=PAPER_SETTING["pred_len"],
                                    seeds=[seed], data_dir=data_dir, quick=quick, overrides=params)
            for protocol in PROTOCOLS_COMPARED}


def plan_reproduce(
    out_dir: str | Path,
    *,
    data_dir: str | Path | None = None,
    datasets: list[str] | None = None,
    predictors: list[str] | None = None,
    seed: int = 0,
    quick: bool = False,
    overrides: dict[str, Any] | None = None,
    aggregate: AggregateOptions | None = None,
    run: RunOptions | None = None,
    force: bool = False,
) -> dict[str, GridPlan]:
    """What :func:`run_reproduce` would run, per protocol, every option and data file checked; nothing is run or
    written (see :func:`toolkit.experiments.compare.plan_grid`). The parameters are those of
    :func:`run_reproduce`."""
    report = ReportDirectory(out_dir)
    configs = _configs(datasets or list(PAPER_SETTING["datasets"]), predictors, seed, data_dir, quick, overrides)
    return {protocol: plan_grid([config], out=report.leaderboard(protocol).leaderboard, run=run,
                                aggregate=aggregate, force=force)
            for protocol, config in configs.items()}


def run_reproduce(
    out_dir: str | Path,
    *,
    data_dir: str | Path | None = None,
    datasets: list[str] | None = None,
    predictors: list[str] | None = None,
    seed: int = 0,
    quick: bool = False,
    overrides: dict[str, Any] | None = None,
    aggregate: AggregateOptions | None = None,
    run: RunOptions | None = None,
    figure_options: FigureOptions | None = None,
    force: bool = False,
) -> ReproduceResult:
    """Run Table 1's setting under ``random`` and ``within`` and write the reports into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Receives ``table1_random.csv``, ``table1_within.csv`` (with their side
        files and run stores), ``figures/``, ``report.html`` and ``report.md``
        (:class:`toolkit.results.layout.ReportDirectory`).
    predictors : list of str, optional
        Default: the six variants of the paper plus constant velocity.
    quick : bool
        Small training budgets (for a fast look; not the paper's recipe).
    aggregate : AggregateOptions, optional
        Bootstrap resamples, level and seed of both leaderboards.
    run : RunOptions, optional
        How the jobs run (see :func:`toolkit.experiments.compare.run_grid`).
    figure_options : FigureOptions, optional
        Formats and resolution of the figures (default: 200 dpi PNG and PDF).
    force : bool
        Replace leaderboards of ``out_dir`` that hold rows of another run
        (see :func:`toolkit.experiments.compare.check_rows_kept`).
    """
    t0 = time.perf_counter()
    report = ReportDirectory(out_dir)
    datasets = datasets or list(PAPER_SETTING["datasets"])
    outputs: dict[str, CompareOutput] = {}
    for protocol, config in _configs(datasets, predictors, seed, data_dir, quick, overrides).items():
        outputs[protocol] = run_grid([config], out=report.leaderboard(protocol).leaderboard, run=run,
                                     aggregate=aggregate, force=force)
    comparison = comparison_rows({p: o.rows for p, o in outputs.items()})
    speeds = _speeds(data_dir, datasets)
    sections = _figure_sections(report, datasets, figure_options)
    figures = [f.path for sec in sections for f in sec.figures]
    findings = _findings(comparison, speeds)
    html_path, md_path = _write_reports(report, comparison, outputs, findings, sections, time.perf_counter() - t0)
    return ReproduceResult(comparison, outputs, html_path, md_path, figures, speeds, findings)
