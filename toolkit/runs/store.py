"""The results store: one record per finished job, written the moment it finishes.

Layout under ``<output directory>/store/``:

``<key>.npz``
    Per-window arrays of the job (metric values ``(n,)``, per-step curves
    ``(n, horizon)``, pedestrian ids), written first.
``<key>.json``
    The job's configuration, status, error and leaderboard row; written last,
    so its presence marks a complete record.

Both are written atomically (a temporary file, then a rename), so a run
killed at any moment leaves either a complete record or none. Nothing is
unpickled: arrays are read with ``allow_pickle=False`` and records are JSON.
Query the store with any JSON tool, e.g.
``jq -r '[.spec.dataset, .spec.predictor, .row.ade] | @csv' store/*.json``.
"""

from __future__ import annotations

import io
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import atomic_write_bytes, atomic_write_text

__all__ = ["JobRecord", "ResultStore"]

log = logging.getLogger(__name__)


@dataclass
class JobRecord:
    """A finished job (succeeded or failed).

    Attributes
    ----------
    key : str
    spec : dict
        The job's configuration.
    status : str
        ``"ok"`` or ``"failed"``.
    error : str
    row : dict
        The leaderboard row of the job (metrics averaged over windows).
    arrays : dict
        Per-window arrays (loaded lazily from the ``.npz``).
    """

    key: str
    spec: dict[str, Any]
    status: str
    error: str = ""
    row: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    seconds: float = float("nan")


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
        doc = {
            "key": record.key,
            "spec": record.spec,
            "status": record.status,
            "error": record.error,
            "seconds": record.seconds,
            "row": record.row,
        }
        atomic_write_text(self._json(record.key), json.dumps(doc, sort_keys=True, default=_default))

    def get(self, key: str, *, with_arrays: bool = True) -> JobRecord | None:
        """The record of ``key``, or ``None`` when absent or unreadable (then it is recomputed)."""
        try:
            doc = json.loads(self._json(key).read_text(encoding="utf-8"))
            arrays: dict[str, np.ndarray] = {}
            if with_arrays:
                with np.load(self._npz(key), allow_pickle=False) as npz:
                    arrays = {k: npz[k] for k in npz.files}
        except FileNotFoundError:
            return None
        except (OSError, ValueError, json.JSONDecodeError) as exc:
            log.warning("store: record %s is unreadable (%s); it will be recomputed", key, exc)
            return None
        return JobRecord(
            key=doc["key"], spec=doc["spec"], status=doc["status"], error=doc.get("error", ""),
            row=doc.get("row", {}), arrays=arrays, seconds=doc.get("seconds", float("nan")),
        )


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
