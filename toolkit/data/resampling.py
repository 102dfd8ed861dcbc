"""Putting a recording on the window clock: a recording's step, the divisibility rule, linear resampling.

The rule. A recording's step is the most common time difference between two
consecutive samples of one agent (differences rounded to 1e-6 s). The window
step ``dt`` must be a whole multiple of it: ``|dt - k * step| <= 1e-6`` s for
an integer ``k >= 1``; anything else (a step that does not divide, or ``dt``
finer than the recording) is refused, since it would invent samples.

Resampling. All agents of a recording share one grid, ``t0 + j * dt`` with
``t0`` the recording's first time, so agents seen together stay on common
steps. An agent's samples form one segment while consecutive samples are at
most 1.5 steps apart; nothing is interpolated across a longer gap, so a grid
time inside it gets no position and the windowed track breaks there. Each
segment is linearly interpolated at the grid times between its first and
last sample (a grid time within 1e-9 s of a sample takes the sample as is). When ``dt`` equals the step and every
sample already lies on the grid, rows pass through unchanged.
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import DataError

__all__ = ["STEP_TOLERANCE", "GAP_FACTOR", "recording_step", "step_multiple", "resample_rows"]

#: Seconds within which ``dt`` must be a whole multiple of a recording's step.
STEP_TOLERANCE = 1e-6
#: A gap longer than this many steps between two samples of one agent starts a new track.
GAP_FACTOR = 1.5


def recording_step(times: np.ndarray, agents: np.ndarray) -> float | None:
    """The most common time difference between consecutive samples of one agent.

    Parameters
    ----------
    times : ndarray, shape (m,)
        Seconds.
    agents : ndarray, shape (m,)

    Returns
    -------
    float or None
        ``None`` when no agent has two samples.
    """
    order = np.lexsort((times, agents))
    t, a = times[order], agents[order]
    d = np.diff(t)[np.diff(a) == 0]
    d = np.round(d[d > 0], 6)
    if d.size == 0:
        return None
    values, counts = np.unique(d, return_counts=True)
    return float(values[np.argmax(counts)])


def step_multiple(dt: float, step: float, where: str) -> int:
    """``k`` with ``|dt - k * step| <= 1e-6`` s and ``k >= 1``.

    Raises
    ------
    DataError
        One line naming ``where`` (the file), the two steps and the rule.
    """
    if not (dt > 0):
        raise DataError(f"{where}: the window step dt must be positive, got {dt!r}")
    k = int(round(dt / step))
    if k < 1 or abs(dt - k * step) > STEP_TOLERANCE:
        raise DataError(
            f"{where}: window step dt={dt:g} s is not a whole multiple of the recording's step {step:g} s "
            f"(dt must be k x step within {STEP_TOLERANCE:g} s, k >= 1)"
        )
    return k


def resample_rows(
    rows: np.ndarray,
    times: np.ndarray,
    dt: float,
    step: float,
    *,
    frames_per_second: float | None = None,
    frame_step: float | None = None,
) -> tuple[np.ndarray, float]:
    """Resample every agent's samples onto the shared grid ``t0 + j * dt`` (see the module docstring).

    Parameters
    ----------
    rows : ndarray, shape (m, 4)
        ``frame, agent, x, y``.
    times : ndarray, shape (m,)
        Seconds of each row.
    dt : float
        Window step (s); a whole multiple of ``step`` (check with :func:`step_multiple`).
    step : float
        The recording's step (s).
    frames_per_second : float, optional
        When given, output frames are in the file's frame numbers
        (``first frame + j * dt * fps``); otherwise they are seconds (``t0 + j * dt``).
    frame_step : float, optional
        The file's frame-number increment of one ``step`` (with
        ``frames_per_second``), returned as is when rows pass through.

    Returns
    -------
    rows : ndarray, shape (r, 4)
        ``frame, agent, x, y`` at grid times, sorted by frame then agent.
    frame_step : float
        Frame increment of one grid step (``dt * fps``, or ``dt`` when frames are seconds).
    """
    t0 = float(times.min())
    if frames_per_second is None:
        f0, f_step = t0, float(dt)
    else:
        f0, f_step = float(rows[:, 0].min()), float(dt * frames_per_second)
    rel = (times - t0) / dt
    if abs(dt - step) <= STEP_TOLERANCE and np.all(np.abs(rel - np.round(rel)) * dt <= STEP_TOLERANCE):
        if frames_per_second is not None:  # the file's own rows and frame numbers, untouched
            return rows.copy(), float(frame_step if frame_step is not None else f_step)
        out = rows.copy()
        out[:, 0] = f0 + np.round(rel) * f_step
        return out[np.lexsort((out[:, 1], out[:, 0]))], f_step
    order = np.lexsort((times, rows[:, 1]))
    t, r = times[order], rows[order]
    agent_break = np.flatnonzero(np.diff(r[:, 1]) != 0) + 1
    pieces = []
    for start, stop in zip(np.r_[0, agent_break], np.r_[agent_break, len(r)]):
        ta, ra = t[start:stop], r[start:stop]
        gaps = np.flatnonzero(np.diff(ta) > GAP_FACTOR * step + STEP_TOLERANCE) + 1
        for lo, hi in zip(np.r_[0, gaps], np.r_[gaps, len(ta)]):
            ts, xs = ta[lo:hi], ra[lo:hi, 2:4]
            j_lo = int(np.ceil((ts[0] - t0) / dt - 1e-9))
            j_hi = int(np.floor((ts[-1] - t0) / dt + 1e-9))
            if j_hi < j_lo:
                continue
            j = np.arange(j_lo, j_hi + 1)
            tg = t0 + j * dt
            piece = np.empty((j.size, 4))
            piece[:, 0] = f0 + j * f_step
            piece[:, 1] = ra[0, 1]
            piece[:, 2] = np.interp(tg, ts, xs[:, 0])
            piece[:, 3] = np.interp(tg, ts, xs[:, 1])
            # a grid time on a sample takes the sample itself (no rounding from the interpolation weights)
            k = np.clip(np.searchsorted(ts, tg), 0, len(ts) - 1)
            km = np.maximum(k - 1, 0)
            near = np.where(np.abs(ts[k] - tg) <= np.abs(ts[km] - tg), k, km)
            hit = np.abs(ts[near] - tg) <= 1e-9
            piece[hit, 2:4] = xs[near[hit]]
            pieces.append(piece)
    if not pieces:
        return np.zeros((0, 4)), f_step
    out = np.concatenate(pieces)
    return out[np.lexsort((out[:, 1], out[:, 0]))], f_step
