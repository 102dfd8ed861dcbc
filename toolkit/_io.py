"""File and value plumbing: atomic writes (a temporary file, then a rename), locks, sweeps, JSON coercion."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.errors import BusyError

__all__ = ["atomic_write_text", "atomic_write_bytes", "to_jsonable", "exclusive_lock", "sweep_stale_files",
           "ATOMIC_TEMP_PATTERN"]

#: Glob of the temporary files :func:`atomic_write_bytes` leaves when it is killed mid-write.
ATOMIC_TEMP_PATTERN = ".*.tmp"


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never a part.

    Parameters
    ----------
    path : str or Path
    data : bytes

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_current_umask())  # mkstemp creates 0600 files
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; see :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def entry_checksum(blob: bytes, record: dict[str, Any]) -> str:
    """SHA-256 over a cache entry's data file and every field of its JSON but the checksum itself.

    The model cache (:mod:`bayes.cache`) and the forecast cache
    (:mod:`toolkit.scoring.forecast_cache`) keep an entry as a JSON record
    vouching for one data file (weights, arrays); this is their checksum.
    """
    fields = {k: v for k, v in record.items() if k != "sha256"}
    h = hashlib.sha256()
    h.update(hashlib.sha256(blob).digest())
    h.update(json.dumps(fields, sort_keys=True, separators=(",", ":"), allow_nan=True).encode("utf-8"))
    return h.hexdigest()


def read_checked_entry(json_path: Path, blob_path: Path, *, fmt: int, key: str,
                       what: str) -> tuple[dict[str, Any], bytes]:
    """A cache entry's JSON record and data file, checked: its format, its key and :func:`entry_checksum`.

    Raises
    ------
    ValueError, OSError
        The entry is unusable (the message says why; ``what`` names the data
        file's contents in it, e.g. ``"weights"``).
    """
    record = json.loads(json_path.read_text(encoding="utf-8"))
    if not isinstance(record, dict) or record.get("format") != fmt:
        raise ValueError(f"format {record.get('format') if isinstance(record, dict) else '?'}, expected {fmt}")
    if record.get("key") != key:
        raise ValueError(f"entry is for key {record.get('key')!r}")
    blob = blob_path.read_bytes()
    if entry_checksum(blob, record) != record.get("sha256"):
        raise ValueError(f"checksum over {what} and metadata does not match")
    return record, blob


def to_jsonable(value: Any) -> Any:
    """Numbers, strings, lists and dicts for JSON: arrays become lists, numpy scalars Python numbers."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value




@contextlib.contextmanager
def exclusive_lock(path: str | Path, *, what: str, wait: float = 0.0, poll: float = 0.2) -> Iterator[Path]:
    """Hold an exclusive advisory lock (``flock``) on ``path`` for the ``with`` block.

    The lock ends with the process (the kernel drops it), so a killed run
    never leaves a stale lock behind. The file records who holds it.

    Parameters
    ----------
    path : str or Path
        The lock file (created when absent; never deleted).
    what : str
        What the lock guards, for the message (e.g. ``"the run directory results/lb.runs"``).
    wait : float
        Seconds to wait for another holder to finish before refusing.
    poll : float
        Seconds between attempts while waiting.

    Raises
    ------
    BusyError
        Another process holds the lock after ``wait`` seconds; one line naming it.
    """
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_current_umask())
    try:
        deadline = time.monotonic() + max(0.0, wait)
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise BusyError(f"{what} is in use by another run ({_holder(path)}); wait for it to end "
                                    f"or choose another output") from None
                time.sleep(poll)
        holder = {"pid": os.getpid(), "host": socket.gethostname(),
                  "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(holder).encode("utf-8"), 0)
        yield path
    finally:
        os.close(fd)  # releases the lock


def _holder(path: Path) -> str:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return f"process {int(doc['pid'])} on {doc['host']}, since {doc['since']}"
    except Exception:  # noqa: BLE001 - the description is best effort
        return "holder unknown"


def sweep_stale_files(root: str | Path, patterns: Iterable[str], older_than: float, *,
                      recursive: bool = True) -> list[Path]:
    """Delete the files under ``root`` matching any glob of ``patterns`` last changed before ``older_than``.

    For the debris of killed processes (temporary files of interrupted atomic
    writes, hand-over files of dead workers). Files that vanish meanwhile are
    skipped.

    Parameters
    ----------
    root : str or Path
        Searched recursively, unless ``recursive`` is false.
    patterns : iterable of str
        File-name globs, e.g. ``".*.tmp"``.
    older_than : float
        A time (seconds since the epoch); newer files are kept.

    Returns
    -------
    list of Path
        The files removed.
    """
    root = Path(root)
    removed: list[Path] = []
    if not root.is_dir():
        return removed
    for pattern in patterns:
        for p in (root.rglob(pattern) if recursive else root.glob(pattern)):
            try:
                if p.is_file() and not p.is_symlink() and p.stat().st_mtime < older_than:
                    p.unlink()
                    removed.append(p)
            except FileNotFoundError:
                continue
    return removed
