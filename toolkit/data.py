"""Reading trajectory files and cutting them into windows.

Two formats are read:

* the Social-GAN text format used by the ETH/UCY copies: one observation a
  line, ``frame ped_id x y`` separated by tabs or spaces, no header;
* a CSV file with the header ``frame,agent_id,x,y`` for users' own recordings.

Tracks are split where a pedestrian's frames jump by more than one frame
step, and windows are ``obs_len + pred_len`` consecutive steps of one track.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import DataError, DataMissingError
from toolkit.windows import Windows

__all__ = [
    "Track",
    "Recording",
    "read_trajectory_file",
    "load_recording",
    "track_windows",
    "social_gan_windows",
    "synthetic_recording",
    "FRAME_DT",
]

log = logging.getLogger(__name__)

#: Seconds between two annotated frames of ETH/UCY (2.5 fps).
FRAME_DT = 0.4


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
        Rows sorted by frame, then pedestrian id.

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
    try:
        text = path.read_bytes().decode("utf-8")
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
        line_of_row.append(i + 1)
    if not values:
        raise DataError(f"{path}:{max(len(lines), 1)}: the file holds no rows (only a header, blanks or comments)")
    rows = np.asarray(values, dtype=np.float64)
    line_no = np.asarray(line_of_row)
    order = np.lexsort((rows[:, 1], rows[:, 0]))
    rows, line_no = rows[order], line_no[order]
    dup = np.flatnonzero((np.diff(rows[:, 0]) == 0) & (np.diff(rows[:, 1]) == 0))
    if dup.size:
        j = dup[0]
        a, b = sorted((int(line_no[j]), int(line_no[j + 1])))
        raise DataError(
            f"{path}:{b}: duplicate row for frame {rows[j, 0]:g}, pedestrian {rows[j, 1]:g} "
            f"(first at line {a})"
        )
    return rows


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


def load_recording(path: str | Path, *, dt: float = FRAME_DT, frame_step: float | None = None) -> Recording:
    """Read a trajectory file into a :class:`Recording`.

    Parameters
    ----------
    path : str or Path
    dt : float
        Seconds between annotated steps.
    frame_step : float, optional
        Frame-number increment between steps; inferred when omitted.
    """
    rows = read_trajectory_file(path)
    step = infer_frame_step(rows) if frame_step is None else float(frame_step)
    stem = Path(path).stem
    return Recording(name=stem, rows=rows, frame_step=step, dt=dt)


# ------------------------------------------------------------------- windowing
def track_windows(
    recording: Recording,
    obs_len: int = 8,
    pred_len: int = 12,
    stride: int = 1,
    *,
    frame_range: tuple[float, float] | None = None,
) -> Windows:
    """Windows of ``obs_len + pred_len`` consecutive steps of each track.

    Parameters
    ----------
    recording : Recording
    obs_len, pred_len : int
        Observed and predicted steps (defaults 8 and 12, 3.2 s and 4.8 s).
    stride : int
        Steps between the starts of consecutive windows of one track.
    frame_range : (float, float), optional
        Keep only windows whose every frame lies in ``[lo, hi)``.

    Returns
    -------
    Windows
    """
    if obs_len < 2 or pred_len < 1 or stride < 1:
        raise ValueError(f"need obs_len >= 2, pred_len >= 1, stride >= 1; got {obs_len}, {pred_len}, {stride}")
    seq_len = obs_len + pred_len
    obs, fut, agents, starts = [], [], [], []
    for track in recording.tracks():
        k = len(track.frames)
        if k < seq_len:
            continue
        idx = np.arange(0, k - seq_len + 1, stride)
        if frame_range is not None:
            lo, hi = frame_range
            keep = (track.frames[idx] >= lo) & (track.frames[idx + seq_len - 1] < hi)
            idx = idx[keep]
        if idx.size == 0:
            continue
        win = np.lib.stride_tricks.sliding_window_view(track.xy, (seq_len, 2))[:, 0][idx]
        obs.append(win[:, :obs_len])
        fut.append(win[:, obs_len:])
        agents.extend([track.agent] * idx.size)
        starts.append(track.frames[idx])
    if not obs:
        return Windows.empty(obs_len, pred_len, recording.dt)
    n = len(agents)
    return Windows(
        obs=np.concatenate(obs),
        future=np.concatenate(fut),
        agent=np.asarray(agents),
        start_frame=np.concatenate(starts),
        source=np.full(n, recording.name),
        dt=recording.dt,
    )


def social_gan_windows(
    recording: Recording, obs_len: int = 8, pred_len: int = 12, skip: int = 1, min_ped: int = 1
) -> Windows:
    """Windows by the rule of the public Social-GAN data loader.

    The rule: take the file's sorted unique frame numbers; every run of
    ``seq_len = obs_len + pred_len`` consecutive unique frames (starting every
    ``skip`` frames) is a sequence; a pedestrian belongs to a sequence when it
    has a row at each of its ``seq_len`` frames; a sequence is kept when more
    than ``min_ped`` pedestrians belong to it, and then each of them gives
    one window. Consecutive unique frames may be further apart than one
    frame step where nobody was annotated; the rule still joins them.

    Parameters
    ----------
    recording : Recording
    obs_len, pred_len, skip, min_ped : int

    Returns
    -------
    Windows
        In order of sequence, then pedestrian id.
    """
    seq_len = obs_len + pred_len
    rows = recording.rows
    frames, frame_idx = np.unique(rows[:, 0], return_inverse=True)
    n_frames = frames.size
    if n_frames < seq_len:
        return Windows.empty(obs_len, pred_len, recording.dt)
    peds, ped_idx = np.unique(rows[:, 1], return_inverse=True)
    present = np.zeros((peds.size, n_frames), dtype=bool)
    present[ped_idx, frame_idx] = True
    pos = np.full((peds.size, n_frames, 2), np.nan)
    pos[ped_idx, frame_idx] = rows[:, 2:4]
    # full[p, s]: pedestrian p present at every frame of the sequence starting at s
    csum = np.concatenate([np.zeros((peds.size, 1), dtype=np.int64), np.cumsum(present, axis=1)], axis=1)
    starts = np.arange(0, n_frames - seq_len + 1, skip)
    full = (csum[:, starts + seq_len] - csum[:, starts]) == seq_len
    kept = full.sum(axis=0) > min_ped
    seq_i, ped_i = np.nonzero(full[:, kept].T)
    s = starts[kept][seq_i]
    offsets = s[:, None] + np.arange(seq_len)[None, :]
    win = pos[ped_i[:, None], offsets]
    names = np.array([f"{recording.name}:{_format_id(p)}" for p in peds])
    return Windows(
        obs=win[:, :obs_len],
        future=win[:, obs_len:],
        agent=names[ped_i] if ped_i.size else np.zeros(0, dtype=str),
        start_frame=frames[s],
        source=np.full(ped_i.size, recording.name),
        dt=recording.dt,
    )


# ------------------------------------------------------------------- synthetic
def synthetic_recording(
    n_agents: int = 40,
    n_steps: int = 40,
    *,
    process_std: float = 0.05,
    measurement_std: float = 0.05,
    speed: tuple[float, float] = (0.8, 1.6),
    dt: float = FRAME_DT,
    seed: int = 0,
    name: str = "synthetic",
    stagger: bool = True,
) -> Recording:
    """A seeded scene of constant-velocity walkers with Gaussian noise of known size.

    Each walker follows the discrete white-noise-acceleration model of a
    Kalman filter with state ``[x, y, vx, vy]``: per step, the state moves by
    ``F = [[I, dt I], [0, I]]`` and receives Gaussian process noise whose
    covariance is ``process_std**2 * Q(dt)`` with
    ``Q(dt) = [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`` per axis (``process_std``
    is the standard deviation of the acceleration, m/s^2); the recorded
    position adds white measurement noise of standard deviation
    ``measurement_std`` (m) per axis.

    Parameters
    ----------
    n_agents, n_steps : int
        Walkers and steps per walker.
    process_std : float
        Acceleration noise standard deviation (m/s^2).
    measurement_std : float
        Position measurement noise standard deviation (m).
    speed : (float, float)
        Range of initial speeds (m/s); headings are uniform.
    dt : float
        Seconds between steps.
    seed : int
    name : str
    stagger : bool
        Start walkers at different frames, so that several are on screen at once.

    Returns
    -------
    Recording
    """
    rng = np.random.default_rng(seed)
    rows = []
    for a in range(n_agents):
        heading = rng.uniform(0, 2 * np.pi)
        v = rng.uniform(*speed) * np.array([np.cos(heading), np.sin(heading)])
        p = rng.uniform(-10, 10, size=2)
        start = int(rng.integers(0, max(n_steps // 2, 1))) if stagger else 0
        for t in range(n_steps):
            acc = rng.standard_normal(2) * process_std
            p = p + v * dt + 0.5 * acc * dt**2
            v = v + acc * dt
            z = p + rng.standard_normal(2) * measurement_std
            rows.append((float((start + t) * 10), float(a + 1), z[0], z[1]))
    arr = np.asarray(rows)
    arr = arr[np.lexsort((arr[:, 1], arr[:, 0]))]
    return Recording(name=name, rows=arr, frame_step=10.0, dt=dt)


def write_recording(recording: Recording, path: str | Path) -> Path:
    """Write a recording in the Social-GAN text format (atomically)."""
    from toolkit.atomic import atomic_write_text

    lines = [f"{f:.1f}\t{p:.1f}\t{x:.6f}\t{y:.6f}" for f, p, x, y in recording.rows]
    return atomic_write_text(path, "\n".join(lines) + "\n")
