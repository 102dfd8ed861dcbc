"""The model cache: trained weights keyed by everything that determines them.

A key is a hash of the architecture, the training hyper-parameters (not the
inference-only ones such as ``mc_samples``), the training seed, the window
lengths and the fingerprints of the training and validation windows (which
cover the dataset and the protocol). The deterministic and the MC-dropout
variant of a network therefore share one key and one trained model.

Two layers:

memory
    A small in-process table, so that the second variant of a network in
    one process reuses the model without reading the disk.
disk
    One folder per key under the cache directory, holding ``weights.pt``
    (a ``state_dict`` written with :func:`torch.save`, read back with
    ``torch.load(..., weights_only=True)``) and ``entry.json`` (the key, the
    normalisation statistics and the facts of training, and one SHA-256 over
    the weights *and* every other field of the JSON, so an edited normaliser
    is caught like a damaged weight). Both files are written atomically. An
    entry whose JSON does not parse, whose key or checksum does not match, or
    whose weights do not load is reported with one warning line, moved aside
    (renamed ``<key>.damaged-<UTC time>``, never deleted, so it can be
    inspected) and rebuilt by the caller.

The cache directory is, in order: the ``cache_dir`` argument, the
environment variable ``TRAJ_CACHE_DIR``, ``<user cache>/traj-toolkit/models``.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from toolkit._io import atomic_write_bytes, atomic_write_text, entry_checksum, read_checked_entry

__all__ = [
    "CACHE_FORMAT",
    "CacheEntry",
    "cache_key",
    "resolve_cache_dir",
    "load_entry",
    "store_entry",
    "memory_get",
    "memory_put",
    "clear_memory_cache",
    "entry_dir",
    "entry_checksum",
]

log = logging.getLogger(__name__)

#: Version of the entry layout and of the training code; bump to invalidate old entries.
CACHE_FORMAT = 2
#: Entries kept in memory per process.
MEMORY_CAPACITY = 32

WEIGHTS_FILE = "weights.pt"
ENTRY_FILE = "entry.json"


@dataclass(frozen=True)
class CacheEntry:
    """A trained model: weights and the JSON-able facts needed to use it.

    Parameters
    ----------
    key : str
    state_dict : dict of str to Tensor
    meta : dict
        ``arch``, ``obs_len``, ``pred_len``, ``normaliser``, ``train_report``, ...
    """

    key: str
    state_dict: dict[str, torch.Tensor]
    meta: dict[str, Any]


def resolve_cache_dir(cache_dir: str | os.PathLike | None) -> Path:
    """The model cache directory: the argument, else ``$TRAJ_CACHE_DIR``, else the user cache."""
    if cache_dir:
        return Path(cache_dir).expanduser()
    env = os.environ.get("TRAJ_CACHE_DIR", "")
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("traj-toolkit")) / "models"


def cache_key(arch: str, train_params: dict[str, Any], data: dict[str, Any]) -> str:
    """Hash of what determines the trained weights.

    Parameters
    ----------
    arch : str
        Architecture name (shared by both variants, e.g. ``"lstm"``).
    train_params : dict
        Hyper-parameters that influence training, JSON-able.
    data : dict
        Fingerprints of the training and validation windows, window lengths, ``dt``.

    Returns
    -------
    str
        ``"<arch>-<20 hex digits>"``, usable as a folder name.
    """
    payload = json.dumps(
        {"format": CACHE_FORMAT, "arch": arch, "params": train_params, "data": data},
        sort_keys=True, default=str,
    )
    return f"{arch}-{hashlib.sha256(payload.encode()).hexdigest()[:20]}"


def entry_dir(cache_dir: Path, key: str) -> Path:
    """The folder of one entry."""
    return Path(cache_dir) / key


# -------------------------------------------------------------------- memory
_MEMORY: OrderedDict[tuple[str, str], tuple[CacheEntry, bool]] = OrderedDict()


def memory_get(cache_dir: Path, key: str, *, trained_only: bool = False) -> CacheEntry | None:
    """The entry kept in memory for ``key`` in ``cache_dir``, or ``None``.

    Parameters
    ----------
    trained_only : bool
        Only return an entry trained in this process (not one read from disk);
        used when retraining is forced.
    """
    slot = (str(Path(cache_dir).resolve()), key)
    item = _MEMORY.get(slot)
    if item is None:
        return None
    entry, trained_here = item
    if trained_only and not trained_here:
        return None
    _MEMORY.move_to_end(slot)
    return entry


def memory_put(cache_dir: Path, entry: CacheEntry, *, trained_here: bool) -> None:
    """Keep ``entry`` in memory (tensors are copied), evicting the oldest beyond capacity."""
    slot = (str(Path(cache_dir).resolve()), entry.key)
    frozen = CacheEntry(entry.key, {k: v.detach().clone() for k, v in entry.state_dict.items()}, dict(entry.meta))
    _MEMORY[slot] = (frozen, trained_here)
    _MEMORY.move_to_end(slot)
    while len(_MEMORY) > MEMORY_CAPACITY:
        _MEMORY.popitem(last=False)


def clear_memory_cache() -> None:
    """Forget every entry kept in memory (the disk cache is untouched)."""
    _MEMORY.clear()


# ---------------------------------------------------------------------- disk
def store_entry(cache_dir: Path, entry: CacheEntry) -> Path:
    """Write ``entry`` to disk atomically (weights first, then the JSON that vouches for them).

    Returns
    -------
    Path
        The entry's folder.
    """
    folder = entry_dir(cache_dir, entry.key)
    buf = io.BytesIO()
    torch.save(entry.state_dict, buf)
    weights = buf.getvalue()
    atomic_write_bytes(folder / WEIGHTS_FILE, weights)
    # round-trip the metadata through JSON first, so the checksum covers what a reader will parse
    record = json.loads(json.dumps({
        "format": CACHE_FORMAT,
        "key": entry.key,
        "torch": torch.__version__,
        "meta": entry.meta,
    }))
    record["sha256"] = entry_checksum(weights, record)
    atomic_write_text(folder / ENTRY_FILE, json.dumps(record, indent=2, sort_keys=True))
    return folder


def _move_aside(folder: Path) -> Path | None:
    """Rename a damaged entry's folder out of the way (kept for inspection); ``None`` if that failed."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    for n in range(100):
        target = folder.with_name(f"{folder.name}.damaged-{stamp}-{os.getpid()}-{n}")
        if target.exists():
            continue
        try:
            folder.rename(target)
        except OSError:
            return None  # already moved by another process, or a read-only cache
        return target
    return None


def load_entry(cache_dir: Path, key: str) -> CacheEntry | None:
    """Read the entry of ``key``; ``None`` when absent or unusable.

    An unusable entry (unparsable, for another key or format, a checksum over
    weights and metadata that does not match, weights that do not load) is
    reported with one warning line naming it, and moved aside so that the
    caller's retrained entry takes its place.

    Returns
    -------
    CacheEntry or None
    """
    folder = entry_dir(cache_dir, key)
    json_path, weights_path = folder / ENTRY_FILE, folder / WEIGHTS_FILE
    if not json_path.exists() and not weights_path.exists():
        return None
    try:
        record, weights = read_checked_entry(json_path, weights_path, fmt=CACHE_FORMAT, key=key, what="weights")
        state = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise ValueError("weights file does not hold a state_dict")
        meta = record["meta"]
        if not isinstance(meta, dict):
            raise ValueError("entry metadata is not a mapping")
    except Exception as exc:  # noqa: BLE001 - any damage means: rebuild
        moved = _move_aside(folder)
        where = f"moved aside to {moved.name}" if moved is not None else "could not be moved aside"
        detail = str(exc).splitlines()[0] if str(exc) else ""
        log.warning("model cache entry %s is unusable (%s: %s); %s, retraining", folder, type(exc).__name__,
                    detail, where)
        return None
    return CacheEntry(key, state, meta)
