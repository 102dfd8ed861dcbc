"""Reading trajectory files into recordings.

Formats read (see :func:`load_recording`):

* ``social-gan``, the text format of the ETH/UCY copies: one observation a
  line, ``frame ped_id x y`` separated by tabs or spaces, no header
  (:func:`read_trajectory_file`, which also reads the CSV header
  ``frame,agent_id,x,y``);
* ``csv`` (any header, columns mappable, optional ``t`` in seconds),
  ``trajnet`` (Trajnet++ ndjson) and ``sdd`` (Stanford Drone Dataset
  annotations), read by :mod:`toolkit.data.formats`.

Time: with a frame rate (``fps``) or a ``t`` column, a recording is put on the
window clock ``dt`` by :mod:`toolkit.data.resampling` (linear interpolation;
``dt`` must be a whole multiple of the recording's step). Without either, as
for ETH/UCY, one annotated step is one window step and rows are kept as read.

Tracks are split where a pedestrian's frames jump by more than one frame
step (see :mod:`toolkit.data.cutting` for the windows cut from them).

Files made only of numbers and separators are parsed vectorised
(:func:`numpy.loadtxt`, tens of millions of rows in seconds, memory a few
times the file size); anything else, and every malformed file, goes through
the line-by-line reader, which gives the same rows and words each error with
the file and the line. Large files are parsed once per machine and then
memory-mapped by every process (:mod:`toolkit.data.parsed`).
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit._io import atomic_write_text
from toolkit.data.formats import EXACT_ID_LIMIT, FORMATS, agent_codes, detect_format, read_table, sorted_frame_rows
from toolkit.data.parsed import cached_rows
from toolkit.data.resampling import recording_step, resample_rows, step_multiple
from toolkit.errors import ConfigError, DataError, DataMissingError

__all__ = [
    "Track",
    "Recording",
    "read_trajectory_file",
    "load_recording",
    "write_recording",
    "FRAME_DT",
    "suggested_fps",
    "UNITS",
]

log = logging.getLogger(__name__)

#: Seconds between two annotated frames of ETH/UCY (2.5 fps).
FRAME_DT = 0.4

def _positive_finite(value: object) -> bool:
    """Whether ``value`` is a number (not a bool) that is finite and above zero."""
    if isinstance(value, bool):
        return False
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
    return math.isfinite(number) and number > 0


#: Metres per unit of the position units a file may be in (``px`` needs an explicit ``scale``).
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: Frame rate assumed for Stanford Drone Dataset annotations (video frames) when none is given.
SDD_FPS = 30.0


@dataclass(frozen=True)
class Track:
    """One uninterrupted track of one pedestrian.

    Parameters
    ----------
    agent : str
        ``"<file>:<ped_id>"``.
    frames : ndarray, shape (k,)
        Frame numbers, consecutive at the recording's frame step.
    xy : ndarray, shape (k, 2)
        Positions in metres.
    """

    agent: str
    frames: np.ndarray
    xy: np.ndarray


@dataclass(frozen=True)
class Recording:
    """The rows of one trajectory file.

    Parameters
    ----------
    name : str
        File stem (e.g. ``"biwi_eth"``, ``"biwi_eth_train"``).
    rows : ndarray, shape (m, 4)
        ``frame, ped_id, x, y`` sorted by frame then pedestrian.
    frame_step : float
        Frame-number increment between consecutive annotated steps.
    dt : float
        Seconds between consecutive annotated steps.
    """

    name: str
    rows: np.ndarray
    frame_step: float
    dt: float = FRAME_DT

    def tracks(self) -> list[Track]:
        """Tracks per pedestrian, split at frame gaps, in order of pedestrian id."""
        out: list[Track] = []
        rows = self.rows
        if len(rows) == 0:
            return out
        order = np.lexsort((rows[:, 0], rows[:, 1]))
        rows = rows[order]
        ped_break = np.flatnonzero(np.diff(rows[:, 1]) != 0) + 1
        for block in np.split(rows, ped_break):
            gaps = np.flatnonzero(~np.isclose(np.diff(block[:, 0]), self.frame_step)) + 1
            ped = _format_id(block[0, 1])
            for piece in np.split(block, gaps):
                out.append(Track(f"{self.name}:{ped}", piece[:, 0].copy(), piece[:, 2:4].copy()))
        return out


def _format_id(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


# --------------------------------------------------------------------- reading
def read_trajectory_file(path: str | Path) -> np.ndarray:
    """Read a trajectory file into rows ``frame, ped_id, x, y``.

    Parameters
    ----------
    path : str or Path
        A Social-GAN text file (whitespace separated, no header) or a CSV file
        whose first line is the header ``frame,agent_id,x,y``.

    Returns
    -------
    ndarray, shape (m, 4)
        Rows sorted by frame, then pedestrian id. Large files are parsed once
        and then read, memory-mapped and read-only, from the parsed-rows cache
        (:mod:`toolkit.data.parsed`).

    Raises
    ------
    DataMissingError
        The file does not exist.
    DataError
        A line has the wrong number of columns, a value that is not a finite
        number, or repeats a ``(frame, ped_id)`` pair; the message names the
        file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise DataMissingError(f"{path}: no such data file")
    return cached_rows(path, _parse)


def _parse(path: Path) -> np.ndarray:
    """The vectorised reader when the file is plain numbers, else the line-by-line one."""
    rows = _read_plain_numeric(path)
    return rows if rows is not None else _read_exact(path)


#: Bytes the fast path accepts after a CSV header: digits, signs, points, exponents, separators, line ends.
_PLAIN_BYTES = b"0123456789+-.eE \t\r\n"


def _foreign_bytes(data: bytes, *, comma: bool) -> bytes:
    """The bytes of ``data`` that are not plain numeric text (``bytes.translate`` drops the others)."""
    return data.translate(None, _PLAIN_BYTES + (b"," if comma else b""))


def _read_plain_numeric(path: Path) -> np.ndarray | None:
    """The rows of a plain numeric file, vectorised; ``None`` when the file is anything else.

    The fast path of :func:`read_trajectory_file`: it accepts only files made
    of numbers, separators and line ends (whitespace-separated, or CSV with the
    header on the first line), with 4 finite values a line and no repeated
    ``(frame, ped_id)``. For every such file it gives exactly the rows of the
    line-by-line reader; everything else (comments, blank CSV lines, a bad
    value, a duplicate) returns ``None``, and the line-by-line reader then
    reads the file and words the error.
    """
    import io

    data = path.read_bytes()
    first_end = data.find(b"\n")
    first = data[: first_end if first_end >= 0 else len(data)]
    is_csv = b"," in first
    skip = 0
    in_header = _foreign_bytes(first, comma=is_csv)
    if in_header:
        try:
            header = [c.strip().lower() for c in first.decode("ascii").split(",")]
        except UnicodeDecodeError:
            return None
        if not is_csv or header != ["frame", "agent_id", "x", "y"]:
            return None
        skip = 1
    if _foreign_bytes(data, comma=is_csv) != in_header:  # anything but numbers after the header
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": the exact reader words that
            rows = np.loadtxt(io.TextIOWrapper(io.BytesIO(data), encoding="ascii"), dtype=np.float64,
                              delimiter="," if is_csv else None, comments=None, skiprows=skip, ndmin=2)
    except (ValueError, UnicodeDecodeError):
        return None
    finally:
        del data
    if rows.shape[0] == 0 or rows.shape[1] != 4 or not np.isfinite(rows).all():
        return None
    if np.abs(rows[:, 1]).max() >= EXACT_ID_LIMIT:  # ids a float may have merged: read them as text
        return None
    rows = rows[np.lexsort((rows[:, 1], rows[:, 0]))]
    if np.any((np.diff(rows[:, 0]) == 0) & (np.diff(rows[:, 1]) == 0)):
        return None
    return rows


def _read_exact(path: Path) -> np.ndarray:
    """The line-by-line reader of :func:`read_trajectory_file`: any text, errors naming the line."""
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[: exc.start].count(b"\n") + 1
        raise DataError(f"{path}:{line}: not UTF-8 text") from None
    lines = text.splitlines()
    first = next((i for i, s in enumerate(lines) if s.strip()), None)
    if first is None:
        raise DataError(f"{path}:{max(len(lines), 1)}: the file holds no rows")
    is_csv = "," in lines[first]
    header_line = -1
    if is_csv:
        header = [c.strip().lower() for c in lines[first].split(",")]
        if header != ["frame", "agent_id", "x", "y"]:
            try:
                [float(c) for c in header]
            except ValueError:
                raise DataError(
                    f"{path}:{first + 1}: CSV header must be 'frame,agent_id,x,y', got {lines[first]!r}"
                ) from None
        else:
            header_line = first
    values: list[tuple[float, float, float, float]] = []
    line_of_row: list[int] = []
    ids: list[str] = []
    for i, raw in enumerate(lines):
        if i == header_line:
            continue
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")] if is_csv else s.split()
        if len(parts) != 4:
            raise DataError(f"{path}:{i + 1}: expected 4 columns (frame, ped_id, x, y), got {len(parts)}")
        try:
            row = tuple(float(p) for p in parts)
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise DataError(f"{path}:{i + 1}: not a number: {bad!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise DataError(f"{path}:{i + 1}: non-finite value (NaN or inf) in {s!r}")
        values.append(row)  # type: ignore[arg-type]
        ids.append(parts[1])
        line_of_row.append(i + 1)
    if not values:
        raise DataError(f"{path}:{max(len(lines), 1)}: the file holds no rows (only a header, blanks or comments)")
    rows = np.asarray(values, dtype=np.float64)
    rows[:, 1] = agent_codes(path, ids, line_of_row)  # ids from their text: 2**53 + 1 stays apart from 2**53
    return sorted_frame_rows(path, rows, line_of_row, "pedestrian")


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def infer_frame_step(rows: np.ndarray) -> float:
    """The most common frame increment between consecutive rows of one pedestrian.

    Parameters
    ----------
    rows : ndarray, shape (m, 4)

    Returns
    -------
    float
        1.0 when no pedestrian has two rows.
    """
    order = np.lexsort((rows[:, 0], rows[:, 1]))
    r = rows[order]
    same = np.diff(r[:, 1]) == 0
    d = np.diff(r[:, 0])[same]
    d = d[d > 0]
    if d.size == 0:
        return 1.0
    values, counts = np.unique(d, return_counts=True)
    return float(values[np.argmax(counts)])


#: The 90th percentile of walking speeds (m/s) a rate is suggested for: in the ETH/UCY scenes, read at their
#: 0.4 s, 90 % of the moves between two annotated steps are slower than 1.1 (UNIV) to 3.1 (ETH) m/s.
BRISK_SPEED = 1.6
#: 90th-percentile speeds (m/s, at the assumed step) outside which a recording's clock is doubted
#: (:func:`suggested_fps`); each ETH/UCY scene lies inside with a margin of about two.
PLAUSIBLE_SPEEDS = (0.6, 5.0)
#: Frame rates a suggestion is rounded to (the estimate is no finer than these steps).
COMMON_RATES = (1.0, 2.0, 2.5, 5.0, 10.0, 12.5, 15.0, 20.0, 25.0, 30.0, 50.0, 60.0, 100.0, 120.0)
_WARNED_RATES: set[str] = set()


def suggested_fps(rows: np.ndarray, frame_step: float, dt: float = FRAME_DT) -> tuple[float, float] | None:
    """The frame rate a recording's motion suggests when one frame step is taken to last ``dt`` seconds.

    Under that assumption (no ``fps`` and no ``t`` column), a pedestrian's
    move between two consecutive frames, divided by ``dt``, is a speed. When
    the 90th percentile of these speeds (the brisk walkers, little swayed by
    people standing) lies outside :data:`PLAUSIBLE_SPEEDS` (e.g. a 10 Hz
    recording read as 2.5 Hz, whose walkers cover a quarter of their true
    distance per assumed step), the rate at which it would be
    :data:`BRISK_SPEED` is suggested, in frame numbers per second, rounded to
    one of :data:`COMMON_RATES`.

    Parameters
    ----------
    rows : ndarray, shape (m, 4)
        ``frame, agent_id, x, y`` in metres.
    frame_step : float
        The frame-number increment of one step.
    dt : float
        The assumed seconds of one step.

    Returns
    -------
    (fps, speed) or None
        The suggested frame numbers per second and the 90th-percentile speed
        (m/s) at the assumed step; ``None`` when that speed is plausible or
        fewer than 20 moves are seen.
    """
    order = np.lexsort((rows[:, 0], rows[:, 1]))
    r = rows[order]
    same = (np.diff(r[:, 1]) == 0) & np.isclose(np.diff(r[:, 0]), frame_step)
    moves = np.hypot(*np.diff(r[:, 2:4], axis=0)[same].T)
    moves = moves[moves > 0]
    if moves.size < 20:
        return None
    speed = float(np.quantile(moves, 0.9)) / dt
    if PLAUSIBLE_SPEEDS[0] <= speed <= PLAUSIBLE_SPEEDS[1]:
        return None
    rate = BRISK_SPEED / (speed * dt) * frame_step
    return min(COMMON_RATES, key=lambda c: abs(math.log(c / rate))), speed


def _warn_assumed_rate(path: Path, rows: np.ndarray, frame_step: float, dt: float) -> None:
    """Log once per file (and process) when the motion of a recording read without a rate suggests another."""
    if str(path) in _WARNED_RATES:
        return
    found = suggested_fps(rows, frame_step, dt)
    if found is None:
        return
    _WARNED_RATES.add(str(path))
    fps, speed = found
    slow = speed < PLAUSIBLE_SPEEDS[0]
    log.warning(
        "%s: no frame rate given, so each step of its frame numbers (+%g) is taken as %g s, and 90 %% of the "
        "pedestrians' moves are then slower than %.2f m/s (%s); if they walk as usual, the frame numbers run at "
        "about %g per second: give the file's frame rate with --fps (e.g. --fps %g) or fps in a dataset card%s",
        path, frame_step, dt, speed, "too slow for walkers" if slow else "too fast for walkers", fps, fps,
        "" if slow else ", or check that the positions are in metres",
    )


def position_scale(units: str | None = None, scale: float | None = None, *, where: str = "") -> float:
    """Metres per unit of a file's positions, from ``units`` or an explicit ``scale``.

    Parameters
    ----------
    units : str, optional
        ``m``, ``cm``, ``mm`` or ``px`` (pixels: ``scale`` required).
    scale : float, optional
        Metres per unit (e.g. metres per pixel). Give ``units`` or ``scale``, not both
        (except ``units="px"`` with a ``scale``).

    Raises
    ------
    ConfigError
        Unknown units, a non-positive scale, pixels without a scale, or both given.
    """
    prefix = f"{where}: " if where else ""
    if scale is not None and not (float(scale) > 0 and np.isfinite(float(scale))):
        raise ConfigError(f"{prefix}scale must be a positive number of metres per unit, got {scale!r}")
    if units is None or units == "px":
        if units == "px" and scale is None:
            raise ConfigError(f"{prefix}positions in pixels need scale (metres per pixel)")
        return 1.0 if scale is None else float(scale)
    if units not in UNITS:
        raise ConfigError(f"{prefix}unknown units {units!r}; known: {', '.join([*UNITS, 'px'])}")
    if scale is not None:
        raise ConfigError(f"{prefix}give units or scale, not both (units={units!r} means scale {UNITS[units]:g})")
    return UNITS[units]


def load_recording(
    path: str | Path,
    *,
    dt: float = FRAME_DT,
    frame_step: float | None = None,
    format: str = "auto",
    fps: float | None = None,
    columns: dict[str, str] | None = None,
    units: str | None = None,
    scale: float | None = None,
    labels: tuple[str, ...] | list[str] | None = None,
    name: str | None = None,
    check_rate: bool = False,
) -> Recording:
    """Read a trajectory file into a :class:`Recording` on the window clock ``dt``.

    Parameters
    ----------
    path : str or Path
    dt : float
        Window step (s), default 0.4.
    frame_step : float, optional
        Frame-number increment between steps; inferred when omitted.
    format : str
        ``auto`` (see :func:`toolkit.data.formats.detect_format`), ``social-gan``,
        ``csv``, ``trajnet`` or ``sdd``.
    fps : float, optional
        Frames per second of the file's frame numbers. With it (or with a
        ``t`` column), samples are resampled to ``dt``
        (:mod:`toolkit.data.resampling`); without either, one annotated step
        is one window step and the rows are kept as read. ``sdd`` defaults to
        30 fps.
    columns : dict, optional
        CSV column mapping, e.g. ``{"frame": "frame_id", "agent_id": "track"}``.
    units, scale : optional
        Position units (``m``, ``cm``, ``mm``, ``px``) or metres per unit; see
        :func:`position_scale`. ``sdd`` (pixels) needs ``scale``.
    labels : sequence of str, optional
        ``sdd`` only: keep these classes, e.g. ``("Pedestrian",)``.
    name : str, optional
        Recording name (default: the file stem); agents are ``"<name>:<id>"``.
    check_rate : bool
        Without ``fps`` and ``t``: log a warning (once per file) when the
        pedestrians' speeds suggest that one frame step is not ``dt``
        seconds, with the ``fps`` they suggest (:func:`suggested_fps`).

    Raises
    ------
    ConfigError
        Unknown format, units or options.
    DataMissingError
        The file does not exist.
    DataError
        Bad input (names file and line), or ``dt`` is not a whole multiple of
        the recording's step.
    """
    path = Path(path)
    if not _positive_finite(dt):
        raise ConfigError(f"{path}: dt must be a positive finite number of seconds, got {dt!r}")
    fmt = detect_format(path) if format == "auto" else format
    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {format!r}; known: auto, {', '.join(FORMATS)}")
    if fmt == "sdd":
        if scale is None and units is None:
            raise ConfigError(f"{path}: Stanford Drone annotations are in pixels: give scale (metres per pixel)")
        fps = SDD_FPS if fps is None else fps
    factor = position_scale(units, scale, where=str(path))
    stem = name or path.stem
    if fmt == "social-gan":
        if columns or labels is not None:
            raise ConfigError(f"{path}: column mappings and label filters do not apply to the social-gan format")
        rows, times = read_trajectory_file(path), None
    else:
        table = read_table(path, fmt, columns=columns, labels=labels)
        rows, times = table.rows, table.times
    if factor != 1.0:
        rows = rows.copy()
        rows[:, 2:4] *= factor
    if times is None and fps is None:
        step = infer_frame_step(rows) if frame_step is None else float(frame_step)
        if check_rate:
            _warn_assumed_rate(path, rows, step, dt)
        return Recording(name=stem, rows=rows, frame_step=step, dt=dt)
    if times is None:
        if not _positive_finite(fps):
            raise ConfigError(f"{path}: fps must be a positive finite number, got {fps!r}")
        file_step = infer_frame_step(rows) if frame_step is None else float(frame_step)
        times, rate = rows[:, 0] / float(fps), float(fps)
        step = file_step / rate
    else:
        rate, file_step = None, None
        step = recording_step(times, rows[:, 1])
    if step is None:  # no agent has two samples: nothing to resample
        step = dt
    step_multiple(dt, step, str(path))
    out, out_step = resample_rows(rows, times, dt, step, frames_per_second=rate, frame_step=file_step)
    return Recording(name=stem, rows=out, frame_step=out_step, dt=dt)


def write_recording(recording: Recording, path: str | Path) -> Path:
    """Write a recording in the Social-GAN text format (atomically)."""
    lines = [f"{f:.1f}\t{p:.1f}\t{x:.6f}\t{y:.6f}" for f, p, x, y in recording.rows]
    return atomic_write_text(path, "\n".join(lines) + "\n")
