"""Leaderboard rows and the CSV file; the printed forms are in :mod:`toolkit.reporting.view`.

A row is built by one function, :func:`leaderboard_row`, from the values it
shows (:class:`RowValues`): of one job, of one predictor over seeds, or of
the mean over datasets. Its columns are declared by two tables: the metric
table (:data:`toolkit.metrics.table.LEADERBOARD_METRICS`, then the row
summaries :data:`~toolkit.metrics.table.ROW_SUMMARIES`) and the facts of a
job's result (:data:`toolkit.results.result.FACTS`), in that order: labels,
the lead facts, each metric (with its interval and spread over seeds), the
row summaries (values only), the tail facts (see :func:`leaderboard_columns`). Missing values (probabilistic
metrics of a deterministic predictor, rows of failed jobs) are empty cells,
never zeros.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit._io import atomic_write_text
from toolkit.errors import DataError, DataMissingError
from toolkit.metrics.table import LEADERBOARD_METRICS, ROW_SUMMARIES
from toolkit.results.result import FACTS

__all__ = [
    "MetricSummary", "RowValues", "leaderboard_row", "leaderboard_columns", "write_csv", "csv_text", "read_csv",
    "read_leaderboard", "typed_row", "is_missing", "text_cell", "cell_text",
]

#: The labels of a row, before any tag columns.
LABEL_COLUMNS = ["dataset", "protocol", "predictor"]
#: Facts shown after the labels and tags, and after the metrics (:data:`toolkit.results.result.FACTS`).
LEAD_FACTS = [f.name for f in FACTS if f.column == "lead"]
TAIL_FACTS = [f.name for f in FACTS if f.column == "tail"]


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
    keys = [m.key for m in LEADERBOARD_METRICS]
    cols = LABEL_COLUMNS + list(tags) + LEAD_FACTS + keys + [m.key for m in ROW_SUMMARIES]
    if intervals:
        cols += [f"{k}_{s}" for k in keys for s in ("lo", "hi")]
        cols += [f"{k}_seed_std" for k in keys] + ["n_seeds", "seeds"]
    return cols + TAIL_FACTS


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
    facts : dict
        Fact name (:data:`toolkit.results.result.FACTS`: ``status``,
        ``error``, ``n_windows``, ``fit_seconds``, ``params``, ...) to its
        value in this row; absent or ``None``: an empty cell.
    summaries : dict
        Row summary key (:data:`toolkit.metrics.table.ROW_SUMMARIES`) to its
        value (:mod:`toolkit.results.shift`); absent or ``None``: an empty cell.
    """

    labels: dict[str, Any]
    metrics: dict[str, MetricSummary] = field(default_factory=dict)
    seeds: Sequence[int] = ()
    facts: dict[str, Any] = field(default_factory=dict)
    summaries: dict[str, float | None] = field(default_factory=dict)


def _fact_cell(kind: str, value: Any) -> Any:
    return None if value is None else _json(value) if kind == "json" else value


_COLUMN_FACTS = [f for f in FACTS if f.column]


def leaderboard_row(values: RowValues) -> dict[str, Any]:
    """The leaderboard row of :class:`RowValues`: column name to value (see :func:`leaderboard_columns`).

    Returns
    -------
    dict
        Labels, the lead facts (``n_windows``), each metric with ``_lo``,
        ``_hi`` and ``_seed_std``, the row summaries, ``n_seeds``, ``seeds`` and the tail facts;
        facts of kind ``json`` (``params``, ``fit_info``) as JSON text.
    """
    row: dict[str, Any] = dict(values.labels)
    cells = {f.name: _fact_cell(f.kind, values.facts.get(f.name)) for f in _COLUMN_FACTS}
    row.update((name, cells[name]) for name in LEAD_FACTS)
    for spec in LEADERBOARD_METRICS:
        summary = values.metrics.get(spec.key, NO_VALUE)
        row[spec.key] = summary.value
        row[f"{spec.key}_lo"] = summary.lo
        row[f"{spec.key}_hi"] = summary.hi
        row[f"{spec.key}_seed_std"] = summary.seed_std
    row.update((spec.key, values.summaries.get(spec.key)) for spec in ROW_SUMMARIES)
    row["n_seeds"] = len(values.seeds)
    row["seeds"] = ",".join(str(s) for s in values.seeds)
    row.update((name, cells[name]) for name in TAIL_FACTS)
    return row


def is_missing(v: Any) -> bool:
    """Whether a cell is empty: ``None``, NaN or ``""``."""
    return v is None or v == "" or (isinstance(v, float) and math.isnan(v))


#: How a spreadsheet's formula starts (OWASP's list for CSV injection).
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
#: The quote that makes a cell text to a spreadsheet (OWASP: prefix a single quote).
TEXT_QUOTE = "'"
_DECIMAL = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


def text_cell(text: str) -> str:
    """A text cell as the CSV holds it: quoted when a spreadsheet would run it as a formula.

    Text that starts with ``=``, ``+``, ``-``, ``@``, a tab or a carriage
    return gets a leading single quote, unless it is a decimal number (``-0.5``
    stays a number); text that starts with the quote itself gets one more, so
    that :func:`cell_text` gives every text back exactly.
    """
    if text.startswith(TEXT_QUOTE) or (text.startswith(FORMULA_STARTS) and not _DECIMAL.fullmatch(text)):
        return TEXT_QUOTE + text
    return text


def cell_text(cell: str) -> str:
    """The text of a CSV cell written by :func:`text_cell` (one leading single quote removed)."""
    return cell[len(TEXT_QUOTE):] if cell.startswith(TEXT_QUOTE) else cell


def _cell(value: Any) -> str:
    if is_missing(value):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return text_cell(value)
    return str(value)


def _csv_line(cells: Iterable[str]) -> str:
    """One CSV line: a cell holding a comma, a double quote, a line feed or a carriage return is quoted.

    (The ``csv`` module leaves a carriage return unquoted when lines end in
    a line feed, which splits the row when it is read back.)
    """
    return ",".join('"' + c.replace('"', '""') + '"' if any(ch in c for ch in ',"\n\r') else c
                    for c in cells) + "\n"


def csv_text(rows: Iterable[dict[str, Any]], columns: list[str] | None = None) -> str:
    """The CSV text of rows (missing values as empty cells, text as :func:`text_cell` quotes it)."""
    columns = columns or leaderboard_columns()
    lines = [_csv_line(text_cell(c) for c in columns)]
    lines += [_csv_line(_cell(r.get(c)) for c in columns) for r in rows]
    return "".join(lines)


def write_csv(rows: Iterable[dict[str, Any]], path: str | Path, columns: list[str] | None = None) -> Path:
    """Write rows to ``path`` atomically (a temporary file, then a rename)."""
    return atomic_write_text(path, csv_text(rows, columns))


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """Rows of a leaderboard CSV as dictionaries of strings, each text as written (see :func:`cell_text`)."""
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: v if v is None else cell_text(v) for k, v in row.items()} for row in csv.DictReader(fh)]


_INT_COLUMNS = {f.name for f in FACTS if f.kind == "int"} | {"n_seeds"}
_FLOAT_COLUMNS = {f.name for f in FACTS if f.kind == "float"} | {
    f"{m.key}{suffix}" for m in LEADERBOARD_METRICS for suffix in ("", "_lo", "_hi", "_seed_std")
} | {m.key for m in ROW_SUMMARIES}
_BOOL_COLUMNS = {f.name for f in FACTS if f.kind == "bool"} | {"excludes_zero", "better"}
_NUMBER_COLUMNS = {"sweep_value", "value", "baseline_value", "difference", "lo", "hi"}


def _number(text: str) -> int | float | str:
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def typed_row(row: dict[str, str]) -> dict[str, Any]:
    """A CSV row with the types it had when written: numbers, booleans, ``None`` for empty cells.

    Parameters
    ----------
    row : dict
        Column to text, as :func:`read_csv` gives it (leaderboard, sweep or
        baseline CSV).

    Returns
    -------
    dict
        Metrics, intervals and facts of kind ``float`` (timings) as ``float``,
        counts as ``int``, facts of kind ``bool`` (``probabilistic``,
        ``leaky``) and ``excludes_zero``/``better`` as ``bool``,
        swept values as numbers where they are; every other column as text.
    """
    out: dict[str, Any] = {}
    for key, text in row.items():
        if text is None or text == "":
            out[key] = None
        elif key in _FLOAT_COLUMNS:
            out[key] = float(text)
        elif key in _INT_COLUMNS:
            out[key] = int(float(text))
        elif key in _BOOL_COLUMNS:
            out[key] = text.strip().lower() == "true"
        elif key in _NUMBER_COLUMNS:
            out[key] = _number(text)
        else:
            out[key] = text
    return out


def read_leaderboard(path: str | Path) -> list[dict[str, Any]]:
    """Typed rows (:func:`typed_row`) of a leaderboard, sweep or baseline CSV.

    Raises
    ------
    DataMissingError
        When ``path`` is not a file.
    DataError
        When it is not a CSV with a ``predictor`` column.
    """
    path = Path(path)
    if not path.is_file():
        raise DataMissingError(f"no results at {path}: run 'compare', 'sweep' or 'reproduce' with --out first")
    try:
        rows = read_csv(path)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path} is not a leaderboard CSV: {exc}") from None
    if rows and "predictor" not in rows[0]:
        raise DataError(f"{path} is not a leaderboard CSV: it has no 'predictor' column")
    try:
        return [typed_row(r) for r in rows]
    except ValueError as exc:
        raise DataError(f"{path} has a malformed cell: {exc}") from None
