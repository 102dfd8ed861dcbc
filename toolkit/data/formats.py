"""Readers of trajectory file formats other than the Social-GAN text format.

Each reader returns a :class:`Table`: one row per observation, in the file's
own units and clock (scaling, the frame rate and resampling are applied by
:func:`toolkit.data.recordings.load_recording`). Every error names the file
and the line at fault.

``csv``
    A header line, then one observation a line. The columns ``frame``,
    ``agent_id``, ``x``, ``y`` and optionally ``t`` (seconds) are found by
    name (case-insensitive); ``columns`` maps these names to the file's own,
    e.g. ``{"frame": "frame_id", "agent_id": "track"}``. Either ``frame`` or
    ``t`` must be present; other columns are ignored. Without a mapping, the
    common spellings of :data:`CSV_SPELLINGS` are found too (``frame_id``,
    ``ped_id``, ``track_id``, ``pos_x``, ``time``, ...). Agent ids that are not
    all numbers (``ped_a``) are numbered 1, 2, ... in order of first
    appearance. A UTF-8 byte-order mark and CRLF line ends are accepted.
``trajnet``
    Trajnet++ ndjson: one JSON object a line, ``{"scene": {...}}`` (skipped)
    or ``{"track": {"f": frame, "p": agent, "x": x, "y": y}}``; ``p`` a
    number or a string. A UTF-8 byte-order mark is accepted.

Agent ids are read as text, never through a float (:func:`agent_codes`):
ids beyond 2**53 stay distinct agents.
``sdd``
    Stanford Drone Dataset annotations: ``track_id xmin ymin xmax ymax frame
    lost occluded generated "label"`` separated by spaces, in pixels. The
    position is the box centre; rows with ``lost == 1`` are dropped;
    ``labels`` keeps only the given classes (e.g. ``("Pedestrian",)``).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from toolkit.errors import ConfigError, DataError, DataMissingError, did_you_mean

__all__ = ["FORMATS", "EXACT_ID_LIMIT", "CSV_COLUMNS", "CSV_SPELLINGS", "Table", "agent_codes", "csv_column_mapping",
           "detect_format", "read_csv_table", "read_sdd",
           "read_table", "read_trajnet", "sorted_frame_rows"]

#: Formats :func:`toolkit.data.recordings.load_recording` reads (``social-gan`` is the ETH/UCY text format).
FORMATS = ("social-gan", "csv", "trajnet", "sdd")

#: Column names of the generic CSV format (``t`` optional; ``frame`` optional when ``t`` is given).
CSV_COLUMNS = ("frame", "agent_id", "x", "y", "t")

#: Other names a column mapping may use for ours (``agent=track`` means ``agent_id=track``).
CSV_KEY_ALIASES = {"agent": "agent_id", "id": "agent_id", "time": "t"}

#: Header spellings found without a mapping, in order of preference, per column (compared case-insensitively,
#: spaces and hyphens read as underscores).
CSV_SPELLINGS: dict[str, tuple[str, ...]] = {
    "frame": ("frame", "frame_id", "frameid", "frame_number", "frame_num", "frame_no", "f"),
    "agent_id": ("agent_id", "agentid", "agent", "ped_id", "pedid", "pedestrian_id", "pedestrian", "person_id",
                 "track_id", "trackid", "track", "object_id", "obj_id", "id", "p"),
    "x": ("x", "pos_x", "position_x", "x_m", "x_pos"),
    "y": ("y", "pos_y", "position_y", "y_m", "y_pos"),
    "t": ("t", "time", "time_s", "seconds"),
}


@dataclass(frozen=True)
class Table:
    """The observations of one file, before any clock, scale or resampling.

    Parameters
    ----------
    rows : ndarray, shape (m, 4)
        ``frame, agent_id, x, y`` sorted by frame, then agent; the frame is
        the time in seconds for files with a ``t`` column and no ``frame``.
    times : ndarray, shape (m,), optional
        Seconds of each row, from a ``t`` column; ``None`` otherwise.
    """

    rows: np.ndarray
    times: np.ndarray | None = None


def _decode(path: Path) -> list[str]:
    if not path.is_file():
        raise DataMissingError(f"{path}: no such data file")
    data = path.read_bytes()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise DataError(f"{path}:{line}: not UTF-8 text") from None
    return text.splitlines()


def _number(path: Path, line: int, value: str, what: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise DataError(f"{path}:{line}: {what} is not a number: {value!r}") from None
    if not math.isfinite(v):
        raise DataError(f"{path}:{line}: {what} is not finite: {value!r}")
    return v


def _finish(path: Path, values: list[tuple[float, ...]], lines: list[int], n_total: int) -> np.ndarray:
    """Rows sorted by frame then agent; refuses an empty file and repeated (frame, agent) pairs."""
    if not values:
        raise DataError(f"{path}:{max(n_total, 1)}: the file holds no rows")
    return sorted_frame_rows(path, np.asarray(values, dtype=np.float64).reshape(len(values), -1), lines)


def sorted_frame_rows(path: Path, rows: np.ndarray, lines: list[int], agent: str = "agent") -> np.ndarray:
    """Rows sorted by frame then agent; a repeated (frame, agent) pair is an error naming both lines.

    Parameters
    ----------
    path : Path
        The file, for the message.
    rows : ndarray, shape (n, k)
        Frame and agent in the first two columns.
    lines : list of int
        The file's line number of each row.
    agent : str
        What the message calls an agent.

    Raises
    ------
    DataError
    """
    line_no = np.asarray(lines)
    order = np.lexsort((rows[:, 1], rows[:, 0]))
    rows, line_no = rows[order], line_no[order]
    dup = np.flatnonzero((np.diff(rows[:, 0]) == 0) & (np.diff(rows[:, 1]) == 0))
    if dup.size:
        j = dup[0]
        a, b = sorted((int(line_no[j]), int(line_no[j + 1])))
        raise DataError(
            f"{path}:{b}: duplicate row for frame {rows[j, 0]:g}, {agent} {rows[j, 1]:g} (first at line {a})"
        )
    return rows


#: Agent ids of this magnitude or more may not survive a float (2**53 + 1 becomes 2**53).
EXACT_ID_LIMIT = 2.0 ** 53


def _id_key(text: str) -> object:
    """What identifies an agent id as written: its exact decimal value for a finite number ("1" and "1.0"
    are one agent, 2**53 and 2**53 + 1 are two), else the text itself."""
    try:
        value = Decimal(text)
    except InvalidOperation:
        return text
    return value if value.is_finite() else text


def agent_codes(path: Path, ids: list[str], lines: list[int]) -> list[float]:
    """Agent ids as the float codes of the rows, from the ids as written (text, never a float first).

    The ids are kept as written when every one is a finite number below
    :data:`EXACT_ID_LIMIT` in magnitude (so that a float holds it exactly);
    otherwise (names such as ``ped_a``, or ids beyond 2**53) the agents are
    numbered 1, 2, ... in order of first appearance, ids that are equal as
    decimal numbers being one agent.

    Parameters
    ----------
    path : Path
        The file, for the message.
    ids : list of str
        The agent id of each row, as written.
    lines : list of int
        The file's line number of each row.

    Returns
    -------
    list of float

    Raises
    ------
    DataError
        An empty id.
    """
    try:
        numbers = [float(a) for a in ids]
    except ValueError:
        numbers = None
    if numbers is not None and all(math.isfinite(v) and abs(v) < EXACT_ID_LIMIT for v in numbers):
        return numbers
    for a, line in zip(ids, lines):
        if not a:
            raise DataError(f"{path}:{line}: empty agent id")
    first: dict[object, float] = {}
    return [first.setdefault(_id_key(a), float(len(first) + 1)) for a in ids]


def _split_csv(line: str) -> list[str]:
    if '"' not in line:
        return [c.strip() for c in line.split(",")]
    return [c.strip() for c in next(csv.reader([line]))]


def _header_key(name: str) -> str:
    return "_".join(str(name).strip().strip('"').lower().replace("-", " ").split())


def csv_column_mapping(columns: dict[str, str] | None) -> dict[str, str]:
    """A CSV column mapping with our names (``frame``, ``agent_id``, ``x``, ``y``, ``t``) as keys.

    ``agent`` and ``id`` stand for ``agent_id``, ``time`` for ``t``.

    Raises
    ------
    ConfigError
        A key that names none of our columns (the closest is named), an empty
        value, or two keys for one column.
    """
    out: dict[str, str] = {}
    for key, theirs in (columns or {}).items():
        ours = CSV_KEY_ALIASES.get(str(key).strip().lower(), str(key).strip().lower())
        if ours not in CSV_COLUMNS:
            known = [*CSV_COLUMNS, *CSV_KEY_ALIASES]
            raise ConfigError(f"unknown column {key!r} in the column mapping{did_you_mean(str(key), known)}; "
                              f"known: {', '.join(known)}")
        if not str(theirs).strip():
            raise ConfigError(f"the column mapping gives {key!r} no name of the file's")
        if ours in out:
            raise ConfigError(f"the column mapping names the file's column for {ours!r} twice")
        out[ours] = str(theirs).strip()
    return out


def read_csv_table(path: str | Path, columns: dict[str, str] | None = None) -> Table:
    """Read the generic CSV format (see the module docstring).

    Parameters
    ----------
    path : str or Path
    columns : dict, optional
        Our column name (``frame``, ``agent_id``, ``x``, ``y``, ``t``) to the
        file's header name.

    Returns
    -------
    Table
        ``times`` set when the file has a ``t`` column.

    Raises
    ------
    ConfigError
        ``columns`` names a column we do not know.
    DataError
        A missing column, a wrong number of fields, a value that is not a
        finite number, a repeated (frame, agent) pair; names file and line.
    """
    path = Path(path)
    mapping = csv_column_mapping(columns)
    lines = _decode(path)
    first = next((i for i, s in enumerate(lines) if s.strip() and not s.lstrip().startswith("#")), None)
    if first is None:
        raise DataError(f"{path}:{max(len(lines), 1)}: the file holds no header and no rows")
    raw = _split_csv(lines[first])
    header = [_header_key(h) for h in raw]
    where: dict[str, int] = {}
    for ours in CSV_COLUMNS:
        for name in ((mapping[ours],) if ours in mapping else CSV_SPELLINGS[ours]):
            if _header_key(name) in header and header.index(_header_key(name)) not in where.values():
                where[ours] = header.index(_header_key(name))
                break
    need = ["agent_id", "x", "y"] + ([] if "t" in where else ["frame"])
    missing = [mapping.get(k, k) for k in need if k not in where]
    if missing:
        raise DataError(
            f"{path}:{first + 1}: the CSV header lacks column(s) {', '.join(repr(m) for m in missing)} "
            f"(header: {lines[first].strip()!r}; name the file's columns with --columns "
            f"frame=NAME,agent=NAME,x=NAME,y=NAME, columns={{...}} in Python or a card's [columns])"
        )
    mapping = {k: raw[where[k]] for k in where}  # the file's own names, for the messages
    has_t = "t" in where
    order = ["frame" if "frame" in where else "t", "agent_id", "x", "y"] + (["t"] if has_t else [])
    idx = [where[k] for k in order]
    values, line_of, ids = [], [], []
    for i in range(first + 1, len(lines)):
        s = lines[i].strip()
        if not s or s.startswith("#"):
            continue
        parts = _split_csv(s)
        if len(parts) != len(header):
            raise DataError(f"{path}:{i + 1}: expected {len(header)} columns as in the header, got {len(parts)}")
        ids.append(parts[idx[1]])
        values.append(tuple(
            0.0 if k == "agent_id" else _number(path, i + 1, parts[j], mapping[k]) for j, k in zip(idx, order)
        ))
        line_of.append(i + 1)
    codes = agent_codes(path, ids, line_of)
    values = [(v[0], c, *v[2:]) for v, c in zip(values, codes)]
    rows = _finish(path, values, line_of, len(lines))
    if has_t:
        return Table(rows=np.ascontiguousarray(rows[:, :4]), times=rows[:, 4].copy())
    return Table(rows=rows)


def read_trajnet(path: str | Path) -> Table:
    """Read a Trajnet++ ndjson file: the ``track`` lines; ``scene`` lines are skipped.

    Returns
    -------
    Table
        Rows ``f, p, x, y`` of every track line.

    Raises
    ------
    DataError
        A line that is not JSON, not an object with ``scene`` or ``track``,
        or a track without ``f``, ``p``, ``x``, ``y``; names file and line.
    """
    path = Path(path)
    lines = _decode(path)
    values, line_of, ids = [], [], []
    for i, raw in enumerate(lines):
        s = raw.strip()
        if not s:
            continue
        try:
            obj = json.loads(s)
        except json.JSONDecodeError as exc:
            raise DataError(f"{path}:{i + 1}: not JSON ({exc.msg} at column {exc.colno})") from None
        except RecursionError:
            raise DataError(f"{path}:{i + 1}: JSON nested too deeply") from None
        if not isinstance(obj, dict) or not ({"scene", "track"} & set(obj)):
            raise DataError(f"{path}:{i + 1}: expected a {{\"scene\": ...}} or {{\"track\": ...}} object")
        if "track" not in obj:
            continue
        track = obj["track"]
        if not isinstance(track, dict) or not {"f", "p", "x", "y"} <= set(track):
            raise DataError(f"{path}:{i + 1}: a track needs the keys f, p, x and y")
        agent = track["p"]
        if isinstance(agent, bool) or not isinstance(agent, (str, int, float)):
            raise DataError(f"{path}:{i + 1}: p is not a number or a string: {json.dumps(agent)[:40]}")
        ids.append(str(agent))
        values.append(tuple(0.0 if k == "p" else _json_number(path, i + 1, track[k], k) for k in ("f", "p", "x", "y")))
        line_of.append(i + 1)
    codes = agent_codes(path, ids, line_of)
    values = [(v[0], c, *v[2:]) for v, c in zip(values, codes)]
    return Table(rows=_finish(path, values, line_of, len(lines)))


def _json_number(path: Path, line: int, value: object, what: str) -> float:
    """A JSON value that must be a finite number (a numeric string is read too); names file, line, field."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise DataError(f"{path}:{line}: {what} is not a number: {json.dumps(value)[:40]}")
    return _number(path, line, str(value), what)


def read_sdd(path: str | Path, labels: tuple[str, ...] | list[str] | None = None) -> Table:
    """Read Stanford Drone Dataset annotations: box centres in pixels, lost rows dropped.

    Parameters
    ----------
    path : str or Path
        ``annotations.txt``: ``track_id xmin ymin xmax ymax frame lost occluded generated "label"``.
    labels : sequence of str, optional
        Keep only these classes (case-insensitive), e.g. ``("Pedestrian",)``.

    Returns
    -------
    Table
        Rows ``frame, track_id, centre x, centre y`` (pixels).

    Raises
    ------
    DataError
        A line without 10 fields or with a value that is not a number; names file and line.
    """
    path = Path(path)
    keep = None if labels is None else {str(lab).strip('"').lower() for lab in labels}
    lines = _decode(path)
    values, line_of, ids = [], [], []
    for i, raw in enumerate(lines):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != 10:
            raise DataError(
                f"{path}:{i + 1}: expected 10 fields (track_id xmin ymin xmax ymax frame lost occluded "
                f"generated label), got {len(parts)}"
            )
        label = parts[9].strip('"')
        names = ("track_id", "xmin", "ymin", "xmax", "ymax", "frame", "lost")
        tid, x0, y0, x1, y1, frame, lost = (_number(path, i + 1, parts[j], n) for j, n in enumerate(names))
        if lost == 1 or (keep is not None and label.lower() not in keep):
            continue
        values.append((frame, tid, 0.5 * (x0 + x1), 0.5 * (y0 + y1)))
        ids.append(parts[0])
        line_of.append(i + 1)
    if not values and lines:
        what = "no rows" if keep is None else f"no rows labelled {', '.join(sorted(keep))} that are not lost"
        raise DataError(f"{path}:{len(lines)}: the file holds {what}")
    codes = agent_codes(path, ids, line_of)
    values = [(v[0], c, *v[2:]) for v, c in zip(values, codes)]
    return Table(rows=_finish(path, values, line_of, len(lines)))


def detect_format(path: str | Path) -> str:
    """Guess a file's format from its name and first line.

    ``.ndjson``, ``.jsonl`` and ``.json`` are ``trajnet``; a first line of
    10 fields ending in a quoted label is ``sdd``; a first line of
    comma-separated fields that are not all numbers (a header) is ``csv``;
    anything else (whitespace- or comma-separated numbers) is ``social-gan``.
    """
    path = Path(path)
    if path.suffix.lower() in (".ndjson", ".jsonl", ".json"):
        return "trajnet"
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096).decode("utf-8-sig", errors="replace")
    except OSError:
        return "social-gan"  # the reader reports the missing file
    first = next((s.strip() for s in head.splitlines() if s.strip() and not s.lstrip().startswith("#")), "")
    parts = first.split()
    if len(parts) == 10 and parts[9].startswith('"'):
        return "sdd"
    if "," in first and any(_not_number(c.strip().strip('"')) for c in first.split(",")):
        return "csv"
    return "social-gan"


def _not_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return True
    return False


def read_table(
    path: str | Path,
    format: str = "csv",
    *,
    columns: dict[str, str] | None = None,
    labels: tuple[str, ...] | list[str] | None = None,
) -> Table:
    """Read a file of one of :data:`FORMATS` except ``social-gan`` (see the module docstring).

    Raises
    ------
    ConfigError
        An unknown format, or options the format does not take.
    DataError
        Bad input, naming file and line.
    """
    if columns and format != "csv":
        raise ConfigError(f"{path}: a column mapping applies to the csv format only, not {format!r}")
    if labels is not None and format != "sdd":
        raise ConfigError(f"{path}: a label filter applies to the sdd format only, not {format!r}")
    if format == "csv":
        return read_csv_table(path, columns)
    if format == "trajnet":
        return read_trajnet(path)
    if format == "sdd":
        return read_sdd(path, labels)
    raise ConfigError(f"unknown format {format!r}; known: {', '.join(FORMATS)}")
