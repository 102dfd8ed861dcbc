"""The results store: one record per finished job, written the moment it finishes.

Layout of the store directory (``<out stem>.runs/store/`` of a leaderboard):

``<key>.npz``
    The record's arrays (per-window metric values, per-step curves,
    pedestrians, forecasts kept for figures), written first.
``<key>.json``
    Its JSON document (configuration, status, error, facts);
    written last, so its presence marks a complete record.

What each holds is :mod:`toolkit.results.result`. Both are written atomically (a
temporary file, then a rename), so a run killed at any moment leaves either a complete record or none. Nothing is
unpickled: arrays are read with ``allow_pickle=False`` and records are JSON.

Every record vouches for itself: its JSON holds the job key, the full
configuration, the SHA-256 of its ``.npz`` and the SHA-256 of the JSON
document itself (``record_sha256``), so that nothing a record serves (facts,
error, which array holds which metric) escapes the checksums.
:meth:`ResultStore.get` checks them all and the arrays' lengths and values
(:func:`toolkit.results.result.check_record`); a record that fails any check,
or cannot be read for any reason, is reported in one warning line naming
the file, moved aside to ``damaged/`` (never deleted) and counts as absent,
so the next run recomputes it. Query the store with any JSON tool, e.g.
``jq -r '[.spec.dataset, .spec.predictor, .facts.fit_seconds] | @csv' store/*.json``.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import atomic_write_bytes, atomic_write_text, read_npz_arrays
from toolkit.names import named_file
from toolkit.results.result import (
    JobResult,
    check_document,
    check_layout,
    check_record,
    from_document,
    record_json,
    spec_matches,
)

__all__ = ["ResultStore"]

log = logging.getLogger(__name__)


def _check_arrays(expected: Any, blob: memoryview) -> None:
    """Raise ``ValueError`` unless ``blob``'s SHA-256 is ``expected`` (the record's ``arrays_sha256``)."""
    if hashlib.sha256(blob).hexdigest() != expected:
        raise ValueError("the arrays file does not match the checksum in the JSON")


class ResultStore:
    """Job records under ``root`` (see the module docstring)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def _json(self, key: str) -> Path:
        return named_file(self.root, key, suffix=".json")

    def _npz(self, key: str) -> Path:
        return named_file(self.root, key, suffix=".npz")

    def has(self, key: str) -> bool:
        """Whether a complete record of ``key`` exists."""
        return self._json(key).is_file()

    def keys(self) -> list[str]:
        """Keys of every complete record."""
        if not self.root.is_dir():
            return []
        return sorted(p.stem for p in self.root.glob("*.json") if not p.name.startswith("."))

    def delete(self, key: str) -> None:
        """Remove the record of ``key`` (the JSON mark first)."""
        self._json(key).unlink(missing_ok=True)
        self._npz(key).unlink(missing_ok=True)

    @property
    def damaged_dir(self) -> Path:
        """Where records that failed their checks are moved (``damaged/`` in the store)."""
        return self.root / "damaged"

    def put(self, record: JobResult) -> None:
        """Write a record atomically: arrays first, the JSON (the completion mark) last.

        The JSON holds the SHA-256 of the arrays file and its own (``record_sha256``). An older record of the
        same key loses its mark before its arrays are replaced, so an
        interrupted overwrite never pairs old rows with new arrays.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        self._json(record.key).unlink(missing_ok=True)
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in record.arrays.items()})
        data = buf.getbuffer()  # the bytes written, not a copy
        atomic_write_bytes(self._npz(record.key), data)
        atomic_write_text(self._json(record.key), record_json(record, arrays_sha256=hashlib.sha256(data).hexdigest()))

    def spec(self, key: str) -> dict[str, Any] | None:
        """The configuration stored in the record of ``key`` (its JSON only, unchecked), or ``None`` when there is
        none or it cannot be read."""
        try:
            spec = json.loads(self._json(key).read_text(encoding="utf-8")).get("spec")
        except (OSError, ValueError, AttributeError):
            return None
        return spec if isinstance(spec, dict) else None

    def get(self, key: str, spec: dict[str, Any] | None = None) -> JobResult | None:
        """The record of ``key``, or ``None`` when absent or damaged (then it is recomputed).

        Parameters
        ----------
        key : str
        spec : dict, optional
            The configuration the record must have been computed for
            (:meth:`toolkit.runs.jobs.JobSpec.to_dict`).

        Returns
        -------
        JobResult or None
            ``None`` also for a record that fails a check (see the module
            docstring): it is reported in one warning line and moved aside.
        """
        path = self._json(key)
        if not path.is_file():
            return None
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(doc, dict):
                raise ValueError(f"the JSON holds {type(doc).__name__}, not a record")
            check_layout(doc)
            check_document(doc)
            if doc.get("key") != key:
                raise ValueError(f"the JSON is the record of {doc.get('key')!r}")
            if spec is not None and not spec_matches(doc.get("spec"), spec):
                raise ValueError("the JSON holds another job's configuration")
            arrays = read_npz_arrays(self._npz(key), None, check=partial(_check_arrays, doc.get("arrays_sha256")))
            record = from_document(doc, arrays)
            check_record(record)
        except Exception as exc:  # noqa: BLE001 - whatever the damage, the record is recomputed
            where = self._move_aside(key)
            detail = (str(exc).splitlines() or [""])[0][:200]
            log.warning("store: record %s is damaged (%s: %s); %s, it will be recomputed", path,
                        type(exc).__name__, detail, where)
            return None
        return record

    def _move_aside(self, key: str) -> str:
        """Move both files of a damaged record to ``damaged/`` (kept for inspection); what happened, for the log."""
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        moved = []
        try:
            self.damaged_dir.mkdir(parents=True, exist_ok=True)
            for path in (self._json(key), self._npz(key)):  # the JSON mark first
                if path.exists():
                    target = self.damaged_dir / f"{path.stem}.{stamp}-{os.getpid()}{path.suffix}"
                    os.replace(path, target)
                    moved.append(target.name)
        except OSError as exc:
            return f"could not be moved aside ({exc})"
        return f"moved aside to {self.damaged_dir}" if moved else "already gone"
