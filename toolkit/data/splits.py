"""The one split builder: the split of a dataset under a protocol, built once per process.

Every part of a run gets its train / validation / test windows from
:func:`build_split`: the planning of a comparison (window counts, data
checks), the export of windows, the checks of prediction files, the strata
of the test windows and the job executor in every worker process. What a
split depends on is a :class:`SplitSettings` (frozen, hashable): the
dataset, the protocol, the window lengths and stride, the time step, the
frame rate, the ``loo`` fold and window rule, the seed of a ``random`` split, the data
directory of the built-in scenes, and whether windows carry neighbours.

A small memo per process keeps the splits built, keyed by the settings and
by the size and modification time of the data files read (a file edited
since is read again). A split without neighbours is also served from the
memoized split with neighbours of the same settings, with the neighbours
left out (the windows are the same; see ``tests/toolkit/test_splits.py``).
The memo holds at most :data:`MEMO_BYTES` of arrays (least recently used
splits leave first; the newest stays whatever its size);
:func:`clear_split_memo` empties it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.choices import DEFAULT_WINDOW_RULE
from toolkit.data.datasets import open_dataset
from toolkit.data.neighbours import DEFAULT_MAX_NEIGHBOURS
from toolkit.data.protocols import Split, check_window_rule, make_split
from toolkit.data.recordings import FRAME_DT
from toolkit.data.scenes import SCENES, resolve_data_dir
from toolkit.windows import Windows

__all__ = ["SplitSettings", "build_split", "clear_split_memo", "MEMO_BYTES"]

log = logging.getLogger(__name__)

#: Most bytes of window arrays the memo keeps (least recently used splits leave first).
MEMO_BYTES = 512 * 2**20


@dataclass(frozen=True)
class SplitSettings:
    """Everything a split depends on (frozen and hashable: the key of the memo of :func:`build_split`).

    Values are normalised on creation, so that settings that give the same
    split are equal: the protocol in lower case; the seed ``0`` unless the
    protocol is ``random`` (the only one that shuffles); for a built-in
    scene, ``dt`` of 0.4 s as ``None`` (its own step) and the data directory
    resolved to an absolute path (:func:`toolkit.data.scenes.resolve_data_dir`);
    for other datasets no data directory; ``max_neighbours`` the default
    when there are no neighbours.

    Parameters
    ----------
    dataset : str
        A built-in scene, or the label of a dataset of one's own (with
        ``source``), or anything :func:`toolkit.data.datasets.open_dataset`
        takes (a registered name, a file, a folder, a card), which
        :func:`build_split` resolves to its ``source``.
    protocol : str
        ``within``, ``loo``, ``random`` or ``card``.
    obs_len, pred_len, stride : int
    seed : int
        Shuffling seed of ``random``.
    dt : float, optional
        Window step (s); ``None``: a dataset card's, else 0.4.
    fps : float, optional
        Frames per second of the frame numbers of a dataset of one's own.
    fold : str, optional
        ``loo`` on a dataset of one's own: the file tested on.
    data_dir : str
        Data directory of the built-in scenes (``""``: the default one).
    source : dict or str, optional
        A dataset of one's own as :meth:`~toolkit.data.datasets.Dataset.to_dict`
        describes it; kept as its canonical JSON text.
    neighbours : bool
        Give every window its neighbours (:mod:`toolkit.data.neighbours`).
    max_neighbours : int
        Neighbour slots per window.
    windows : str
        The window rule of ``loo`` on a built-in scene (``sgan``, the
        default, ``trajectron`` or ``cvm``; :mod:`toolkit.data.protocols`).

    Raises
    ------
    DataMissingError
        A built-in scene and no data directory to be found.
    """

    dataset: str
    protocol: str = "within"
    obs_len: int = 8
    pred_len: int = 12
    stride: int = 1
    seed: int = 0
    dt: float | None = None
    fps: float | None = None
    fold: str | None = None
    data_dir: str = ""
    source: str | None = None
    neighbours: bool = False
    max_neighbours: int = DEFAULT_MAX_NEIGHBOURS
    windows: str = DEFAULT_WINDOW_RULE

    def __post_init__(self) -> None:
        protocol = str(self.protocol).strip().lower()
        source = self.source
        if source is not None and not isinstance(source, str):
            source = json.dumps(source, sort_keys=True, default=str)
        dt = None if self.dt is None else float(self.dt)
        if self.is_scene and source is None:
            if dt is not None and abs(dt - FRAME_DT) <= 1e-12:
                dt = None
            data_dir = str(resolve_data_dir(self.data_dir or None).resolve())
        else:
            data_dir = ""
        values = {
            "dataset": str(self.dataset), "protocol": protocol, "obs_len": int(self.obs_len),
            "pred_len": int(self.pred_len), "stride": int(self.stride),
            "seed": int(self.seed) if protocol == "random" else 0, "dt": dt,
            "fps": None if self.fps is None else float(self.fps), "fold": self.fold, "data_dir": data_dir,
            "source": source, "neighbours": bool(self.neighbours),
            "max_neighbours": int(self.max_neighbours) if self.neighbours else DEFAULT_MAX_NEIGHBOURS,
            "windows": check_window_rule(self.windows, protocol, scene=self.is_scene or protocol != "loo"),
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def is_scene(self) -> bool:
        """Whether ``dataset`` names a built-in ETH/UCY scene (and no ``source`` is given)."""
        return self.source is None and str(self.dataset).strip().lower() in SCENES

    def source_dict(self) -> dict[str, Any] | None:
        """``source`` as the dictionary :meth:`~toolkit.data.datasets.Dataset.from_dict` takes."""
        return None if self.source is None else json.loads(self.source)

    def without_neighbours(self) -> SplitSettings:
        """The same settings, windows without neighbours."""
        return replace(self, neighbours=False)


def _make(settings: SplitSettings) -> Split:
    """Build the split of ``settings`` (every call reads the data files and cuts the windows)."""
    return make_split(
        settings.dataset if settings.source is None else settings.source_dict(), settings.protocol,
        data_dir=settings.data_dir or None, obs_len=settings.obs_len, pred_len=settings.pred_len,
        stride=settings.stride, seed=settings.seed, dt=settings.dt, fps=settings.fps, fold=settings.fold,
        neighbours=settings.neighbours, max_neighbours=settings.max_neighbours, windows=settings.windows,
    )


def _stat(path: Path) -> tuple[str, int, int] | tuple[str]:
    try:
        st = path.stat()
    except OSError:
        return (str(path),)
    return (str(path), st.st_size, st.st_mtime_ns)


def _files_stamp(settings: SplitSettings) -> tuple:
    """Size and modification time of every data file the split may read (a file edited since: another key)."""
    if settings.source is not None:
        files = [Path(f) for f in settings.source_dict().get("files", ())]
    else:
        root = Path(settings.data_dir)
        files = sorted(p for p in root.glob("*/*") if not p.name.startswith("."))
    return tuple(_stat(p) for p in files)


def _resolved(settings: SplitSettings) -> SplitSettings:
    """Settings of a dataset named by path or registered name, with its description as ``source``."""
    if settings.source is not None or settings.is_scene:
        return settings
    return replace(settings, source=open_dataset(settings.dataset, fps=settings.fps).to_dict())


def _windows_bytes(windows: Windows) -> int:
    total = 0
    for part in (windows, windows.neighbours):
        if part is None:
            continue
        for f in fields(part):
            value = getattr(part, f.name)
            if isinstance(value, np.ndarray):
                total += value.nbytes
    return total


def _split_bytes(split: Split) -> int:
    return sum(_windows_bytes(w) for w in (split.train, split.val, split.test))


def _without_neighbours(split: Split) -> Split:
    return replace(split, **{part: replace(getattr(split, part), neighbours=None) for part in ("train", "val", "test")})


class _Memo:
    """Splits by (settings, files stamp), least recently used first, at most :data:`MEMO_BYTES` of arrays."""

    def __init__(self) -> None:
        self.entries: OrderedDict[tuple[SplitSettings, tuple], tuple[Split, int]] = OrderedDict()
        self.lock = threading.Lock()

    def get(self, key: tuple[SplitSettings, tuple]) -> Split | None:
        with self.lock:
            entry = self.entries.get(key)
            if entry is None:
                return None
            self.entries.move_to_end(key)
            return entry[0]

    def with_neighbours(self, settings: SplitSettings, stamp: tuple) -> Split | None:
        """A memoized split of the same settings whose windows carry neighbours (any number of slots)."""
        with self.lock:
            for (other, other_stamp), (split, _) in reversed(self.entries.items()):
                if other.neighbours and other_stamp == stamp and other.without_neighbours() == settings:
                    return split
        return None

    def put(self, key: tuple[SplitSettings, tuple], split: Split) -> None:
        with self.lock:
            self.entries[key] = (split, _split_bytes(split))
            self.entries.move_to_end(key)
            while len(self.entries) > 1 and sum(b for _, b in self.entries.values()) > MEMO_BYTES:
                self.entries.popitem(last=False)

    def clear(self) -> None:
        with self.lock:
            self.entries.clear()


_MEMO = _Memo()


def build_split(settings: SplitSettings) -> Split:
    """The split of ``settings``: from this process's memo, else built (and kept).

    Parameters
    ----------
    settings : SplitSettings

    Returns
    -------
    Split
        Its windows' ``neighbours`` are set exactly when ``settings.neighbours`` is.
        The same object for the same settings while the memo keeps it:
        treat it as read-only.

    Raises
    ------
    ConfigError, DataMissingError, DataError
        As :func:`toolkit.data.protocols.make_split`.
    """
    settings = _resolved(settings)
    stamp = _files_stamp(settings)
    key = (settings, stamp)
    split = _MEMO.get(key)
    if split is not None:
        return split
    if not settings.neighbours:
        richer = _MEMO.with_neighbours(settings, stamp)
        if richer is not None:
            return _without_neighbours(richer)
    t0 = time.perf_counter()
    split = _make(settings)
    log.debug("split of %s under %s built in %.2f s (%s windows%s)", split.dataset, split.protocol,
              time.perf_counter() - t0, split.counts(), ", with neighbours" if settings.neighbours else "")
    _MEMO.put(key, split)
    return split


def clear_split_memo() -> None:
    """Forget every split this process has built (the next :func:`build_split` reads the data again)."""
    _MEMO.clear()
