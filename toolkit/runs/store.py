"""The results store: one record per finished job, written the moment it finishes.

Layout of the store directory (``<out stem>.runs/store/`` of a leaderboard):

``<key>.npz``
    The record's arrays (per-window metric values, per-step curves,
    pedestrians, forecasts kept for figures), written first.
``<key>.json``
    Its JSON document (configuration, status, error, facts, leaderboard row);
    written last, so its presence marks a complete record.

What each holds is :mod:`toolkit.runs.records`. Both are written atomically
(a temporary file, then a rename), so a run killed at any moment leaves
either a complete record or none. Nothing is unpickled: arrays are read with
``allow_pickle=False`` and records are JSON. A record that cannot be read
(corrupt, or written in an older record layout) counts as absent, so the
next run recomputes it. Query the store with any JSON tool, e.g.
``jq -r '[.spec.dataset, .spec.predictor, .row.ade] | @csv' store/*.json``.
"""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import numpy as np

from toolkit._io import atomic_write_bytes, atomic_write_text
from toolkit.runs.records import JobRecord, check_layout, from_document, record_json

__all__ = ["JobRecord", "ResultStore"]

log = logging.getLogger(__name__)


class ResultStore:
    """Job records under ``root`` (see the module docstring)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def _json(self, key: str) -> Path:
        return self.root / f"{key}.json"

    def _npz(self, key: str) -> Path:
        return self.root / f"{key}.npz"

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

    def put(self, record: JobRecord) -> None:
        """Write a record atomically: arrays first, the JSON (the completion mark) last.

        An older record of the same key loses its mark before its arrays are
        replaced, so an interrupted overwrite never pairs old rows with new arrays.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        self._json(record.key).unlink(missing_ok=True)
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in record.arrays.items()})
        atomic_write_bytes(self._npz(record.key), buf.getvalue())
        atomic_write_text(self._json(record.key), record_json(record))

    def get(self, key: str, *, with_arrays: bool = True) -> JobRecord | None:
        """The record of ``key``, or ``None`` when absent or unreadable (then it is recomputed)."""
        try:
            doc = json.loads(self._json(key).read_text(encoding="utf-8"))
            check_layout(doc)
            arrays: dict[str, np.ndarray] = {}
            if with_arrays:
                with np.load(self._npz(key), allow_pickle=False) as npz:
                    arrays = {k: npz[k] for k in npz.files}
            return from_document(doc, arrays)
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
            log.warning("store: record %s is unreadable (%s); it will be recomputed", key, exc)
            return None
