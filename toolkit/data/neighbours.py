"""The other pedestrians around each window: who they are, where they were, where they went.

Who is a neighbour
------------------
For a window of pedestrian ``p`` covering frames ``f_0 .. f_{obs_len + pred_len - 1}``
of a file, a neighbour is any other pedestrian of the same file with a row
at one or more of the **observed** frames ``f_0 .. f_{obs_len - 1}``. Its
positions at all of the window's frames are kept (``NaN`` and ``mask``
``False`` where it has no row). Pedestrians who appear only during the
predicted frames are not neighbours: the set of neighbours, their order and
everything else a predictor sees depends on the observed frames only.

Order and cut
-------------
Neighbours are ranked nearest first by their distance to ``p``'s last
observed position: those present at the last observed frame come first, by
their distance there; those who left earlier follow, by the distance of
their last observed position. The first ``max_neighbours`` are kept (ties
keep the order of pedestrian ids); unused slots are empty (agent ``""``).

Scenes
------
Windows of one file starting at the same frame form one scene sequence
(:attr:`toolkit.windows.Windows.scene_id`); under the Social-GAN windowing
every pedestrian of a kept sequence has a window, so each neighbour who is
present throughout is itself a window of the scene
(:func:`neighbour_window_index` finds it).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict

import numpy as np

from toolkit.data.recordings import Recording, _format_id
from toolkit.windows import Neighbours, Windows

__all__ = ["DEFAULT_MAX_NEIGHBOURS", "neighbours_at_frames", "neighbour_window_index"]

#: Neighbour slots per window unless told otherwise.
DEFAULT_MAX_NEIGHBOURS = 10


def neighbours_at_frames(
    recording: Recording,
    ped_ids: np.ndarray,
    frames: np.ndarray,
    obs_len: int,
    max_neighbours: int = DEFAULT_MAX_NEIGHBOURS,
) -> Neighbours:
    """The neighbours of windows given by pedestrian and frames (see the module docstring).

    Parameters
    ----------
    recording : Recording
        The file the windows were cut from.
    ped_ids : ndarray, shape (n,)
        Pedestrian id (the file's ``ped_id`` column) of each window.
    frames : ndarray, shape (n, obs_len + pred_len)
        Frame number of every step of each window; each observed one is a frame of the file (a future
        frame that is not, as past the end of the recording, has no neighbour present).
    obs_len : int
        Observed steps.
    max_neighbours : int
        Slots per window, ``K >= 0``.

    Returns
    -------
    Neighbours
        ``obs`` ``(n, K, obs_len, 2)``, ``future`` ``(n, K, pred_len, 2)``,
        ``mask`` ``(n, K, obs_len + pred_len)``, ``agent`` ``(n, K)``.
    """
    if max_neighbours < 0:
        raise ValueError(f"max_neighbours must be >= 0, got {max_neighbours}")
    frames = np.asarray(frames, dtype=np.float64)
    ped_ids = np.asarray(ped_ids, dtype=np.float64)
    n = ped_ids.shape[0]
    if frames.ndim != 2 or frames.shape[0] != n or frames.shape[1] <= obs_len:
        raise ValueError(f"frames must have shape ({n}, obs_len + pred_len > {obs_len}), got {frames.shape}")
    seq_len = frames.shape[1]
    k_max = int(max_neighbours)
    obs_out = np.full((n, k_max, obs_len, 2), np.nan)
    fut_out = np.full((n, k_max, seq_len - obs_len, 2), np.nan)
    mask_out = np.zeros((n, k_max, seq_len), dtype=bool)
    agent_out = np.full((n, k_max), "", dtype=object)
    rows = recording.rows
    if n == 0 or k_max == 0 or len(rows) == 0:
        return Neighbours(obs_out, fut_out, mask_out, agent_out.astype(str))

    uframes, frame_idx = np.unique(rows[:, 0], return_inverse=True)
    peds, ped_idx = np.unique(rows[:, 1], return_inverse=True)
    present = np.zeros((peds.size, uframes.size), dtype=bool)
    present[ped_idx, frame_idx] = True
    pos = np.full((peds.size, uframes.size, 2), np.nan)
    pos[ped_idx, frame_idx] = rows[:, 2:4]
    names = np.array([f"{recording.name}:{_format_id(p)}" for p in peds], dtype=object)

    win_frames = np.clip(np.searchsorted(uframes, frames), 0, uframes.size - 1)
    known = uframes[win_frames] == frames
    if not known[:, :obs_len].all():
        raise ValueError(f"frames hold observed frame numbers that are not frames of {recording.name!r}")
    # a future frame past the file's rows (a future cut short by the end of the recording): nobody is there
    present = np.concatenate([present, np.zeros((peds.size, 1), dtype=bool)], axis=1)
    pos = np.concatenate([pos, np.full((peds.size, 1, 2), np.nan)], axis=1)
    win_frames = np.where(known, win_frames, uframes.size)
    win_ped = np.clip(np.searchsorted(peds, ped_ids), 0, peds.size - 1)
    if not np.array_equal(peds[win_ped], ped_ids):
        raise ValueError(f"ped_ids hold ids that are not pedestrians of {recording.name!r}")

    scenes, scene_of = np.unique(win_frames, axis=0, return_inverse=True)
    scene_of = np.asarray(scene_of).reshape(-1)
    order = np.argsort(scene_of, kind="stable")
    bounds = np.flatnonzero(np.diff(scene_of[order])) + 1
    for members in np.split(order, bounds):
        fi = scenes[scene_of[members[0]]]
        here = present[:, fi]  # (P, seq_len)
        cand = np.flatnonzero(here[:, :obs_len].any(axis=1))
        c_present = here[cand]  # (C, seq_len)
        c_pos = pos[cand][:, fi]  # (C, seq_len, 2)
        # last observed position of each candidate
        last_t = obs_len - 1 - np.argmax(c_present[:, :obs_len][:, ::-1], axis=1)
        c_last = c_pos[np.arange(cand.size), last_t]  # (C, 2)
        away = last_t != obs_len - 1
        me = pos[win_ped[members], fi[obs_len - 1]]  # (m, 2)
        dist = np.linalg.norm(c_last[None] - me[:, None], axis=-1)  # (m, C)
        key = dist + np.where(away, 1e12, 0.0)[None]
        key[cand[None, :] == win_ped[members][:, None]] = np.inf
        rank = np.argsort(key, axis=1, kind="stable")[:, :k_max]
        taken = np.take_along_axis(key, rank, axis=1) < np.inf  # (m, k)
        kk = rank.shape[1]
        rows_m = members[:, None]
        sel_pos = c_pos[rank]  # (m, k, seq_len, 2)
        sel_mask = c_present[rank] & taken[..., None]
        sel_pos = np.where(sel_mask[..., None], sel_pos, np.nan)
        obs_out[rows_m, np.arange(kk)] = sel_pos[:, :, :obs_len]
        fut_out[rows_m, np.arange(kk)] = sel_pos[:, :, obs_len:]
        mask_out[rows_m, np.arange(kk)] = sel_mask
        agent_out[rows_m, np.arange(kk)] = np.where(taken, names[cand][rank], "")
    return Neighbours(obs_out, fut_out, mask_out, agent_out.astype(str))


def neighbour_window_index(windows: Windows) -> np.ndarray:
    """Index of each neighbour's own window in the same scene sequence, or -1.

    Parameters
    ----------
    windows : Windows
        With neighbours.

    Returns
    -------
    ndarray of int, shape (n, K)
        ``j`` where neighbour slot ``k`` of window ``i`` is the pedestrian of
        window ``j`` and both windows share a :attr:`~toolkit.windows.Windows.scene_id`;
        -1 for empty slots and neighbours without a window of that scene;
        read-only. Computed once for the same windows (the same scene ids,
        pedestrians and neighbour slots), however many metrics and jobs ask.

    Raises
    ------
    ValueError
        When ``windows`` carries no neighbours.
    """
    nb = windows.neighbours
    if nb is None:
        raise ValueError("windows carry no neighbours (build them with neighbours=True)")
    scene = windows.scene_id
    h = hashlib.sha256()
    for part in (scene, windows.agent.astype(str), nb.agent.astype(str)):
        h.update(f"{part.shape}{part.dtype.str}".encode())
        h.update(np.ascontiguousarray(part).tobytes())
    key = h.digest()
    with _WINDOW_INDEX_LOCK:
        index = _WINDOW_INDEX.get(key)
        if index is not None:
            _WINDOW_INDEX.move_to_end(key)
            return index
    index = _window_index(scene, windows.agent, nb.agent)
    index.setflags(write=False)
    with _WINDOW_INDEX_LOCK:
        _WINDOW_INDEX[key] = index
        while len(_WINDOW_INDEX) > _WINDOW_INDEX_CAPACITY:
            _WINDOW_INDEX.popitem(last=False)
    return index


#: The window indices of the last few sets of windows, by a digest of the labels they are read from:
#: every job scoring the same test windows (and every scene metric of one job) finds its neighbours once.
_WINDOW_INDEX: OrderedDict[bytes, np.ndarray] = OrderedDict()
_WINDOW_INDEX_CAPACITY = 8
_WINDOW_INDEX_LOCK = threading.Lock()


def _window_index(scene: np.ndarray, agent: np.ndarray, slots: np.ndarray) -> np.ndarray:
    lookup = {(s, a): i for i, (s, a) in enumerate(zip(scene.tolist(), agent.astype(str).tolist()))}
    out = np.full(slots.shape, -1, dtype=np.int64)
    for i, s in enumerate(scene.tolist()):
        for k, a in enumerate(slots[i].tolist()):
            if a:
                out[i, k] = lookup.get((s, a), -1)
    return out
