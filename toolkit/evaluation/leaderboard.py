"""Leaderboard rows, the mean over datasets, printed tables and the CSV file.

A row is built by one function, :func:`leaderboard_row`, from the values it
shows (:class:`RowValues`): of one job, of one predictor over seeds, or of
the mean over datasets. CSV columns, in order: see :func:`leaderboard_columns`
and the metric table. Missing values (probabilistic metrics of a
deterministic predictor, rows of failed jobs) are empty cells, never zeros.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from toolkit._io import atomic_write_text
from toolkit.metrics.table import METRICS

__all__ = [
    "MetricSummary", "RowValues", "leaderboard_row", "leaderboard_columns", "write_csv", "csv_text", "read_csv",
    "format_tables", "format_sweep_tables", "format_baseline",
]

LEAD_COLUMNS = ["dataset", "protocol", "predictor", "n_windows"]
TAIL_COLUMNS = [
    "fit_seconds",
    "predict_seconds",
    "probabilistic",
    "leaky",
    "status",
    "error",
    "params",
    "fit_info",
    "toolkit_version",
    "created_at",
]


def leaderboard_columns(tags: list[str] | tuple[str, ...] = (), *, intervals: bool = True) -> list[str]:
    """Every CSV column, in order.

    Parameters
    ----------
    tags : list of str
        Extra label columns (e.g. a swept parameter), placed after ``predictor``.
    intervals : bool
        Include ``<metric>_lo``, ``<metric>_hi``, ``<metric>_seed_std``,
        ``n_seeds`` and ``seeds``.
    """
    keys = [m.key for m in METRICS]
    cols = LEAD_COLUMNS[:3] + list(tags) + LEAD_COLUMNS[3:] + keys
    if intervals:
        cols += [f"{k}_{s}" for k in keys for s in ("lo", "hi")]
        cols += [f"{k}_seed_std" for k in keys] + ["n_seeds", "seeds"]
    return cols + TAIL_COLUMNS


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))


@dataclass(frozen=True)
class MetricSummary:
    """What a row says about one metric; ``None`` where it does not apply.

    Attributes
    ----------
    value : float or None
        The metric (a mean over test windows, over seeds, or over datasets).
    lo, hi : float or None
        Bootstrap interval.
    seed_std : float or None
        Standard deviation across seeds.
    """

    value: float | None = None
    lo: float | None = None
    hi: float | None = None
    seed_std: float | None = None


NO_VALUE = MetricSummary()


@dataclass
class RowValues:
    """Everything one leaderboard row shows, before it becomes CSV cells.

    Attributes
    ----------
    labels : dict
        ``dataset``, ``protocol``, ``predictor`` and any tag columns (e.g. ``sweep_value``).
    metrics : dict
        Metric key to :class:`MetricSummary`; absent keys are empty.
    seeds : list of int
        Seeds of the jobs that succeeded.
    status, error : str
    n_windows : int or None
    fit_seconds, predict_seconds : float or None
    probabilistic, leaky : bool or None
    params, fit_info : dict or None
        Shown as JSON; ``None`` leaves the cell empty.
    toolkit_version, created_at : str or None
    """

    labels: dict[str, Any]
    metrics: dict[str, MetricSummary] = field(default_factory=dict)
    seeds: Sequence[int] = ()
    status: str = "ok"
    error: str = ""
    n_windows: int | None = None
    fit_seconds: float | None = None
    predict_seconds: float | None = None
    probabilistic: bool | None = None
    leaky: bool | None = None
    params: dict[str, Any] | None = None
    fit_info: dict[str, Any] | None = None
    toolkit_version: str | None = None
    created_at: str | None = None


def leaderboard_row(values: RowValues) -> dict[str, Any]:
    """The leaderboard row of :class:`RowValues`: column name to value (see :func:`leaderboard_columns`).

    Returns
    -------
    dict
        Labels, ``n_windows``, each metric with ``_lo``, ``_hi`` and
        ``_seed_std``, ``n_seeds``, ``seeds`` and the tail columns; ``params``
        and ``fit_info`` as JSON text.
    """
    row: dict[str, Any] = dict(values.labels)
    row["n_windows"] = values.n_windows
    for spec in METRICS:
        summary = values.metrics.get(spec.key, NO_VALUE)
        row[spec.key] = summary.value
        row[f"{spec.key}_lo"] = summary.lo
        row[f"{spec.key}_hi"] = summary.hi
        row[f"{spec.key}_seed_std"] = summary.seed_std
    row["n_seeds"] = len(values.seeds)
    row["seeds"] = ",".join(str(s) for s in values.seeds)
    row.update(
        fit_seconds=values.fit_seconds,
        predict_seconds=values.predict_seconds,
        probabilistic=values.probabilistic,
        leaky=values.leaky,
        status=values.status,
        error=values.error,
        params=None if values.params is None else _json(values.params),
        fit_info=None if values.fit_info is None else _json(values.fit_info),
        toolkit_version=values.toolkit_version,
        created_at=values.created_at,
    )
    return row


def _is_missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _cell(value: Any) -> str:
    if _is_missing(value):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def csv_text(rows: Iterable[dict[str, Any]], columns: list[str] | None = None) -> str:
    """The CSV text of rows (missing values as empty cells)."""
    columns = columns or leaderboard_columns()
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for r in rows:
        writer.writerow([_cell(r.get(c)) for c in columns])
    return buf.getvalue()


def write_csv(rows: Iterable[dict[str, Any]], path: str | Path, columns: list[str] | None = None) -> Path:
    """Write rows to ``path`` atomically (a temporary file, then a rename)."""
    return atomic_write_text(path, csv_text(rows, columns))


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """Rows of a leaderboard CSV as dictionaries of strings."""
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _fmt(spec_fmt: str, value: Any) -> str:
    return "" if _is_missing(value) else spec_fmt.format(value)


def format_table(rows: list[dict[str, Any]], title: str) -> str:
    """A fixed-width text table of rows, sorted by ADE (best first), failures last."""
    shown = [m for m in METRICS if m.printed]
    headers = ["predictor", "n"] + [m.display for m in shown] + ["fit s", "pred s", "status"]
    def key(r: dict[str, Any]) -> tuple:
        return (r["status"] != "ok", math.inf if _is_missing(r.get("ade")) else r["ade"], r["predictor"])
    body = []
    for r in sorted(rows, key=key):
        cells = [r["predictor"], "" if _is_missing(r.get("n_windows")) else str(r["n_windows"])]
        cells += [_fmt(m.fmt, r.get(m.key)) for m in shown]
        cells += [_fmt("{:.2f}", r.get("fit_seconds")), _fmt("{:.2f}", r.get("predict_seconds"))]
        cells.append("ok" if r["status"] == "ok" else f"FAILED: {r['error']}")
        body.append(cells)
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(headers)]
    def line(cells: list[str]) -> str:
        parts = [c.ljust(w) if i == 0 or i == len(cells) - 1 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))]
        return "  ".join(parts).rstrip()
    out = [title, line(headers), line(["-" * w for w in widths])]
    out += [line(b) for b in body]
    return "\n".join(out)


def format_tables(rows: list[dict[str, Any]]) -> str:
    """One table per (dataset, protocol), then the mean over datasets; leaky protocols flagged."""
    blocks = []
    keys = list(dict.fromkeys((r["dataset"], r["protocol"]) for r in rows))
    keys = [k for k in keys if k[0] != "mean"] + [k for k in keys if k[0] == "mean"]
    for dataset, protocol in keys:
        members = [r for r in rows if r["dataset"] == dataset and r["protocol"] == protocol]
        leaky = any(bool(r.get("leaky")) for r in members)
        title = f"== {dataset} ({protocol}{', LEAKY: train and test windows overlap' if leaky else ''}) =="
        if dataset == "mean":
            title = f"== mean over datasets ({protocol}{', LEAKY' if leaky else ''}) =="
        blocks.append(format_table(members, title))
    return "\n\n".join(blocks)


def format_sweep_tables(rows: list[dict[str, Any]], param: str, values: list[Any]) -> str:
    """The tables of :func:`format_tables` for each value of a sweep, under a heading per value."""
    return "\n\n".join(
        f"##### {param} = {v}\n" + format_tables([r for r in rows if r.get("sweep_value") == v]) for v in values
    )


def format_baseline(rows: list[dict[str, Any]]) -> str:
    """The paired differences to a baseline as a text table; ``*`` marks intervals excluding zero."""
    if not rows:
        return "no paired differences (the baseline shares no test windows with the others)"
    baseline = rows[0]["baseline"]
    head = ["dataset", "predictor", "metric", "value", f"{baseline}", "difference", "95% interval", ""]
    body = []
    for r in rows:
        mark = ("* better" if r["better"] else "* worse") if r["excludes_zero"] else ""
        interval = "" if r["lo"] is None else f"[{r['lo']:+.3f}, {r['hi']:+.3f}]"
        body.append([r["dataset"], r["predictor"], r["metric"], f"{r['value']:.3f}", f"{r['baseline_value']:.3f}",
                     f"{r['difference']:+.3f}", interval, mark])
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    lines = [f"== paired differences to {baseline} (predictor - baseline; * interval excludes zero) =="]
    for cells in [head, ["-" * w for w in widths]] + body:
        lines.append("  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip())
    return "\n".join(lines)
