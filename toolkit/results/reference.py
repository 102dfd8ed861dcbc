"""The reference bundle: every built-in predictor's leaderboard rows, kept so that a new model is placed among them.

A bundle is one ZIP file (members compressed with LZMA), shipped with the
package as ``toolkit/results/bundle/reference.zip`` and made by
``bench/reference.py``. It holds, per cell (protocol, dataset, predictor):

- the row as :func:`toolkit.results.aggregate.aggregate_jobs` made it
  (:class:`~toolkit.results.leaderboard.RowValues`: every metric with its
  interval and spread over seeds, the facts, the row summaries), the
  seeds' metric values, and its per-step rows;
- for every metric with per-window values, its
  :class:`~toolkit.results.bootstrap.PedestrianSums`: per pedestrian (in
  sorted order, the order the bootstrap gives them) the float64 sum of the
  metric's per-window values (curves: per level) and the int32 window count,
  and the float64 mean over all windows. From these the resampled means are
  the same matrix products on the same operands as from the per-window
  values, so the intervals of the means over datasets and the paired
  differences to a new model are exactly those a full run gives (the
  calibration summaries, which are not ratios of sums but a function of the
  mean coverage curve, keep the sums of the curve per level, so they too are
  exact).

The members: ``manifest.json`` (what the bundle is, below), ``cells.json``
(the rows, the seeds' values, the step rows and, per metric, where its sums
lie), ``labels/<protocol>/<dataset>.npy`` (the pedestrians),
``sizes/<n>.npy`` and ``sums/<n>.npy`` (per cell: window counts and the sums
of every metric side by side). The manifest records the format
(:data:`FORMAT`), the toolkit's version, the data fingerprint
(:func:`toolkit.runs.jobs.data_fingerprint`), the window settings
(``obs_len``, ``pred_len``, ``stride``, the window rule), per protocol the
datasets and each one's test-window fingerprint
(:func:`toolkit.data.exchange.split_fingerprint` of its split alone), the
recipe (``quick`` and the predictors' overrides), the seeds, the bootstrap
settings of the rows' intervals, the predictors held, the command that made
it and the SHA-256 of every other member. A bundle whose format, checksums or
ZIP structure is wrong is refused in one line (:class:`toolkit.errors.DataError`).

This module reads and writes bundles and compares them with a run's
settings (:func:`check_settings`); which windows a run would score is the
experiments' business (:mod:`toolkit.experiments.reference`).
"""

from __future__ import annotations

import hashlib
import io
import json
import lzma
import zipfile
import zlib
from dataclasses import astuple, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import atomic_write_bytes, to_jsonable
from toolkit._version import __version__
from toolkit.errors import ConfigError, DataError, DataMissingError
from toolkit.results.aggregate import SUMMED_KEYS, AggregateOptions, GroupValues, KeptRow, KeptRows
from toolkit.results.bootstrap import PedestrianSums
from toolkit.results.leaderboard import MetricSummary, RowValues

__all__ = [
    "FORMAT", "SHIPPED_BUNDLE", "REGENERATE", "ReferenceBundle", "write_bundle", "read_bundle", "shipped_bundle",
    "check_settings", "check_options", "cell_differences", "SOURCE_REFERENCE",
]

#: Version of the bundle's layout described above.
FORMAT = 1
#: The bundle shipped with the package.
SHIPPED_BUNDLE = Path(__file__).resolve().parent / "bundle" / "reference.zip"
#: The command that makes the shipped bundle (see bench/reference.py).
REGENERATE = "python bench/reference.py"
#: The ``source`` fact of the rows of a bundle.
SOURCE_REFERENCE = "reference"
_KIND = "traj-toolkit reference bundle"
_MANIFEST, _CELLS, _MEANS = "manifest.json", "cells.json", "means.json"
#: The window settings a run must share with the bundle.
SETTINGS = ("obs_len", "pred_len", "stride", "windows")


def _json_bytes(doc: Any) -> bytes:
    return json.dumps(to_jsonable(doc), sort_keys=True, allow_nan=True).encode("utf-8")


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def _load_npy(data: bytes) -> np.ndarray:
    # a copy: aligned, writeable memory of its own (the matrix products then take the same path as on any array)
    return np.array(np.load(io.BytesIO(data), allow_pickle=False), copy=True)


@dataclass
class ReferenceBundle:
    """A read bundle: its manifest and its cells.

    Attributes
    ----------
    path : Path
    manifest : dict
    cells : list of KeptRow
        In the order they were written (per protocol, dataset-major).
    means : list of (datasets, RowValues)
        The rows over the datasets of each protocol (``dataset="mean"``).
    """

    path: Path
    manifest: dict[str, Any]
    cells: list[KeptRow] = field(default_factory=list)
    means: list[tuple[list[str], RowValues]] = field(default_factory=list)

    @property
    def predictors(self) -> list[str]:
        """The predictors the bundle holds (on every protocol and dataset it holds)."""
        return list(self.manifest.get("predictors", []))

    def protocols(self) -> dict[str, dict[str, Any]]:
        return dict(self.manifest.get("protocols", {}))

    def options(self) -> AggregateOptions:
        """The bootstrap settings of its rows' intervals."""
        b = self.manifest["bootstrap"]
        return AggregateOptions(n_resamples=int(b["n_resamples"]), level=float(b["level"]), seed=int(b["seed"]))

    def rows_for(self, protocol: str, datasets: list[str], exclude: set[str] = frozenset(),
                 options: AggregateOptions | None = None) -> list[KeptRow]:
        """The kept rows of ``protocol`` on ``datasets`` (in that order, then the bundle's order of predictors),
        but those of ``exclude``; with ``options.n_resamples == 0``, without their intervals."""
        out = []
        for d in datasets:
            for c in self.cells:
                labels = c.row.labels
                if labels["protocol"] == protocol and labels["dataset"] == d and labels["predictor"] not in exclude:
                    out.append(_without_intervals(c) if options is not None and options.n_resamples == 0 else c)
        return out


    def means_for(self, protocol: str, options: AggregateOptions | None = None) -> list[tuple[list[str], RowValues]]:
        """The rows over the datasets of ``protocol`` (with ``options.n_resamples == 0``, without intervals)."""
        bare = options is not None and options.n_resamples == 0
        return [(d, _bare_row(r) if bare else r) for d, r in self.means if r.labels["protocol"] == protocol]


def _bare_row(row: RowValues) -> RowValues:
    return replace(row, metrics={k: replace(m, lo=None, hi=None) for k, m in row.metrics.items()})


def _without_intervals(cell: KeptRow) -> KeptRow:
    steps = [{k: (None if k.endswith(("_lo", "_hi")) else v) for k, v in r.items()} for r in cell.steps]
    return replace(cell, row=_bare_row(cell.row), steps=steps)


# ---------------------------------------------------------------- writing


def _cell_doc(cell: KeptRow, n: int) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """The JSON of one cell, its sums side by side ``(n_groups, k)`` and its window counts."""
    row = cell.row
    columns: dict[str, list] = {}
    blocks: list[np.ndarray] = []
    placed: dict[int, list] = {}
    means: dict[str, Any] = {}
    sizes = None
    start = 0
    for key in sorted(cell.values.values):
        ps = cell.values.values[key]
        if sizes is None:
            sizes = ps.sizes
        elif not np.array_equal(sizes, ps.sizes):
            raise ValueError(f"{row.labels}: metrics of one row over different windows")
        if id(ps) not in placed:
            flat = ps.sums.reshape(ps.sums.shape[0], -1)
            placed[id(ps)] = [start, start + flat.shape[1], list(ps.sums.shape[1:])]
            blocks.append(flat)
            start += flat.shape[1]
        columns[key] = placed[id(ps)]
        means[key] = ps.mean.tolist()
    n_groups = len(cell.values.agents)
    sums = np.concatenate(blocks, axis=1) if blocks else np.zeros((n_groups, 0))
    doc = {
        **_row_json(row),
        "per_seed": {str(s): v for s, v in cell.per_seed.items()}, "dt": cell.values.dt,
        "steps": cell.steps, "columns": columns, "means": means,
        "sums": f"sums/{n}.npy", "sizes": f"sizes/{n}.npy",
        "pedestrians": f"labels/{row.labels['protocol']}/{row.labels['dataset']}.npy",
    }
    return doc, sums.astype(np.float64), (np.zeros(n_groups, np.int32) if sizes is None else sizes.astype(np.int32))


def _row_json(row: RowValues) -> dict[str, Any]:
    return {"labels": row.labels, "metrics": {k: [m.value, m.lo, m.hi, m.seed_std] for k, m in row.metrics.items()},
            "seeds": list(row.seeds), "facts": row.facts, "summaries": row.summaries}


def _json_row(doc: dict[str, Any]) -> RowValues:
    row = RowValues(dict(doc["labels"]), {k: MetricSummary(*m) for k, m in doc["metrics"].items()},
                    seeds=list(doc["seeds"]), facts=dict(doc["facts"]), summaries=dict(doc["summaries"]))
    row.facts["source"] = SOURCE_REFERENCE
    return row


def write_bundle(path: str | Path, kept: KeptRows, manifest: dict[str, Any]) -> Path:
    """Write a bundle atomically: ``manifest`` (completed with the format, the predictors held and the members'
    checksums) and the cells.

    Parameters
    ----------
    path : str or Path
    kept : KeptRows
        From :func:`toolkit.results.aggregate.kept_rows`, every cell ``ok``.
    manifest : dict
        Everything but ``format``, ``kind``, ``predictors``, ``cells`` and
        ``members`` (see the module docstring).
    """
    members: dict[str, bytes] = {}
    docs = []
    cells = kept.cells
    for n, cell in enumerate(cells):
        doc, sums, sizes = _cell_doc(cell, n)
        docs.append(doc)
        members[doc["sums"]] = _npy_bytes(sums)
        members[doc["sizes"]] = _npy_bytes(sizes)
        labels = np.asarray(cell.values.agents)
        if labels.dtype.kind not in "US":
            labels = labels.astype(str)
        if doc["pedestrians"] in members and members[doc["pedestrians"]] != _npy_bytes(labels):
            raise ValueError(f"cells of {doc['pedestrians']} over different pedestrians")
        members[doc["pedestrians"]] = _npy_bytes(labels)
    members[_CELLS] = _json_bytes(docs)
    members[_MEANS] = _json_bytes([{"datasets": d, "row": _row_json(r)} for d, r in kept.means])
    predictors = list(dict.fromkeys(c.row.labels["predictor"] for c in cells))
    full = {
        **manifest, "format": FORMAT, "kind": _KIND, "predictors": predictors,
        "cells": [[c.row.labels["protocol"], c.row.labels["dataset"], c.row.labels["predictor"]] for c in cells],
        "members": {name: hashlib.sha256(data).hexdigest() for name, data in sorted(members.items())},
        "summed_metrics": SUMMED_KEYS,
    }
    full.setdefault("toolkit_version", __version__)
    full.setdefault("created_at", datetime.now(timezone.utc).isoformat(timespec="seconds"))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_LZMA) as zf:
        for name, data in [(_MANIFEST, _json_bytes(full)), *sorted(members.items())]:
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))  # the same bytes for the same bundle
            info.compress_type = zipfile.ZIP_LZMA
            zf.writestr(info, data)
    return atomic_write_bytes(path, buf.getvalue())


# ---------------------------------------------------------------- reading


def _damaged(path: Path, why: str) -> DataError:
    return DataError(f"{path}: {why}; the reference bundle is damaged: make it again with {REGENERATE}")


def shipped_bundle() -> ReferenceBundle:
    """The bundle shipped with the package (:data:`SHIPPED_BUNDLE`)."""
    return read_bundle(SHIPPED_BUNDLE)


def read_bundle(path: str | Path) -> ReferenceBundle:
    """Read and verify a bundle.

    Raises
    ------
    DataMissingError
        No file at ``path``.
    DataError
        Not a ZIP file (or truncated), no manifest, another format, a member
        missing, extra or not matching its SHA-256 (one line each).
    """
    path = Path(path)
    if not path.is_file():
        raise DataMissingError(f"no reference bundle at {path}: make it with {REGENERATE}")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if _MANIFEST not in names:
                raise _damaged(path, f"no {_MANIFEST}")
            manifest = json.loads(zf.read(_MANIFEST))
            if not isinstance(manifest, dict) or manifest.get("kind") != _KIND:
                raise _damaged(path, "its manifest is not that of a reference bundle")
            if manifest.get("format") != FORMAT:
                raise DataError(f"{path}: reference bundle format {manifest.get('format')!r}, this toolkit reads "
                                f"format {FORMAT}; make it again with {REGENERATE}")
            expected = manifest.get("members") or {}
            if set(expected) != names - {_MANIFEST}:
                odd = sorted(set(expected) ^ (names - {_MANIFEST}))
                raise _damaged(path, f"members missing or not in its manifest: {', '.join(odd[:3])}")
            data = {}
            for name in sorted(expected):
                blob = zf.read(name)
                if hashlib.sha256(blob).hexdigest() != expected[name]:
                    raise _damaged(path, f"member {name} does not match its SHA-256")
                data[name] = blob
    except (zipfile.BadZipFile, zipfile.LargeZipFile, lzma.LZMAError, zlib.error, EOFError, OSError,
            UnicodeDecodeError, json.JSONDecodeError) as exc:
        why = (str(exc).splitlines() or [""])[0]
        raise _damaged(path, f"not a readable ZIP bundle ({type(exc).__name__}: {why})") from None
    try:
        cells = _cells(data)
        means = [(list(m["datasets"]), _json_row(m["row"])) for m in json.loads(data[_MEANS])]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise _damaged(path, f"its cells cannot be read ({type(exc).__name__}: {exc})") from None
    return ReferenceBundle(path, manifest, cells, means)


def _cells(data: dict[str, bytes]) -> list[KeptRow]:
    arrays: dict[str, np.ndarray] = {}

    def array(name: str) -> np.ndarray:
        if name not in arrays:
            arrays[name] = _load_npy(data[name])
            arrays[name].setflags(write=False)
        return arrays[name]

    out = []
    for doc in json.loads(data[_CELLS]):
        labels = array(doc["pedestrians"])
        sizes, sums = array(doc["sizes"]), array(doc["sums"])
        shared: dict[tuple, PedestrianSums] = {}
        values: dict[str, PedestrianSums] = {}
        for key, (start, stop, tail) in doc["columns"].items():
            where = (start, stop)
            if where not in shared:
                block = np.array(sums[:, start:stop], copy=True).reshape((len(labels), *tail))
                block.setflags(write=False)
                mean = np.asarray(doc["means"][key], dtype=np.float64)
                shared[where] = PedestrianSums(labels, sizes, block, mean)
            values[key] = shared[where]
        row = _json_row(doc)
        per_seed = {int(s): v for s, v in doc["per_seed"].items()}
        out.append(KeptRow(row, GroupValues(labels, values, {}, dt=float(doc["dt"])), per_seed,
                           steps=[dict(r) for r in doc["steps"]]))
    return out


# ---------------------------------------------------------------- checks


def check_settings(bundle: ReferenceBundle, *, protocol: str, datasets: list[str], settings: dict[str, Any],
                   data_fingerprint: str, window_fingerprints: dict[str, str]) -> None:
    """Refuse, in one line, a run whose windows are not the bundle's; say what differs.

    Parameters
    ----------
    bundle : ReferenceBundle
    protocol : str
    datasets : list of str
    settings : dict
        The run's :data:`SETTINGS` (``obs_len``, ``pred_len``, ``stride``, ``windows``).
    data_fingerprint : str
        Of the run's data directory.
    window_fingerprints : dict
        Dataset to the fingerprint of its test windows under ``protocol``.

    Raises
    ------
    ConfigError
    """
    where = f"the reference bundle {bundle.path}"
    protocols = bundle.protocols()
    if protocol not in protocols:
        raise ConfigError(f"{where} holds no rows under --protocol {protocol} (only "
                          f"{', '.join(protocols) or 'none'}); make them with {REGENERATE}")
    held = protocols[protocol]["datasets"]
    lacking = [d for d in datasets if d not in held]
    if lacking:
        raise ConfigError(f"{where} holds no rows of {', '.join(lacking)} under {protocol} (only "
                          f"{', '.join(held)}); make them with {REGENERATE}")
    ours = bundle.manifest["settings"]
    differ = [f"--{k.replace('_', '-')} {settings[k]} (the bundle's: {ours[k]})" for k in SETTINGS
              if settings.get(k) != ours.get(k)]
    if differ:
        raise ConfigError(f"{where} was made with other window settings: {'; '.join(differ)}")
    if data_fingerprint != bundle.manifest["data_fingerprint"]:
        raise ConfigError(f"{where} was made on other data: this data's fingerprint is {data_fingerprint}, the "
                          f"bundle's {bundle.manifest['data_fingerprint']} (another copy or version of the scenes)")
    windows = protocols[protocol]["windows"]
    other = [d for d in datasets if window_fingerprints.get(d) != windows[d]["fingerprint"]]
    if other:
        d = other[0]
        raise ConfigError(f"{where}: the test windows of {d} under {protocol} are not the bundle's (fingerprint "
                          f"{window_fingerprints.get(d)}, the bundle's {windows[d]['fingerprint']})")


def check_options(bundle: ReferenceBundle, options: AggregateOptions) -> None:
    """Refuse bootstrap settings other than those of the bundle's intervals (none at all is fine)."""
    ours = bundle.options()
    if options.n_resamples == 0:
        return
    if (options.n_resamples, options.level, options.seed) != (ours.n_resamples, ours.level, ours.seed):
        raise ConfigError(f"the reference bundle's intervals are of {ours.n_resamples} resamples at level "
                          f"{ours.level} and seed {ours.seed}, not {options.n_resamples} at {options.level} and seed "
                          f"{options.seed}: use --bootstrap {ours.n_resamples} and --seed {ours.seed} (or "
                          "--bootstrap 0 for no intervals)")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def cell_differences(a: KeptRow, b: KeptRow) -> list[str]:
    """What differs between two kept rows of one cell, by name (empty: the same numbers).

    Compared: every metric's value, interval and spread over seeds, the row
    summaries, the seeds and their values, the number of windows, the step
    rows and every metric's pedestrian sums, counts and mean, bit for bit.
    Not compared: clocks, dates, versions and cache facts.
    """
    out = []
    for k in sorted(set(a.row.metrics) | set(b.row.metrics)):
        if not _same(astuple(a.row.metrics.get(k, MetricSummary())), astuple(b.row.metrics.get(k, MetricSummary()))):
            out.append(k)
    for k in sorted(set(a.row.summaries) | set(b.row.summaries)):
        if not _same(a.row.summaries.get(k), b.row.summaries.get(k)):
            out.append(k)
    if list(a.row.seeds) != list(b.row.seeds) or not _same(a.per_seed, b.per_seed):
        out.append("seeds")
    if a.row.facts.get("n_windows") != b.row.facts.get("n_windows"):
        out.append("n_windows")
    if not _same(a.steps, b.steps):
        out.append("steps")
    if not np.array_equal(a.values.agents, b.values.agents):
        out.append("pedestrians")
    for k in sorted(set(a.values.values) | set(b.values.values)):
        x, y = a.values.values.get(k), b.values.values.get(k)
        if x is None or y is None or not (x.same_pedestrians(y) and np.array_equal(x.sums, y.sums)
                                          and np.array_equal(x.mean, y.mean)):
            out.append(f"{k} (sums)")
    return list(dict.fromkeys(out))
