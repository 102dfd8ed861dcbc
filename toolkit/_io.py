"""File and value plumbing: atomic writes (a temporary file, then a rename), locks, sweeps, JSON coercion."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import socket
import struct
import tempfile
import time
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.errors import BusyError

__all__ = ["atomic_write_text", "atomic_write_bytes", "to_jsonable", "exclusive_lock", "sweep_stale_files",
           "entry_checksum", "data_digest", "DATA_DIGESTS", "read_checked_entry", "read_entry_record",
           "check_entry_blob", "read_npz_arrays",
           "read_npy_header",
           "NPZ_ALIGNMENT",
           "ATOMIC_TEMP_PATTERN"]

#: Glob of the temporary files :func:`atomic_write_bytes` leaves when it is killed mid-write.
ATOMIC_TEMP_PATTERN = ".*.tmp"


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes | bytearray | memoryview) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the new one, never a part.

    Parameters
    ----------
    path : str or Path
    data : bytes, bytearray or memoryview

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


#: How :func:`entry_checksum` digests an entry's data file, by the name its record gives in ``data_digest``.
DATA_DIGESTS = ("sha256", "crc32")


def data_digest(blob: bytes | bytearray | memoryview, scheme: str = "sha256") -> bytes:
    """The digest of a cache entry's data file that :func:`entry_checksum` covers.

    ``sha256`` (a record without ``data_digest``): the file's SHA-256.
    ``crc32``: zlib's CRC-32 of the file and its length, 3.5 times faster
    over the forecast cache's files of up to 900 MB; it finds any damage of
    up to 32 bits, a cut file, and other damage but for one time in 2^32
    (a cache guards against damage, not against someone who can write it).

    Raises
    ------
    ValueError
        For another scheme.
    """
    if scheme == "sha256":
        return hashlib.sha256(blob).digest()
    if scheme == "crc32":
        return f"crc32:{zlib.crc32(blob):08x}:{len(memoryview(blob).cast('B'))}".encode("ascii")
    raise ValueError(f"unknown data digest {scheme!r} (known: {', '.join(DATA_DIGESTS)})")


def entry_checksum(blob: bytes | bytearray | memoryview, record: dict[str, Any]) -> str:
    """SHA-256 over a cache entry's data file and every field of its JSON but the checksum itself.

    The model cache (:mod:`bayes.cache`) and the forecast cache
    (:mod:`toolkit.scoring.forecast_cache`) keep an entry as a JSON record
    vouching for one data file (weights, arrays); this is their checksum.
    The data file enters by :func:`data_digest` of the scheme the record
    names in ``data_digest`` (a field the checksum covers), SHA-256 when it
    names none.

    Raises
    ------
    ValueError
        When the record names an unknown scheme.
    """
    fields = {k: v for k, v in record.items() if k != "sha256"}
    h = hashlib.sha256()
    h.update(data_digest(blob, fields.get("data_digest", "sha256")))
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
    record = read_entry_record(json_path, fmt=fmt, key=key)
    blob = blob_path.read_bytes()
    check_entry_blob(blob, record, what=what)
    return record, blob


def read_entry_record(json_path: Path, *, fmt: int, key: str) -> dict[str, Any]:
    """A cache entry's JSON record, checked for its format and its key (see :func:`read_checked_entry`)."""
    record = json.loads(json_path.read_text(encoding="utf-8"))
    if not isinstance(record, dict) or record.get("format") != fmt:
        raise ValueError(f"format {record.get('format') if isinstance(record, dict) else '?'}, expected {fmt}")
    if record.get("key") != key:
        raise ValueError(f"entry is for key {record.get('key')!r}")
    return record


def check_entry_blob(blob: bytes | bytearray | memoryview, record: dict[str, Any], *, what: str) -> None:
    """Raise ``ValueError`` unless ``blob`` is the data file ``record`` vouches for (:func:`entry_checksum`)."""
    if entry_checksum(blob, record) != record.get("sha256"):
        raise ValueError(f"checksum over {what} and metadata does not match")


#: Bytes to which :func:`read_npz_arrays` aligns the largest array of a file in memory.
NPZ_ALIGNMENT = 64


def read_npz_arrays(path: str | Path, names: Iterable[str] | None, *,
                    check: Callable[[memoryview], None] | None = None) -> dict[str, np.ndarray]:
    """The arrays ``names`` of an ``.npz`` file, read from disk once: views into one buffer, not copies.

    ``np.load`` reads each member of the zip file into a bytes object, checks
    its CRC and copies it into an array (and a caller that wants an array it
    owns copies it again): four copies of a 500 MB forecast. Here the file
    is read once into a buffer placed so that its largest member's array
    starts at an address aligned to :data:`NPZ_ALIGNMENT` bytes;
    ``check(buffer)`` runs on the file's bytes (a checksum of the whole
    file, which the CRCs then add nothing to) before any array is made; and
    each array of an uncompressed member (``np.savez``) is a writable view
    into the buffer when its data is aligned for its type, else an aligned
    copy. A compressed member, or an ``.npy`` header of a version other than
    1.0 and 2.0, is read by ``np.load``. Names the file lacks are left out;
    ``names=None`` reads every member, in the file's order.

    Raises
    ------
    ValueError, OSError
        The file is not a readable ``.npz`` (or ``check`` raised).
    """
    path = Path(path)
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        try:
            with zipfile.ZipFile(fh) as zf:
                infos = {(i.filename[:-4] if i.filename.endswith(".npy") else i.filename): i for i in zf.infolist()}
        except zipfile.BadZipFile as exc:
            raise ValueError(f"{path.name} is not an .npz file ({exc})") from None
        # where each stored member's array starts in the file, its shape, order and type (from its .npy header)
        layout = {name: _stored_array(fh, info, path) for name, info in infos.items()
                  if info.compress_type == zipfile.ZIP_STORED}
        layout = {name: found for name, found in layout.items() if found is not None}
        buffer = bytearray(size + NPZ_ALIGNMENT)
        base = np.frombuffer(buffer, dtype=np.uint8).ctypes.data
        largest = max(layout, key=lambda k: infos[k].file_size, default=None)
        pad = (-(base + (layout[largest][0] if largest is not None else 0))) % NPZ_ALIGNMENT
        view = memoryview(buffer)[pad: pad + size]
        fh.seek(0)
        got = 0
        while got < size:
            n = fh.readinto(view[got:])
            if not n:
                break
            got += n
        if got != size:
            raise ValueError(f"{path.name} changed while it was read")
    if check is not None:
        check(view)
    out: dict[str, np.ndarray] = {}
    for name in (infos if names is None else names):
        if name in layout:
            offset, shape, fortran, dtype = layout[name]
            array = np.frombuffer(buffer, dtype=dtype, count=math.prod(shape), offset=pad + offset).reshape(
                shape, order="F" if fortran else "C")
            out[name] = array if array.flags.aligned else array.copy(order="K")
        elif name in infos:
            with np.load(io.BytesIO(view), allow_pickle=False) as npz:
                out[name] = np.array(npz[name])
    return out


def read_npy_header(fh: Any) -> tuple[tuple[int, ...], bool, np.dtype]:
    """Shape, Fortran order and dtype from the header of a ``.npy`` stream, which is left at the array's data.

    Raises
    ------
    ValueError
        A header of a version other than 1.0 and 2.0, or none.
    """
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f".npy format version {version} is not supported")
    return tuple(int(d) for d in shape), bool(fortran), np.dtype(dtype)


def _stored_array(fh: Any, info: zipfile.ZipInfo, path: Path) -> tuple[int, tuple[int, ...], bool, np.dtype] | None:
    """Where a stored member's array starts in the open ``.npz`` file, with its shape, order and dtype;
    ``None`` when its ``.npy`` header is not one :func:`read_npy_header` reads (``np.load`` then reads it)."""
    fh.seek(info.header_offset)
    local = fh.read(30)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        raise ValueError(f"member {info.filename!r} of {path.name} has no local header")
    name_len, extra_len = struct.unpack("<HH", local[26:30])
    start = info.header_offset + 30 + name_len + extra_len  # the member's data follows its name and extra field
    fh.seek(start)
    try:
        shape, fortran, dtype = read_npy_header(fh)
    except ValueError:
        return None
    if dtype.hasobject:
        raise ValueError(f"member {info.filename!r} of {path.name} holds objects")
    if fh.tell() - start + math.prod(shape) * dtype.itemsize > info.file_size:
        raise ValueError(f"member {info.filename!r} of {path.name} is shorter than its array")
    return fh.tell(), shape, fortran, dtype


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
