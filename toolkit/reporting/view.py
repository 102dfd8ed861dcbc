"""The printed forms of a leaderboard: a terminal table, Markdown, LaTeX, CSV and JSON.

Everything here is driven by the metric table (:mod:`toolkit.metrics.table`):
a metric is named by its CSV column everywhere, its format gives the digits,
its direction decides which value is best (lower, higher, or nearest a
target such as 95 % coverage) and how rows are sorted. Rows come from
:func:`toolkit.results.aggregate.aggregate_records` or, typed back, from a
saved CSV (:func:`toolkit.results.leaderboard.read_leaderboard`); both
render the same.

Rows are shown in groups, one per (swept value, window rule, stratum, dataset, protocol),
the means over datasets last; rows of a stratum of the test windows
(``compare --by``) come after the rows over all windows, their stratum in the
title. Leaky protocols are flagged ``LEAKY`` in every group title. The
terminal table keeps within a width (100 columns by default): the default
view shows the headline metrics of the protocol
(:func:`toolkit.metrics.table.view_keys`) and the scene metrics
(:data:`toolkit.metrics.table.SCENE_VIEW_KEYS`) where the rows have them, and
wider selections are cut into several tables that each fit. A legend under
the tables explains every metric shown.
"""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from toolkit.choices import FORMATS
from toolkit.errors import ConfigError, did_you_mean
from toolkit.metrics.table import (
    COLUMN_METRICS,
    ROW_SUMMARIES,
    SCENE_METRICS,
    SCENE_VIEW_KEYS,
    MetricSpec,
    metric_spec,
    view_keys,
)
from toolkit.names import terminal_text
from toolkit.results.leaderboard import csv_text, is_missing

__all__ = [
    "FORMATS", "ViewOptions", "Group", "select_metrics", "group_rows", "best_rows", "render_leaderboard",
    "terminal_rows",
    "render_baseline", "metric_legend", "format_value", "format_interval", "notes", "failures", "LEAKY_NOTE",
    "ONLINE_MARK", "ONLINE_NOTE", "is_online_row", "predictor_label",
]


#: How a leaky protocol is flagged in titles.
LEAKY_NOTE = "LEAKY: train and test windows overlap"

#: How a row that learned from the test stream's delayed truths (``+aci``) is marked beside its predictor.
ONLINE_MARK = " [online]"
#: The note explaining :data:`ONLINE_MARK`.
ONLINE_NOTE = ("[online]: recalibrated on the test stream from delayed truths (adaptive conformal), "
               "not an offline forecast")

BEST_MARK = "*"
_TAG_COLUMNS = ("sweep_param", "sweep_value", "windows", "stratum")
#: The stratum of rows over all test windows (not named in titles).
_WHOLE = "all"


@dataclass(frozen=True)
class ViewOptions:
    """How a leaderboard is shown.

    Parameters
    ----------
    fmt : str
        One of :data:`FORMATS`.
    metrics : sequence of str, optional
        Metric keys, or ``["all"]`` for every metric; ``None`` for the
        default view of each group's protocol.
    intervals : bool
        Show the 95 % bootstrap interval of every value (``[lo, hi]``).
    width : int
        Terminal width the ``table`` format keeps within.
    color : bool
        ANSI colours and bold in the ``table`` format.
    sort : str, optional
        Metric key rows are sorted by, best first (default: the first shown
        metric with a better side).
    legend : bool
        The ``table`` format's legend of the metrics and marks under the
        tables (off for a table shown before the rest, whose legend follows).
    """

    fmt: str = "table"
    metrics: Sequence[str] | None = None
    intervals: bool = False
    width: int = 100
    color: bool = False
    sort: str | None = None
    legend: bool = True

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise ConfigError(f"unknown --format {self.fmt!r}{did_you_mean(self.fmt, FORMATS)}; "
                              f"known: {', '.join(FORMATS)}")
        if self.width < 40:
            raise ConfigError(f"the table width must be at least 40 columns, got {self.width}")
        if self.metrics is not None:
            select_metrics(self.metrics)
        if self.sort is not None:
            _known_metric(self.sort, "--sort")


@dataclass
class Group:
    """Rows shown together: one dataset under one protocol (and one swept value)."""

    dataset: str
    protocol: str
    leaky: bool
    tags: dict[str, Any]
    rows: list[dict[str, Any]] = field(default_factory=list)

    @property
    def stratum(self) -> str | None:
        """The stratum of the test windows the rows score (``compare --by``); ``None`` for all windows."""
        s = self.tags.get("stratum")
        return None if s is None or str(s) == _WHOLE else str(s)

    @property
    def title(self) -> str:
        """``"eth · within"``, ``"dropout = 0.2 · mean over datasets · random · LEAKY: ..."``,
        ``"zara1 · loo · stratum linear"``, ``"eth · loo · windows cvm"`` (a window rule other than the default)."""
        parts = []
        if self.tags.get("sweep_param") is not None:
            parts.append(f"{self.tags['sweep_param']} = {self.tags.get('sweep_value')}")
        parts.append("mean over datasets" if self.dataset == "mean" else self.dataset)
        parts.append(self.protocol)
        if self.tags.get("windows") is not None:
            parts.append(f"windows {self.tags['windows']}")
        if self.stratum is not None:
            parts.append(f"stratum {self.stratum}")
        if self.leaky:
            parts.append(LEAKY_NOTE)
        return " · ".join(parts)

    @property
    def anchor(self) -> str:
        """A name usable as an HTML id."""
        bits = [str(v) for v in self.tags.values() if v is not None] + [self.dataset, self.protocol]
        return "-".join("".join(c if c.isalnum() else "_" for c in b) for b in bits)


def _known_metric(key: str, option: str, *, or_all: bool = False) -> MetricSpec:
    """The metric ``key``; ``or_all``: the option also takes ``all`` (``--metrics``, not ``--sort``)."""
    try:
        return metric_spec(key)
    except KeyError:
        keys = [m.key for m in COLUMN_METRICS]
        known = ("'all' or " if or_all else "") + ", ".join(keys)
        raise ConfigError(f"unknown metric {key!r} in {option}{did_you_mean(key, keys)}; known: {known}") from None


def select_metrics(metrics: Sequence[str] | str | None, protocol: str | None = None,
                   rows: Sequence[dict[str, Any]] | None = None) -> list[MetricSpec]:
    """The metrics to show.

    Parameters
    ----------
    metrics : str or sequence of str, optional
        Keys (a list, or comma-separated text), ``"all"``, or ``None`` for
        the default view of ``protocol``: its headline metrics, then the
        scene metrics of :data:`~toolkit.metrics.table.SCENE_VIEW_KEYS`.
    protocol : str, optional
    rows : sequence of dict, optional
        The rows shown: the default view and ``"all"`` leave out scene
        metrics and row summaries (:data:`~toolkit.metrics.table.ROW_SUMMARIES`)
        that none of them has (windows without neighbours, deterministic
        predictors only, or a CSV written before they existed).

    Raises
    ------
    ConfigError
        For an unknown key (with the closest known one).
    """
    if isinstance(metrics, str):
        metrics = [t.strip() for t in metrics.split(",") if t.strip()]
    optional = {m.key for m in [*SCENE_METRICS, *ROW_SUMMARIES]}
    absent = set() if rows is None else {k for k in optional if all(is_missing(r.get(k)) for r in rows)}
    if not metrics:
        return [metric_spec(k) for k in [*view_keys(protocol), *SCENE_VIEW_KEYS] if k not in absent]
    if [m.lower() for m in metrics] == ["all"]:
        return [m for m in COLUMN_METRICS if m.key not in absent]
    return [_known_metric(k, "--metrics", or_all=True) for k in dict.fromkeys(metrics)]


def format_value(spec: MetricSpec, value: Any) -> str:
    """A value in the metric's format; ``""`` when missing."""
    return "" if is_missing(value) else spec.fmt.format(float(value))


def format_interval(spec: MetricSpec, row: dict[str, Any], compact: bool = False) -> str:
    """``[lo, hi]`` (``lo–hi`` when compact) with one decimal less than the value (at least one), or ``""``."""
    lo, hi = row.get(f"{spec.key}_lo"), row.get(f"{spec.key}_hi")
    if is_missing(lo) or is_missing(hi):
        return ""
    fmt = re.sub(r"\.(\d)f", lambda m: f".{max(1, int(m.group(1)) - 1)}f", spec.fmt)
    lo_text, hi_text = fmt.format(float(lo)), fmt.format(float(hi))
    return f"{lo_text}\u2013{hi_text}" if compact else f"[{lo_text}, {hi_text}]"


def _tags(row: dict[str, Any]) -> dict[str, Any]:
    return {k: row.get(k) for k in _TAG_COLUMNS if not is_missing(row.get(k))}


def _failed(row: dict[str, Any]) -> bool:
    return str(row.get("status") or "ok") != "ok"


def group_rows(rows: Iterable[dict[str, Any]], sort: str | None = None,
               metrics: Sequence[MetricSpec] | None = None) -> list[Group]:
    """Rows in display groups, each sorted best first; per protocol, the means over datasets last.

    Parameters
    ----------
    rows : iterable of dict
        Leaderboard rows (typed: numbers, booleans, ``None``).
    sort : str, optional
        Metric key to sort by; default the first of ``metrics`` (else of the
        group's default view) that has a better side.
    metrics : sequence of MetricSpec, optional
    """
    groups: dict[tuple, Group] = {}
    for r in rows:
        tags = _tags(r)
        key = (json.dumps(tags, sort_keys=True, default=str), str(r["dataset"]), str(r["protocol"]))
        g = groups.setdefault(key, Group(str(r["dataset"]), str(r["protocol"]), False, tags))
        g.rows.append(r)
        g.leaky = g.leaky or bool(r.get("leaky"))
    # swept values, then protocols, in the order they first appear; the means over datasets last in each
    tag_order = list(dict.fromkeys(json.dumps(g.tags, sort_keys=True, default=str) for g in groups.values()))
    protocol_order = list(dict.fromkeys(g.protocol for g in groups.values()))
    ordered = sorted(groups.values(), key=lambda g: (tag_order.index(json.dumps(g.tags, sort_keys=True, default=str)),
                                                      protocol_order.index(g.protocol), g.dataset == "mean"))
    for g in ordered:
        shown = list(metrics) if metrics else select_metrics(None, g.protocol, g.rows)
        by = metric_spec(sort) if sort else next((m for m in shown if m.direction is not None), None)

        def order(r: dict[str, Any], by: MetricSpec | None = by) -> tuple:
            badness = by.badness(None if is_missing(r.get(by.key)) else float(r[by.key])) if by else 0.0
            return (_failed(r), badness, str(r["predictor"]))

        g.rows.sort(key=order)
    return ordered


def best_rows(rows: Sequence[dict[str, Any]], spec: MetricSpec) -> set[int]:
    """Positions of the rows holding the best value of a metric (ties all marked).

    Nothing is marked for a metric without a better side, or when fewer than
    two successful rows have a value.
    """
    if spec.direction is None:
        return set()
    scored = [(i, spec.badness(float(r[spec.key]))) for i, r in enumerate(rows)
              if not _failed(r) and not is_missing(r.get(spec.key))]
    if len(scored) < 2:
        return set()
    best = min(b for _, b in scored)
    return {i for i, b in scored if math.isclose(b, best, rel_tol=1e-12, abs_tol=1e-12)}


def metric_legend(specs: Sequence[MetricSpec]) -> list[tuple[str, str]]:
    """``(key, explanation)`` per metric: what it is, its unit, which side is better."""
    out = []
    for m in specs:
        unit = f"{m.unit}, " if m.unit else ""
        out.append((m.key, f"{m.description or m.display}; {unit}{m.direction_text}"))
    return out


def is_online_row(row: dict[str, Any]) -> bool:
    """Whether a leaderboard row (typed or read as text) is an online one."""
    return str(row.get("online")).strip().lower() == "true"


def predictor_label(row: dict[str, Any]) -> str:
    """The predictor's name as a table shows it: with :data:`ONLINE_MARK` on an online row."""
    return str(row["predictor"]) + (ONLINE_MARK if is_online_row(row) else "")


def notes(intervals: bool, compact: bool = False, online: bool = False) -> list[str]:
    """The lines explaining the marks of a table (best value, empty cells, intervals, online rows)."""
    notes = [f"{BEST_MARK} best in its column (lower, higher or nearest the nominal value, as the legend says)",
             "empty: does not apply (probabilistic metric of a deterministic forecaster)"]
    if intervals:
        notes.append(("second line, lo\u2013hi" if compact else "[lo, hi]")
                     + ": 95 % bootstrap interval, resampling pedestrians")
    if online:
        notes.append(ONLINE_NOTE)
    return notes


def _any_online(groups: Sequence[Group]) -> bool:
    return any(is_online_row(r) for g in groups for r in g.rows)


def failures(groups: Sequence[Group]) -> list[str]:
    """One line per failed row: who failed where, and why."""
    return [f"{r['predictor']} on {g.dataset} ({g.protocol}) failed: {r.get('error') or 'no reason recorded'}"
            for g in groups for r in g.rows if _failed(r)]


# -- terminal ----------------------------------------------------------------------------------------------------


def _rich_table(group: Group, specs: Sequence[MetricSpec], options: ViewOptions):
    from rich import box
    from rich.table import Table
    from rich.text import Text

    table = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, padding=(0, 1), collapse_padding=True)
    table.add_column("predictor", no_wrap=True)
    table.add_column("n", justify="right", no_wrap=True)
    for m in specs:
        table.add_column(m.key, justify="right", no_wrap=True)
    best = {m.key: best_rows(group.rows, m) for m in specs}
    for i, r in enumerate(group.rows):
        cells = [Text(predictor_label(r), style="red" if _failed(r) else ""),
                 Text("" if is_missing(r.get("n_windows")) else str(r["n_windows"]))]
        for m in specs:
            if _failed(r):
                cells.append(Text("failed", style="red"))
                continue
            marked = i in best[m.key]
            text = Text(format_value(m, r.get(m.key)) + (BEST_MARK if marked else " "),
                        style="bold green" if marked else "")
            if options.intervals and format_interval(m, r):
                text.append("\n" + format_interval(m, r, compact=True) + " ", style="dim")
            cells.append(text)
        table.add_row(*cells)
    return table


def _table_width(console, table) -> int:
    from rich.measure import Measurement

    return Measurement.get(console, console.options.update(max_width=100_000), table).maximum


def _chunks(group: Group, specs: Sequence[MetricSpec], options: ViewOptions, console) -> list[list[MetricSpec]]:
    """The metrics cut into runs whose tables each fit the width (at least one metric per table)."""
    chunks: list[list[MetricSpec]] = []
    current: list[MetricSpec] = []
    for m in specs:
        trial = current + [m]
        if current and _table_width(console, _rich_table(group, trial, options)) > options.width:
            chunks.append(current)
            current = [m]
        else:
            current = trial
    if current or not chunks:
        chunks.append(current)
    return chunks


def _render_table(groups: Sequence[Group], options: ViewOptions) -> str:
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    buf = io.StringIO()
    console = Console(file=buf, width=options.width, force_terminal=options.color, no_color=not options.color,
                      color_system="standard" if options.color else None, highlight=False, emoji=False,
                      legacy_windows=False)
    shown: dict[str, MetricSpec] = {}
    for g in groups:
        specs = select_metrics(options.metrics, g.protocol, g.rows)
        chunks = _chunks(g, specs, options, console)
        for k, chunk in enumerate(chunks):
            title = g.title + (f" ({k + 1}/{len(chunks)})" if len(chunks) > 1 else "")
            console.print(Text(title, style="bold red" if g.leaky else "bold"))
            console.print(_rich_table(g, chunk, options))
            console.print()
        shown.update({m.key: m for m in specs})
    if options.legend:
        legend = Table.grid(padding=(0, 2))
        legend.add_column(no_wrap=True, style="bold")
        legend.add_column(overflow="fold")
        for key, text in metric_legend([m for m in COLUMN_METRICS if m.key in shown]):
            legend.add_row(key, text)
        console.print(legend)
        for note in notes(options.intervals, compact=True, online=_any_online(groups)):
            console.print(Text(note, style="dim"))
    for line in failures(groups):
        console.print(Text(line, style="red"))
    return "\n".join(line.rstrip() for line in buf.getvalue().rstrip().splitlines())


# -- Markdown and LaTeX ------------------------------------------------------------------------------------------


def _markup_cells(group: Group, specs: Sequence[MetricSpec], options: ViewOptions, escape: Callable[[str], str],
                  bold: Callable[[str], str], interval: Callable[[str], str]) -> list[list[str]]:
    """The cells of each row of a group in a text markup: the predictor, ``n``, then one per metric.

    ``escape`` quotes the predictor's name, ``bold`` marks a value best in its column and ``interval``
    sets off a bootstrap interval (shown with ``options.intervals``).
    """
    best = {m.key: best_rows(group.rows, m) for m in specs}
    rows = []
    for i, r in enumerate(group.rows):
        cells = [escape(predictor_label(r)), "" if is_missing(r.get("n_windows")) else str(r["n_windows"])]
        for m in specs:
            if _failed(r):
                cells.append("failed")
                continue
            value = format_value(m, r.get(m.key))
            value = bold(value) if i in best[m.key] else value
            if options.intervals and format_interval(m, r):
                value += interval(format_interval(m, r))
            cells.append(value)
        rows.append(cells)
    return rows


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def _render_markdown(groups: Sequence[Group], options: ViewOptions) -> str:
    out: list[str] = []
    shown: dict[str, MetricSpec] = {}
    for g in groups:
        specs = select_metrics(options.metrics, g.protocol, g.rows)
        shown.update({m.key: m for m in specs})
        out += [f"### {g.title}", "", "| predictor | n | " + " | ".join(f"`{m.key}`" for m in specs) + " |",
                "|:--|--:|" + "--:|" * len(specs)]
        for cells in _markup_cells(g, specs, options, _md_escape, lambda v: f"**{v}**", lambda t: f" {t}"):
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    legend = metric_legend([m for m in COLUMN_METRICS if m.key in shown])
    out += [f"- `{key}`: {_md_escape(text)}" for key, text in legend]
    online = _any_online(groups)
    out += [f"- {note.replace(BEST_MARK, 'bold:', 1)}" for note in notes(options.intervals, online=online)]
    out += [f"- {_md_escape(line)}" for line in failures(groups)]
    return "\n".join(out)


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def _tex(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(c, c) for c in text).replace("·", "--").replace("²", "$^2$")


def _render_latex(groups: Sequence[Group], options: ViewOptions) -> str:
    out = ["% needs \\usepackage{booktabs}"]
    for g in groups:
        specs = select_metrics(options.metrics, g.protocol, g.rows)
        legend = "; ".join(f"\\texttt{{{_tex(k)}}}: {_tex(t)}" for k, t in metric_legend(specs))
        out += ["\\begin{table}[t]", "\\centering", "\\small",
                f"\\caption{{{_tex(g.title)}. Bold: best in its column. {legend}.}}",
                "\\begin{tabular}{l r " + "r " * len(specs) + "}", "\\toprule",
                "predictor & $n$ & " + " & ".join(f"\\texttt{{{_tex(m.key)}}}" for m in specs) + " \\\\",
                "\\midrule"]
        for cells in _markup_cells(g, specs, options, _tex, lambda v: f"\\textbf{{{v}}}" if v else v,
                                   lambda t: f" {{\\scriptsize {t}}}"):
            out.append(" & ".join(cells) + " \\\\")
        out += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    return "\n".join(out).rstrip()


# -- CSV and JSON ------------------------------------------------------------------------------------------------


def _records(groups: Sequence[Group], options: ViewOptions) -> tuple[list[str], list[dict[str, Any]]]:
    columns: list[str] = []
    records = []
    for g in groups:
        specs = select_metrics(options.metrics, g.protocol, g.rows)
        cols = ["dataset", "protocol", *g.tags, "predictor", "n_windows"]
        for m in specs:
            cols += [m.key] + ([f"{m.key}_lo", f"{m.key}_hi"] if options.intervals else [])
        cols += ["leaky", "online", "status"]
        columns += [c for c in cols if c not in columns]
        for r in g.rows:
            rec = {c: (None if is_missing(r.get(c)) else r.get(c)) for c in cols}
            rec["leaky"] = g.leaky
            rec["online"] = is_online_row(r)
            rec["status"] = r.get("status") or "ok"
            records.append(rec)
    return columns, records


def _render_csv(groups: Sequence[Group], options: ViewOptions) -> str:
    columns, records = _records(groups, options)
    return csv_text(records, columns).rstrip("\n")  # text cells quoted as in the CSV files


def _render_json(groups: Sequence[Group], options: ViewOptions) -> str:
    _, records = _records(groups, options)
    return json.dumps(records, indent=1)


def terminal_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Copies of rows whose texts show control characters as escapes (:func:`toolkit.names.terminal_text`)."""
    return [{k: terminal_text(v) if isinstance(v, str) else v for k, v in r.items()} for r in rows]


_RENDERERS = {"table": _render_table, "markdown": _render_markdown, "latex": _render_latex, "csv": _render_csv,
              "json": _render_json}


def render_leaderboard(rows: Iterable[dict[str, Any]], options: ViewOptions | None = None) -> str:
    """A leaderboard in one of :data:`FORMATS`.

    Parameters
    ----------
    rows : iterable of dict
        Leaderboard (or sweep) rows, typed as
        :func:`toolkit.results.aggregate.aggregate_records` returns them or
        :func:`toolkit.results.leaderboard.read_leaderboard` reads them.
    options : ViewOptions, optional

    Returns
    -------
    str
        Without a trailing newline. Control characters in names and errors
        are shown as escapes (:func:`toolkit.names.terminal_text`), in every
        format: a name cannot drive the terminal the text is printed on.
    """
    options = options or ViewOptions()
    rows = list(rows) if options.fmt == "json" else terminal_rows(rows)  # JSON escapes control characters itself
    if not rows:
        return "no results"
    metrics = select_metrics(options.metrics) if options.metrics else None
    groups = group_rows(rows, options.sort, metrics)
    return _RENDERERS[options.fmt](groups, options)


# -- paired differences to a baseline ----------------------------------------------------------------------------


def _verdict(row: dict[str, Any]) -> str:
    if row.get("excludes_zero") is None:
        return ""  # no resamples, no interval
    if not row["excludes_zero"]:
        return "unclear"
    better = row.get("better")
    return "differs" if better is None else ("better" if better else "worse")


def render_baseline(rows: Sequence[dict[str, Any]], *, width: int = 100, color: bool = False) -> str:
    """Paired differences ``predictor - baseline`` as a terminal table, a verdict per row.

    The verdict is ``better`` or ``worse`` (by the metric table's direction:
    coverage and CS judged by their distance to the nominal level) only where
    the 95 % interval of the difference excludes zero.

    Parameters
    ----------
    rows : sequence of dict
        Rows of :func:`toolkit.results.aggregate.baseline_rows` (or of the
        typed ``<out>.baseline.csv``).
    """
    from rich import box
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    if not rows:
        return "no paired differences (the baseline shares no test windows with the others)"
    rows = terminal_rows(rows)
    baseline = str(rows[0]["baseline"])
    buf = io.StringIO()
    console = Console(file=buf, width=width, force_terminal=color, no_color=not color,
                      color_system="standard" if color else None, highlight=False, emoji=False)
    table = Table(title=Text(f"paired differences to {baseline} (predictor - {baseline}, same test windows)",
                             style="bold"), title_justify="left", box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False,
                  collapse_padding=True)
    for name, justify in [("dataset", "left"), ("predictor", "left"), ("metric", "left"), ("value", "right"),
                          (baseline, "right"), ("difference", "right"), ("95 % interval", "right"),
                          ("verdict", "left")]:
        table.add_column(name, justify=justify, no_wrap=True)
    for r in rows:
        spec = metric_spec(str(r["metric"]))
        diff_fmt = spec.fmt.replace("{:", "{:+") if "+" not in spec.fmt else spec.fmt
        interval = "" if is_missing(r.get("lo")) else f"[{diff_fmt.format(r['lo'])}, {diff_fmt.format(r['hi'])}]"
        verdict = _verdict(r)
        style = {"better": "green", "worse": "red"}.get(verdict, "dim")
        table.add_row(str(r["dataset"]), str(r["predictor"]), spec.key, format_value(spec, r["value"]),
                      format_value(spec, r["baseline_value"]), diff_fmt.format(r["difference"]), interval,
                      Text(verdict, style=style))
    console.print(table)
    console.print(Text("verdict: better or worse only where the 95 % interval of the difference excludes zero, "
                       "else unclear; coverage and CS are judged by their distance to the nominal level",
                       style="dim"))
    return "\n".join(line.rstrip() for line in buf.getvalue().rstrip().splitlines())
