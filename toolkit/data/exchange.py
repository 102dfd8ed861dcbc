"""Windows out of the toolkit: stable window ids, split fingerprints, and the exported window files.

A forecaster run elsewhere (another framework, another language) is scored
fairly only on the very windows the toolkit scores. This module writes the
observed part of a split's test windows (and, on request, the training and
validation windows with their futures) to a file, with a fingerprint that a
prediction file must carry back (see :mod:`toolkit.predictors.prediction_files`).
Futures of test windows are never written.

Window ids
    ``<source>:<agent>:<start_frame>``, e.g. ``biwi_eth_val:biwi_eth_val:238:10240``
    (``agent`` is itself ``<file>:<ped_id>``; the frame is written without a
    trailing ``.0``). An id names one window of one recording and does not
    depend on the order of the windows, the protocol or the lengths; together
    with the fingerprint it names the window of one split.

Fingerprint
    A short SHA-256 over the dataset names, protocol, ``obs_len``,
    ``pred_len``, stride, the seed (``random`` only: the other protocols do
    not depend on it), the window rule of ``loo`` (only when it is not the
    default ``sgan``, so the digests of before stay), the time step and the
    ids and observed positions of every test window, in order. The sidecar
    JSON lists these fields beside the digest.

Files
    ``npz``: ``window_id``, ``dataset``, ``obs (n, obs_len, 2)``, ``agent``,
    ``start_frame``, ``source``, ``dt``, ``fingerprint``; with training
    windows also ``train_*`` and ``val_*`` arrays of the same names plus
    ``train_future`` and ``val_future``.
    ``ndjson`` (Trajnet++ style): one ``{"scene": ...}`` line per window
    (``id`` its index, ``window_id``, ``p`` the agent, ``s`` its first frame,
    ``fps``, ``dataset``, ``part``), then one ``{"track": ...}`` line per
    observed step (``f`` the step index from 0, as windows keep only their
    first frame number; ``p``, ``x``, ``y``, ``scene_id``). Training and
    validation windows add their future steps (``f >= obs_len``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import atomic_write_bytes, atomic_write_text
from toolkit.choices import DEFAULT_WINDOW_RULE, EXPORT_FORMATS
from toolkit.data.protocols import Split
from toolkit.errors import ConfigError, DataError
from toolkit.windows import Windows

__all__ = [
    "EXPORT_FORMATS", "SplitFingerprint", "window_ids", "split_fingerprint", "export_windows", "sidecar_path",
    "is_sidecar", "check_sidecar", "WINDOW_ID_FORM",
]



def _frame_text(frame: float) -> str:
    return np.format_float_positional(float(frame), trim="-")


def window_ids(windows: Windows) -> np.ndarray:
    """The stable id of every window, ``<source>:<agent>:<start_frame>``.

    Parameters
    ----------
    windows : Windows
        ``n`` windows.

    Returns
    -------
    ndarray of str, shape (n,)
    """
    return np.asarray(
        [f"{s}:{a}:{_frame_text(f)}" for s, a, f in zip(windows.source, windows.agent, windows.start_frame)],
        dtype=str,
    )


@dataclass(frozen=True)
class SplitFingerprint:
    """What a set of exported test windows was cut from, and a digest of it.

    Attributes
    ----------
    datasets : list of str
    protocol : str
    obs_len, pred_len, stride : int
    seed : int or None
        The seed of the ``random`` split; ``None`` for the other protocols.
    dt : float
    n_windows : int
        Test windows over every dataset.
    windows : str
        The window rule of ``loo`` (:data:`toolkit.choices.WINDOW_RULES`).
    digest : str
        16 hex digits of SHA-256 over all of the above and the ids and
        observed positions of the test windows.
    """

    datasets: list[str]
    protocol: str
    obs_len: int
    pred_len: int
    stride: int
    seed: int | None
    dt: float
    n_windows: int
    digest: str
    windows: str = DEFAULT_WINDOW_RULE

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON-able values (``windows`` only when it is not the default rule)."""
        out = {
            "fingerprint": self.digest, "datasets": list(self.datasets), "protocol": self.protocol,
            "obs_len": self.obs_len, "pred_len": self.pred_len, "stride": self.stride, "seed": self.seed,
            "dt": self.dt, "n_windows": self.n_windows,
        }
        if self.windows != DEFAULT_WINDOW_RULE:
            out["windows"] = self.windows
        return out


def split_fingerprint(splits: list[Split], *, stride: int = 1, seed: int = 0) -> SplitFingerprint:
    """The fingerprint of the test windows of one or more splits (one per dataset, one protocol).

    Parameters
    ----------
    splits : list of Split
        In the order of the datasets.
    stride, seed : int
        As given to :func:`toolkit.data.protocols.make_split`.

    Raises
    ------
    ConfigError
        No split, or splits of different protocols or lengths.
    DataError
        Two test windows share an id.
    """
    if not splits:
        raise ConfigError("a fingerprint needs at least one split")
    protocols = {(s.protocol, s.windows) for s in splits}
    lengths = {(s.test.obs_len, s.test.pred_len, s.test.dt) for s in splits}
    if len(protocols) > 1 or len(lengths) > 1:
        raise ConfigError(f"splits of one fingerprint must share protocol, window rule and lengths, got "
                          f"{protocols} {lengths}")
    obs_len, pred_len, dt = lengths.pop()
    protocol, rule = protocols.pop()
    seed_used = int(seed) if protocol == "random" else None
    meta = {"datasets": [s.dataset for s in splits], "protocol": protocol, "obs_len": obs_len,
            "pred_len": pred_len, "stride": int(stride), "seed": seed_used, "dt": float(dt)}
    if rule != DEFAULT_WINDOW_RULE:  # the default rule keeps the digests of before
        meta["windows"] = rule
    h = hashlib.sha256(json.dumps(meta, sort_keys=True).encode())
    seen: dict[str, str] = {}
    for s in splits:
        ids = window_ids(s.test)
        for i in ids:
            if i in seen:
                raise DataError(f"window id {i} occurs twice in the test windows ({seen[i]}, {s.dataset})")
            seen[i] = s.dataset
        h.update("\n".join(ids).encode())
        h.update(np.ascontiguousarray(s.test.obs, dtype=np.float64).tobytes())
    return SplitFingerprint(
        datasets=meta["datasets"], protocol=protocol, obs_len=obs_len, pred_len=pred_len, stride=int(stride),
        seed=seed_used, dt=float(dt), n_windows=len(seen), digest=h.hexdigest()[:16], windows=rule,
    )


def sidecar_path(out: str | Path) -> Path:
    """The JSON sidecar of an exported window file: ``windows.npz`` -> ``windows.json``."""
    return Path(out).with_suffix(".json")


#: The ``window_id`` field of every sidecar the toolkit writes (how its ids are made); marks a sidecar as its own.
WINDOW_ID_FORM = "<source>:<agent>:<start_frame>"


def is_sidecar(path: str | Path) -> bool:
    """Whether ``path`` holds a sidecar the toolkit wrote (a JSON object with its fingerprint and id form)."""
    try:
        with open(path, "rb") as fh:
            doc = json.loads(fh.read(1 << 20))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("window_id") == WINDOW_ID_FORM and isinstance(doc.get("fingerprint"), str)


def check_sidecar(out: str | Path) -> Path:
    """The sidecar path of ``out``, unless writing it would replace the window file or a file the toolkit did not
    write (then ``ConfigError``, one line).

    ``notes.npz`` has the sidecar ``notes.json``: when a ``notes.json`` of
    one's own is there already, the export is refused rather than replacing it.
    """
    out, sidecar = Path(out), sidecar_path(out)
    if sidecar.resolve() == out.resolve():
        raise ConfigError(f"--out {out}: its sidecar would be {sidecar}, the window file itself; give the window "
                          "file another suffix (.npz, .ndjson)")
    if sidecar.is_dir() or (sidecar.exists() and not is_sidecar(sidecar)):
        raise ConfigError(f"--out {out}: its sidecar {sidecar} exists and is no sidecar of exported windows; "
                          "the export does not replace it: move it or choose another --out")
    return sidecar


def _part_arrays(prefix: str, windows: Windows, datasets: np.ndarray, with_future: bool) -> dict[str, np.ndarray]:
    out = {
        f"{prefix}window_id": window_ids(windows),
        f"{prefix}dataset": datasets.astype(str),
        f"{prefix}obs": windows.obs,
        f"{prefix}agent": windows.agent.astype(str),
        f"{prefix}start_frame": windows.start_frame.astype(np.float64),
        f"{prefix}source": windows.source.astype(str),
    }
    if with_future:
        out[f"{prefix}future"] = windows.future
    return out


def _parts(splits: list[Split], with_train: bool) -> list[tuple[str, Windows, np.ndarray]]:
    names = ["test"] + (["train", "val"] if with_train else [])
    out = []
    for part in names:
        chosen = [getattr(s, part) for s in splits]
        cat = Windows.concat(chosen, obs_len=splits[0].test.obs_len, pred_len=splits[0].test.pred_len,
                             dt=splits[0].test.dt)
        datasets = np.concatenate([np.full(len(w), s.dataset) for s, w in zip(splits, chosen)] or [np.zeros(0, str)])
        if part == "test":
            cat = cat.observed()
        out.append((part, cat, datasets))
    return out


def _ndjson_lines(part: str, windows: Windows, datasets: np.ndarray, first_id: int) -> list[str]:
    lines = []
    ids = window_ids(windows)
    steps = windows.obs if windows.future is None else np.concatenate([windows.obs, windows.future], axis=1)
    fps = 1.0 / windows.dt
    for i in range(len(windows)):
        scene_id = first_id + i
        agent = str(windows.agent[i])
        lines.append(json.dumps({"scene": {
            "id": scene_id, "window_id": str(ids[i]), "p": agent, "s": float(windows.start_frame[i]),
            "fps": fps, "dataset": str(datasets[i]), "part": part,
        }}))
        for t, (x, y) in enumerate(steps[i]):
            lines.append(json.dumps({"track": {"f": t, "p": agent, "x": float(x), "y": float(y),
                                               "scene_id": scene_id}}))
    return lines


def export_windows(
    splits: list[Split],
    out: str | Path,
    *,
    fmt: str = "npz",
    with_train: bool = False,
    stride: int = 1,
    seed: int = 0,
) -> tuple[Path, Path, SplitFingerprint]:
    """Write the observed test windows of splits (and, on request, training and validation windows) to a file.

    The futures of test windows are never written. Beside ``out`` goes the
    sidecar :func:`sidecar_path` with the fingerprint and the window counts;
    both files are written atomically.

    Parameters
    ----------
    splits : list of Split
        One per dataset, one protocol.
    out : str or Path
        The window file.
    fmt : {"npz", "ndjson"}
        See the module docstring.
    with_train : bool
        Also write the training and validation windows, with their futures.
    stride, seed : int
        As given to :func:`toolkit.data.protocols.make_split` (they enter the fingerprint).

    Returns
    -------
    out, sidecar : Path
    fingerprint : SplitFingerprint

    Raises
    ------
    ConfigError
        An unknown format, or a sidecar that would replace the window file or
        a file the toolkit did not write (:func:`check_sidecar`).
    """
    if fmt not in EXPORT_FORMATS:
        raise ConfigError(f"unknown window format {fmt!r}; known: {', '.join(EXPORT_FORMATS)}")
    sidecar = check_sidecar(out)
    fingerprint = split_fingerprint(splits, stride=stride, seed=seed)
    parts = _parts(splits, with_train)
    out = Path(out)
    if fmt == "npz":
        arrays: dict[str, np.ndarray] = {}
        for part, windows, datasets in parts:
            prefix = "" if part == "test" else f"{part}_"
            arrays.update(_part_arrays(prefix, windows, datasets, with_future=part != "test"))
        arrays["dt"] = np.float64(fingerprint.dt)
        arrays["fingerprint"] = np.asarray(fingerprint.digest)
        buf = BytesIO()
        np.savez_compressed(buf, **arrays)
        atomic_write_bytes(out, buf.getvalue())
    else:
        lines: list[str] = []
        first_id = 0
        for part, windows, datasets in parts:
            lines.extend(_ndjson_lines(part, windows, datasets, first_id))
            first_id += len(windows)
        atomic_write_text(out, "\n".join(lines) + "\n")
    meta = fingerprint.to_dict()
    meta.update({"format": fmt, "window_id": WINDOW_ID_FORM,
                 "counts": {part: len(w) for part, w, _ in parts}, "test_futures": "not exported"})
    sidecar = atomic_write_text(sidecar, json.dumps(meta, indent=2) + "\n")
    return out, sidecar, fingerprint
