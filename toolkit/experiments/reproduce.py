"""The reproduction report: the seed paper's Table 1 setting under its split and ours.

Runs the six network variants (and constant velocity as a reference) on ETH,
ZARA1 and ZARA2, 8 -> 12 steps, p = 0.2, N = 30, under the paper's
``random`` split and the leakage-free ``within`` protocol, puts our ADE/FDE
beside the published ones, and writes a self-contained HTML report (figures
embedded) and a Markdown one (figures as files next to it).
"""

from __future__ import annotations

import base64
import html
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import atomic_write_text
from toolkit.data.protocols import make_split
from toolkit.evaluation.aggregate import AggregateOptions
from toolkit.experiments.compare import CompareConfig, CompareOutput, run_grid
from toolkit.experiments.figures import (
    covariance_figure,
    load_run,
    reliability_figure,
    window_figure,
)
from toolkit.experiments.layout import ReportDirectory
from toolkit.experiments.paper import PAPER_CITATION, PAPER_SETTING, PAPER_TABLE1
from toolkit.runs.runner import RunOptions

__all__ = ["ReproduceResult", "run_reproduce", "comparison_rows", "format_comparison", "PROTOCOLS_COMPARED"]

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


def comparison_rows(rows_by_protocol: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Our ADE/FDE beside the paper's, per (protocol, predictor, dataset), with the differences."""
    out = []
    for protocol, rows in rows_by_protocol.items():
        index = {(r["dataset"], r["predictor"]): r for r in rows}
        for predictor, per_dataset in PAPER_TABLE1.items():
            for dataset, (p_ade, p_fde) in per_dataset.items():
                r = index.get((dataset, predictor))
                ade = r.get("ade") if r and r.get("status") == "ok" else None
                fde = r.get("fde") if r and r.get("status") == "ok" else None
                out.append({
                    "protocol": protocol, "predictor": predictor, "dataset": dataset,
                    "ade": ade, "fde": fde, "paper_ade": p_ade, "paper_fde": p_fde,
                    "ade_diff": None if ade is None else ade - p_ade,
                    "fde_diff": None if fde is None else fde - p_fde,
                    "cs_x": r.get("cs_x") if r else None, "cs_y": r.get("cs_y") if r else None,
                    "coverage_95": r.get("coverage_95") if r else None,
                })
    return out


def _f(v: Any, fmt: str = "{:.2f}") -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def format_comparison(rows: list[dict[str, Any]]) -> str:
    """A text table: ours / paper / difference of ADE and FDE per protocol, predictor and dataset."""
    head = ["protocol", "predictor", "dataset", "ADE", "paper", "diff", "FDE", "paper", "diff", "CS_x", "CS_y"]
    body = [[r["protocol"], r["predictor"], r["dataset"], _f(r["ade"]), _f(r["paper_ade"]),
             _f(r["ade_diff"], "{:+.2f}"), _f(r["fde"]), _f(r["paper_fde"]), _f(r["fde_diff"], "{:+.2f}"),
             _f(r["cs_x"], "{:.1f}"), _f(r["cs_y"], "{:.1f}")] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    lines = ["  ".join(c.rjust(w) if i > 2 else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()
             for cells in [head, ["-" * w for w in widths]] + body]
    return "\n".join(lines)


def _speeds(data_dir: str | Path | None, datasets: list[str]) -> dict[str, dict[str, float]]:
    """Mean walking speed (m/s) of the train and test windows per dataset and protocol."""
    out: dict[str, dict[str, float]] = {}
    for protocol in PROTOCOLS_COMPARED:
        for d in datasets:
            s = make_split(d, protocol, data_dir=data_dir)
            speed = lambda w: float(np.mean(np.linalg.norm(np.diff(w.obs, axis=1), axis=-1)) / w.dt)  # noqa: E731
            out[f"{d}/{protocol}"] = {"train": speed(s.train), "test": speed(s.test),
                                      "n_train": len(s.train), "n_test": len(s.test)}
    return out


def _findings(comparison: list[dict[str, Any]], speeds: dict[str, dict[str, float]]) -> list[str]:
    """Plain statements computed from the numbers."""
    lines = []
    for protocol in PROTOCOLS_COMPARED:
        rows = [r for r in comparison if r["protocol"] == protocol and r["ade"] is not None]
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


def _img_b64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode("ascii")


def _write_reports(report: ReportDirectory, comparison, findings, figures, seconds) -> tuple[Path, Path]:
    table = format_comparison(comparison)
    md = [
        "# Reproduction of the MC-dropout paper's Table 1",
        "",
        f"Source of the published numbers: {PAPER_CITATION}.",
        "",
        f"Setting: observe {PAPER_SETTING['obs_len']} steps, predict {PAPER_SETTING['pred_len']} (0.4 s a step), "
        f"dropout p = {PAPER_SETTING['dropout']}, N = {PAPER_SETTING['mc_samples']} MC passes; "
        "ETH, ZARA1, ZARA2; ADE/FDE in metres.",
        "",
        "## Ours beside the paper",
        "",
        "```",
        table,
        "```",
        "",
        "## What the numbers say",
        "",
        *[f"- {line}" if not line.startswith("  ") else line for line in findings],
        "",
        "## The protocols",
        "",
        _PROTOCOL_TEXT,
        "",
        "## Figures",
        "",
        *[f"![{p.stem}]({p.relative_to(report.root).as_posix()})" for p in figures],
        "",
        f"Wall time of the whole run: {seconds:.0f} s.",
        "",
    ]
    md_path = atomic_write_text(report.markdown, "\n".join(md))
    rows_html = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in (
            r["protocol"], r["predictor"], r["dataset"], _f(r["ade"]), _f(r["paper_ade"]), _f(r["ade_diff"], "{:+.2f}"),
            _f(r["fde"]), _f(r["paper_fde"]), _f(r["fde_diff"], "{:+.2f}"), _f(r["cs_x"], "{:.1f}"),
            _f(r["cs_y"], "{:.1f}"))) + "</tr>"
        for r in comparison
    )
    head_html = "".join(f"<th>{h}</th>" for h in ["protocol", "predictor", "dataset", "ADE", "paper", "diff", "FDE",
                                                  "paper", "diff", "CS_x", "CS_y"])
    body = [
        "<!doctype html><html><head><meta charset='utf-8'><title>Reproduction report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}img{max-width:100%}</style></head><body>",
        "<h1>Reproduction of the MC-dropout paper's Table 1</h1>",
        f"<p>Source of the published numbers: {html.escape(PAPER_CITATION)}.</p>",
        f"<table><tr>{head_html}</tr>{rows_html}</table>",
        "<h2>What the numbers say</h2><ul>",
        *[f"<li>{html.escape(line.strip())}</li>" for line in findings],
        "</ul><h2>The protocols</h2>",
        f"<p>{html.escape(_PROTOCOL_TEXT)}</p><h2>Figures</h2>",
        *[f"<figure><img alt='{p.stem}' src='data:image/png;base64,{_img_b64(p)}'><figcaption>{p.stem}</figcaption>"
          "</figure>" for p in figures],
        f"<p>Wall time of the whole run: {seconds:.0f} s.</p></body></html>",
    ]
    html_path = atomic_write_text(report.html, "\n".join(body))
    return html_path, md_path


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
) -> ReproduceResult:
    """Run Table 1's setting under ``random`` and ``within`` and write the reports into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Receives ``table1_random.csv``, ``table1_within.csv`` (with their side
        files and run stores), ``figures/``, ``report.html`` and ``report.md``
        (:class:`toolkit.experiments.layout.ReportDirectory`).
    predictors : list of str, optional
        Default: the six variants of the paper plus constant velocity.
    quick : bool
        Small training budgets (for a fast look; not the paper's recipe).
    aggregate : AggregateOptions, optional
        Bootstrap resamples, level and seed of both leaderboards.
    run : RunOptions, optional
        How the jobs run (see :func:`toolkit.experiments.compare.run_grid`).
    """
    t0 = time.perf_counter()
    report = ReportDirectory(out_dir)
    datasets = datasets or list(PAPER_SETTING["datasets"])
    predictors = predictors or list(PAPER_TABLE1) + list(REFERENCE_PREDICTORS)
    params = {"dropout": PAPER_SETTING["dropout"], "mc_samples": PAPER_SETTING["mc_samples"], **(overrides or {})}
    outputs: dict[str, CompareOutput] = {}
    for protocol in PROTOCOLS_COMPARED:
        config = CompareConfig(datasets=datasets, predictors=predictors, protocol=protocol,
                               obs_len=PAPER_SETTING["obs_len"], pred_len=PAPER_SETTING["pred_len"], seeds=[seed],
                               data_dir=data_dir, quick=quick, overrides=params)
        outputs[protocol] = run_grid([config], out=report.leaderboard(protocol).leaderboard, run=run,
                                     aggregate=aggregate)
    comparison = comparison_rows({p: o.rows for p, o in outputs.items()})
    speeds = _speeds(data_dir, datasets)
    figures: list[Path] = []
    fig_dir = report.figures
    for protocol in PROTOCOLS_COMPARED:
        saved = load_run(report.leaderboard(protocol).leaderboard)
        for d in datasets:
            for p in ("cnn-lstm-mc", "lstm-mc"):
                if saved.records_of(d, p):
                    figures.append(window_figure(saved, d, p, "uncertain", fig_dir / f"{protocol}_{d}_{p}_window.png"))
                    break
            mc = [p for p in predictors if p.endswith("-mc")]
            cov = covariance_figure(saved, d, mc, fig_dir / f"{protocol}_{d}_covariance.png")
            rel = reliability_figure(saved, d, mc or None, fig_dir / f"{protocol}_{d}_reliability.png")
            figures += [f for f in (cov, rel) if f]
    findings = _findings(comparison, speeds)
    html_path, md_path = _write_reports(report, comparison, findings, figures, time.perf_counter() - t0)
    return ReproduceResult(comparison, outputs, html_path, md_path, figures, speeds, findings)
