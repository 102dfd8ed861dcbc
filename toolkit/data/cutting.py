"""Cutting recordings into fixed-length windows.

:func:`track_windows` takes every run of ``obs_len + pred_len`` consecutive
steps of one track (with ``min_pred_len``, also the runs cut short by the
track's end, their futures padded with NaN); :func:`social_gan_windows`
follows the rule of the public Social-GAN loader (the ``loo`` protocol's
default windows).
"""

from __future__ import annotations

import numpy as np

from toolkit.data.neighbours import DEFAULT_MAX_NEIGHBOURS, neighbours_at_frames
from toolkit.data.recordings import Recording, _format_id
from toolkit.windows import Windows

__all__ = ["track_windows", "social_gan_windows"]


def track_windows(
    recording: Recording,
    obs_len: int = 8,
    pred_len: int = 12,
    stride: int = 1,
    *,
    frame_range: tuple[float, float] | None = None,
    neighbours: bool = False,
    max_neighbours: int = DEFAULT_MAX_NEIGHBOURS,
    min_pred_len: int | None = None,
) -> Windows:
    """Windows of ``obs_len + pred_len`` consecutive steps of each track.

    With ``min_pred_len < pred_len``, a window may also start so late that
    the track ends after only ``h`` future steps, ``min_pred_len <= h <
    pred_len``: its future holds those ``h`` positions and then NaN (see
    :attr:`toolkit.windows.Windows.future_steps`), and its neighbours are
    looked up at the frames the track would have reached.

    Parameters
    ----------
    recording : Recording
    obs_len, pred_len : int
        Observed and predicted steps (defaults 8 and 12, 3.2 s and 4.8 s).
    stride : int
        Steps between the starts of consecutive windows of one track.
    frame_range : (float, float), optional
        Keep only windows whose every frame lies in ``[lo, hi)``.
    neighbours : bool
        Also collect the other pedestrians at each window's frames
        (:mod:`toolkit.data.neighbours`); default off.
    max_neighbours : int
        Neighbour slots per window, nearest first.
    min_pred_len : int, optional
        Fewest future steps a window may have (``None``: ``pred_len``, every
        window whole).

    Returns
    -------
    Windows
    """
    min_pred = pred_len if min_pred_len is None else int(min_pred_len)
    if obs_len < 2 or pred_len < 1 or stride < 1 or not 1 <= min_pred <= pred_len:
        raise ValueError(f"need obs_len >= 2, pred_len >= 1, stride >= 1, 1 <= min_pred_len <= pred_len; "
                         f"got {obs_len}, {pred_len}, {stride}, {min_pred_len}")
    seq_len = obs_len + pred_len
    shortest = obs_len + min_pred
    obs, fut, agents, starts, frames = [], [], [], [], []
    for track in recording.tracks():
        k = len(track.frames)
        if k < shortest:
            continue
        idx = np.arange(0, k - shortest + 1, stride)
        # positions past the track's end are NaN; their frames continue the track's step
        xy = np.concatenate([track.xy, np.full((seq_len - min_pred, 2), np.nan)]) if min_pred < pred_len else track.xy
        steps = idx[:, None] + np.arange(seq_len)[None, :]
        at = track.frames[np.minimum(steps, k - 1)] + np.maximum(steps - (k - 1), 0) * recording.frame_step
        if frame_range is not None:
            lo, hi = frame_range
            last = np.minimum(idx + seq_len - 1, k - 1)
            keep = (track.frames[idx] >= lo) & (track.frames[last] < hi)
            idx, at = idx[keep], at[keep]
        if idx.size == 0:
            continue
        win = np.lib.stride_tricks.sliding_window_view(xy, (seq_len, 2))[:, 0][idx]
        obs.append(win[:, :obs_len])
        fut.append(win[:, obs_len:])
        agents.extend([track.agent] * idx.size)
        starts.append(track.frames[idx])
        frames.append(at)
    if not obs:
        return _empty(recording, obs_len, pred_len, neighbours)
    n = len(agents)
    nb = None
    if neighbours:
        ids = {f"{recording.name}:{_format_id(p)}": p for p in np.unique(recording.rows[:, 1])}
        nb = neighbours_at_frames(
            recording, np.array([ids[a] for a in agents]), np.concatenate(frames), obs_len, max_neighbours
        )
    return Windows(
        obs=np.concatenate(obs),
        future=np.concatenate(fut),
        agent=np.asarray(agents),
        start_frame=np.concatenate(starts),
        source=np.full(n, recording.name),
        dt=recording.dt,
        neighbours=nb,
    )


def _empty(recording: Recording, obs_len: int, pred_len: int, neighbours: bool) -> Windows:
    """Zero windows, with zero neighbour slots when neighbours were asked for."""
    empty = Windows.empty(obs_len, pred_len, recording.dt)
    if not neighbours:
        return empty
    nb = neighbours_at_frames(recording, np.zeros(0), np.zeros((0, obs_len + pred_len)), obs_len, 0)
    return Windows(empty.obs, empty.future, empty.agent, empty.start_frame, empty.source, empty.dt, nb)


def social_gan_windows(
    recording: Recording,
    obs_len: int = 8,
    pred_len: int = 12,
    skip: int = 1,
    min_ped: int = 1,
    *,
    neighbours: bool = False,
    max_neighbours: int = DEFAULT_MAX_NEIGHBOURS,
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
    neighbours : bool
        Also collect the other pedestrians at each window's frames
        (:mod:`toolkit.data.neighbours`), including those not present
        throughout; default off. The windows of one sequence share a
        :attr:`~toolkit.windows.Windows.scene_id`.
    max_neighbours : int
        Neighbour slots per window, nearest first.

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
        return _empty(recording, obs_len, pred_len, neighbours)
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
    nb = None
    if neighbours:
        nb = neighbours_at_frames(recording, peds[ped_i], frames[offsets], obs_len, max_neighbours)
    return Windows(
        obs=win[:, :obs_len],
        future=win[:, obs_len:],
        agent=names[ped_i] if ped_i.size else np.zeros(0, dtype=str),
        start_frame=frames[s],
        source=np.full(ped_i.size, recording.name),
        dt=recording.dt,
        neighbours=nb,
    )
