"""The parsed-rows cache: a large trajectory file is parsed once, then memory-mapped by every process.

A run reads its data files in the parent (to check them before any job
starts) and again in every worker process. For files of at least
:data:`PARSED_CACHE_MIN_BYTES`, the first reader keeps the parsed, sorted
rows ``(m, 4)`` as ``<cache>/<sha256 of the file>-v<format>.npy``; later
readers map that file read-only instead of parsing again, so the processes
of a run share one copy of the rows in the page cache.

The cache vouches for itself: beside each ``.npy`` a JSON records the
source file's SHA-256, the shape and the SHA-256 of the ``.npy``. An entry
that fails any check is reported in one warning line naming it, moved aside
(renamed ``*.damaged-<UTC time>``, never deleted) and parsed again. Only
rows that passed every validation of the reader are ever kept.

The cache directory is ``$TRAJ_PARSED_CACHE`` (``off`` disables the cache),
else ``<user cache>/traj-toolkit/parsed``.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from toolkit._io import atomic_write_bytes, atomic_write_text

__all__ = ["PARSED_CACHE_ENV_VAR", "PARSED_CACHE_MIN_BYTES", "PARSED_FORMAT", "parsed_cache_dir", "cached_rows"]

log = logging.getLogger(__name__)

#: Environment variable naming the cache directory (``off`` disables the cache).
PARSED_CACHE_ENV_VAR = "TRAJ_PARSED_CACHE"
#: Files smaller than this are parsed every time (they parse in well under a second).
PARSED_CACHE_MIN_BYTES = 16 << 20
#: Version of the parsed rows' meaning; bump when the reader's output changes (2: agent ids read as
#: text, so that ids beyond 2**53 are no longer merged).
PARSED_FORMAT = 2

_CHUNK = 1 << 20


def parsed_cache_dir() -> Path | None:
    """The cache directory: ``$TRAJ_PARSED_CACHE``, else the user cache; ``None`` when disabled."""
    env = os.environ.get(PARSED_CACHE_ENV_VAR)
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("traj-toolkit")) / "parsed"


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


def _array_sha256(rows: np.ndarray) -> str:
    flat = np.ascontiguousarray(rows).reshape(-1)
    h = hashlib.sha256()
    step = _CHUNK // 8
    for i in range(0, flat.size, step):
        h.update(memoryview(flat[i:i + step]).cast("B"))
    return h.hexdigest()


def _move_aside(paths: list[Path]) -> str:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    moved = []
    for p in paths:
        if p.exists():
            try:
                p.rename(p.with_name(f"{p.name}.damaged-{stamp}-{os.getpid()}"))
                moved.append(p.name)
            except OSError:
                return "could not be moved aside"
    return "moved aside" if moved else "already gone"


def _load(rows_path: Path, meta_path: Path, source_sha256: str) -> np.ndarray | None:
    if not rows_path.exists() and not meta_path.exists():
        return None
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        if not isinstance(meta, dict) or meta.get("format") != PARSED_FORMAT:
            raise ValueError("not an entry of this format")
        if meta.get("source_sha256") != source_sha256:
            raise ValueError("entry of another file")
        rows = np.load(rows_path, mmap_mode="r", allow_pickle=False)
        if rows.dtype != np.float64 or rows.ndim != 2 or rows.shape[1] != 4 or list(rows.shape) != meta.get("shape"):
            raise ValueError(f"rows of shape {rows.shape} and dtype {rows.dtype}")
        if _array_sha256(rows) != meta.get("rows_sha256"):
            raise ValueError("rows checksum does not match")
    except Exception as exc:  # noqa: BLE001 - any damage: parse again
        where = _move_aside([meta_path, rows_path])
        log.warning("parsed-rows cache entry %s is unusable (%s: %s); %s, parsing the file again", rows_path,
                    type(exc).__name__, (str(exc).splitlines() or [""])[0], where)
        return None
    return rows


def _store(cache: Path, rows_path: Path, meta_path: Path, source_sha256: str, rows: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(rows, dtype=np.float64), allow_pickle=False)
    atomic_write_bytes(rows_path, buf.getvalue())
    del buf
    meta = {"format": PARSED_FORMAT, "source_sha256": source_sha256, "shape": list(rows.shape),
            "rows_sha256": _array_sha256(rows)}
    atomic_write_text(meta_path, json.dumps(meta, sort_keys=True))


def cached_rows(path: Path, parse: Callable[[Path], np.ndarray]) -> np.ndarray:
    """The parsed rows of ``path``: from the cache when it holds them, else ``parse(path)`` (then kept).

    Parameters
    ----------
    path : Path
        A trajectory file.
    parse : callable
        The reader: ``path`` to validated, sorted rows ``(m, 4)``; its errors propagate.

    Returns
    -------
    ndarray, shape (m, 4)
        Read-only (memory-mapped) when it came from the cache.
    """
    cache = parsed_cache_dir()
    if cache is None or path.stat().st_size < PARSED_CACHE_MIN_BYTES:
        return parse(path)
    digest = _file_sha256(path)
    rows_path = cache / f"{digest}-v{PARSED_FORMAT}.npy"
    meta_path = cache / f"{digest}-v{PARSED_FORMAT}.json"
    rows = _load(rows_path, meta_path, digest)
    if rows is not None:
        return rows
    rows = parse(path)
    try:
        _store(cache, rows_path, meta_path, digest, rows)
    except OSError as exc:
        log.warning("could not keep the parsed rows of %s in %s: %s", path, cache, exc)
    return rows
