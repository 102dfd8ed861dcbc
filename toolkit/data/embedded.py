"""A verified copy of a data directory packed in one compressed archive.

The ETH/UCY scenes ship inside the package as ``toolkit/data/eth_ucy.tar.xz``
(see :mod:`toolkit.data.scenes`). The archive is unpacked, not read in place,
because everything downstream (the scene loaders, the data fingerprint of the
job keys, ``data info``) works on files in a directory; unpacking happens once,
on first use, into its own folder of the user cache.

Unpacking is atomic and verified: members are written into a temporary
sibling folder, only members named in the checksum table are accepted (no
paths from the archive are trusted), every file must match its SHA-256, and
only then is the folder renamed into place. A damaged or truncated archive
therefore never leaves a partial copy behind, and raises one line.
"""

from __future__ import annotations

import hashlib
import io
import logging
import lzma
import os
import shutil
import tarfile
import tempfile
from collections.abc import Mapping
from pathlib import Path

from toolkit._io import atomic_write_bytes
from toolkit.errors import DataError

__all__ = ["build_archive", "unpack_archive", "archive_digest"]

log = logging.getLogger(__name__)


def archive_digest(archive: str | Path) -> str:
    """SHA-256 of an archive file (hex).

    Raises
    ------
    DataError
        The archive cannot be read; the message names it.
    """
    h = hashlib.sha256()
    try:
        with open(archive, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError as exc:
        raise DataError(f"{archive}: cannot read the data archive: {exc.strerror or exc}") from None
    return h.hexdigest()


def _tar_bytes(source: str | Path, checksums: Mapping[str, str]) -> bytes:
    """The uncompressed, reproducible tar stream of the files named by ``checksums`` (verified)."""
    source = Path(source)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for rel in sorted(checksums):
            path = source / rel
            try:
                data = path.read_bytes()
            except OSError as exc:
                raise DataError(f"{path}: cannot pack into the data archive: {exc.strerror or exc}") from None
            digest = hashlib.sha256(data).hexdigest()
            if digest != checksums[rel]:
                raise DataError(f"{path}: checksum mismatch (sha256 {digest[:16]}...), not packed")
            info = tarfile.TarInfo(rel)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def build_archive(source: str | Path, out: str | Path, checksums: Mapping[str, str]) -> Path:
    """Pack the files named by ``checksums`` from ``source`` into a reproducible ``.tar.xz``.

    Members are sorted, with zero modification times and owners, so the same
    files always give the same archive bytes. Each file is verified first.

    Parameters
    ----------
    source : str or Path
        A data directory holding every relative path of ``checksums``.
    out : str or Path
        The archive to write (atomically).
    checksums : mapping
        Relative path (``"all_data/biwi_eth.txt"``) to its SHA-256.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    DataError
        A file is missing or does not match its checksum; the message names it.
    """
    packed = lzma.compress(_tar_bytes(source, checksums), format=lzma.FORMAT_XZ, preset=9 | lzma.PRESET_EXTREME)
    return atomic_write_bytes(out, packed)


def _read_members(archive: Path, checksums: Mapping[str, str]) -> dict[str, bytes]:
    """Every member named in ``checksums``, read from the archive and verified."""
    found: dict[str, bytes] = {}
    try:
        with tarfile.open(archive, mode="r:xz") as tar:
            for member in tar:
                if member.name not in checksums:
                    continue  # never trust other paths (no extraction outside the table)
                if not member.isfile():
                    raise DataError(f"{archive}: member {member.name} is not a regular file")
                fh = tar.extractfile(member)
                found[member.name] = fh.read() if fh is not None else b""
    except (tarfile.TarError, lzma.LZMAError, EOFError, OSError) as exc:
        reason = str(exc) or type(exc).__name__
        raise DataError(
            f"{archive}: the data archive is damaged ({reason}); reinstall the package, "
            f"or pass --data-dir DIR / set TRAJ_DATA_DIR=DIR"
        ) from None
    missing = sorted(set(checksums) - set(found))
    if missing:
        raise DataError(
            f"{archive}: the data archive lacks {len(missing)} file(s), first {missing[0]}; reinstall the package"
        )
    for rel, data in found.items():
        digest = hashlib.sha256(data).hexdigest()
        if digest != checksums[rel]:
            raise DataError(
                f"{archive}: member {rel} has sha256 {digest[:16]}..., expected {checksums[rel][:16]}...; "
                f"reinstall the package"
            )
    return found


def unpack_archive(archive: str | Path, target: str | Path, checksums: Mapping[str, str]) -> Path:
    """Unpack a verified archive into ``target`` once, atomically.

    When ``target`` already exists it is returned as is (it can only have
    been put there whole, by the rename below). Otherwise every member named
    in ``checksums`` is read, verified, written into a temporary sibling
    folder, and the folder is renamed to ``target``; when another process
    won the race, its copy is kept and this one discarded.

    Parameters
    ----------
    archive : str or Path
        A ``.tar.xz`` file made by :func:`build_archive`.
    target : str or Path
        The folder to create.
    checksums : mapping
        Relative path to SHA-256 of every file the archive must hold.

    Returns
    -------
    Path
        ``target``.

    Raises
    ------
    DataError
        The archive is damaged, truncated, lacks a file or holds a wrong one,
        or ``target`` cannot be written; one line naming the culprit.
    """
    archive, target = Path(archive), Path(target)
    if target.is_dir():
        return target
    members = _read_members(archive, checksums)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    except OSError as exc:
        raise DataError(
            f"{target.parent}: cannot unpack the embedded data here ({exc.strerror or exc}); "
            f"pass --data-dir DIR or set TRAJ_DATA_DIR=DIR"
        ) from None
    try:
        for rel, data in members.items():
            atomic_write_bytes(tmp / rel, data)
        os.chmod(tmp, 0o755)
        try:
            os.rename(tmp, target)
        except OSError:
            if not target.is_dir():
                raise
            log.info("%s was unpacked meanwhile by another process; keeping that copy", target)
    except OSError as exc:
        raise DataError(f"{target}: cannot unpack the embedded data ({exc.strerror or exc})") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    log.info("unpacked %s into %s", archive, target)
    return target
