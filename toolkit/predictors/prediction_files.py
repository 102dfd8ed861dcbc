"""Forecasts computed elsewhere: reading, checking and replaying prediction files.

A prediction file holds one forecast per exported test window (see
:mod:`toolkit.data.exchange`) and the fingerprint of the export. It is scored
by :class:`PredictionFile`, a predictor whose ``fit`` does nothing and whose
``predict`` looks its windows up in the file, so that the runner, the store,
aggregation and the leaderboard treat it like any other predictor. Its
parameters are the file's path and SHA-256, so a job key changes when the
file does.

Formats
    ``npz``: ``window_id (n,)``, ``mean (n, H, 2)``, optional
    ``cov (n, H, 2, 2)``, optional ``samples (n, S, H, 2)``, optional
    ``joint_cov (n, 2H, 2H)`` (the whole path, step-major ``[x_1, y_1, x_2,
    y_2, ...]``; its diagonal blocks are ``cov`` when that is not given), and
    ``fingerprint`` (the string of the export's sidecar, also in the exported
    NPZ). Windows may come in any order.
    ``ndjson``: a first line ``{"fingerprint": "..."}``, then one line per
    window ``{"window_id": ..., "mean": [[x, y], ...]}`` with optional
    ``"cov"`` (``H`` 2x2 lists), ``"samples"`` (``S`` paths of ``H``
    points) and ``"joint_cov"`` (``2H`` rows of ``2H``). Or, Trajnet++ style, the ``fingerprint`` line, the ``scene``
    lines of the exported windows (``id``, ``window_id``) and one ``track``
    line per predicted step (``scene_id``, ``f``, ``x``, ``y``, optional
    ``prediction_number``): one prediction per window is its mean path;
    several (the same frames each) are samples, their mean the mean path.

Checks (each a one-line :class:`~toolkit.errors.ConfigError` naming the file
and, where there is one, the window): the fingerprint, missing and extra
windows, repeated ids, shapes, finite values, symmetric PSD covariances
(per step and joint) and joint blocks that agree with ``cov``.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import read_npy_header
from toolkit.data.exchange import window_ids
from toolkit.errors import ConfigError
from toolkit.forecast import BLOCK_AGREEMENT_TOL, MIN_SAMPLES, Forecast
from toolkit.gaussian import PSD_TOLERANCE, joint_step_blocks, psd_defect
from toolkit.names import check_name
from toolkit.predictors.base import BasePredictor
from toolkit.windows import Windows

__all__ = [
    "PredictionTable", "PredictionFile", "read_predictions", "file_sha256", "parse_prediction_options",
    "prediction_file_predictor",
]



def file_sha256(path: str | Path) -> str:
    """16 hex digits of the SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def parse_prediction_options(items: list[str] | None) -> dict[str, str]:
    """``["mine=preds.npz", ...]`` to ``{"mine": "/abs/preds.npz"}`` (``ConfigError`` for a bad item or a
    repeated name)."""
    out: dict[str, str] = {}
    for item in items or []:
        name, sep, path = item.partition("=")
        name, path = name.strip(), path.strip()
        if not sep or not name or not path:
            raise ConfigError(f"--predictions takes NAME=FILE, got {item!r}")
        check_name("--predictions name", name)
        if name in out:
            raise ConfigError(f"--predictions names {name!r} twice")
        out[name] = str(Path(path).resolve())
    return out


@dataclass(frozen=True)
class PredictionTable:
    """The checked contents of one prediction file.

    Attributes
    ----------
    path : Path
    fingerprint : str
    ids : ndarray of str, shape (n,)
    mean : ndarray, shape (n, H, 2)
    cov : ndarray, shape (n, H, 2, 2), or None
    samples : ndarray, shape (n, S, H, 2), or None
    joint_cov : ndarray, shape (n, 2H, 2H), or None
        Step-major (``[x_1, y_1, x_2, y_2, ...]``), as :class:`~toolkit.forecast.Forecast` takes it.
    """

    path: Path
    fingerprint: str
    ids: np.ndarray
    mean: np.ndarray
    cov: np.ndarray | None
    samples: np.ndarray | None
    joint_cov: np.ndarray | None = None

    def check_windows(self, ids: np.ndarray, fingerprint: str | None = None) -> None:
        """Raise ``ConfigError`` unless the file holds exactly the windows ``ids`` (and, if given, the fingerprint).

        Parameters
        ----------
        ids : ndarray of str, shape (n,)
        fingerprint : str, optional
        """
        if fingerprint is not None and self.fingerprint != fingerprint:
            raise ConfigError(
                f"{self.path}: fingerprint {self.fingerprint!r} is not that of the split scored ({fingerprint!r}): "
                "export the windows again with the same datasets, protocol, window rule, lengths and seed")
        wanted, index = set(ids.tolist()), self._index
        missing = [i for i in ids.tolist() if i not in index]
        if missing:
            raise ConfigError(f"{self.path}: {len(missing)} test window(s) missing, first {missing[0]}")
        extra = [i for i in self.ids.tolist() if i not in wanted]
        if extra:
            raise ConfigError(f"{self.path}: {len(extra)} window(s) not in the split, first {extra[0]}")

    @property
    def _index(self) -> dict[str, int]:
        return {k: i for i, k in enumerate(self.ids.tolist())}

    def forecast_for(self, ids: np.ndarray) -> Forecast:
        """The forecasts of the windows ``ids``, in their order (``ConfigError`` naming a missing window).

        Parameters
        ----------
        ids : ndarray of str, shape (n,)
        """
        index = self._index
        rows = []
        for i in ids.tolist():
            if i not in index:
                raise ConfigError(f"{self.path}: no forecast for window {i}")
            rows.append(index[i])
        order = np.asarray(rows, dtype=int)
        return Forecast(
            mean=self.mean[order],
            cov=None if self.cov is None else self.cov[order],
            samples=None if self.samples is None else self.samples[order],
            joint_cov=None if self.joint_cov is None else self.joint_cov[order],
        )


#: The arrays a prediction NPZ may hold; any other member is refused (it would be read for nothing).
NPZ_KEYS = ("window_id", "mean", "cov", "samples", "joint_cov", "fingerprint")
#: Bounds on what an NPZ declares, checked from its ``.npy`` headers before anything is decompressed:
#: characters of a window id, future steps (when the horizon is not given), samples per window, and
#: windows (when their number is not given).
MAX_ID_CHARS = 256
MAX_HORIZON = 1000
MAX_FILE_SAMPLES = 10_000
MAX_FILE_WINDOWS = 10_000_000


def _npy_header(fh: Any) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from the header of a ``.npy`` stream (the data is not read)."""
    shape, _, dtype = read_npy_header(fh)
    return shape, dtype


def _npz_headers(path: Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Each member's declared shape and dtype; ``ConfigError`` for an unknown, repeated or unreadable member."""
    headers: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                if key not in NPZ_KEYS:
                    raise ConfigError(f"{path}: unknown array {key!r} in a prediction NPZ (known: "
                                      f"{', '.join(NPZ_KEYS)})")
                if key in headers:
                    raise ConfigError(f"{path}: array {key!r} occurs twice")
                with zf.open(info) as fh:
                    headers[key] = _npy_header(fh)
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line
        raise ConfigError(f"{path}: not a readable NPZ file ({type(exc).__name__}: {exc})") from None
    return headers


def _check_npz_headers(path: Path, headers: dict, horizon: int | None, n_windows: int | None) -> None:
    """Refuse declared shapes and dtypes that do not fit the format, before any array is decompressed."""
    for key in ("window_id", "mean"):
        if key not in headers:
            raise ConfigError(f"{path}: no {key!r}")
    id_shape, id_dtype = headers["window_id"]
    if len(id_shape) != 1 or id_dtype.kind not in "USiu":
        raise ConfigError(f"{path}: 'window_id' must be strings or integers of shape (n,), got {id_dtype} "
                          f"{id_shape}")
    chars = id_dtype.itemsize // (4 if id_dtype.kind == "U" else 1)
    if id_dtype.kind in "US" and chars > MAX_ID_CHARS:
        raise ConfigError(f"{path}: 'window_id' declares ids of {chars} characters (at most {MAX_ID_CHARS})")
    n = id_shape[0]
    if n_windows is not None and n > 2 * n_windows + 1000:  # a few extra ones are read, to name them
        raise ConfigError(f"{path}: 'window_id' declares {n} windows, the split has {n_windows}")
    if n > MAX_FILE_WINDOWS:
        raise ConfigError(f"{path}: 'window_id' declares {n} windows (at most {MAX_FILE_WINDOWS})")
    mean_shape = headers["mean"][0]
    h: Any = horizon
    if h is None:
        h = mean_shape[1] if len(mean_shape) == 3 and 0 < mean_shape[1] <= MAX_HORIZON else f"H <= {MAX_HORIZON}"
    s: Any = f"S <= {MAX_FILE_SAMPLES}"
    if "samples" in headers and len(headers["samples"][0]) == 4 and headers["samples"][0][1] <= MAX_FILE_SAMPLES:
        s = headers["samples"][0][1]
    h2 = 2 * h if isinstance(h, int) else "2H"
    expected = {"mean": (n, h, 2), "cov": (n, h, 2, 2), "samples": (n, s, h, 2), "joint_cov": (n, h2, h2)}
    for key, want in expected.items():
        if key not in headers:
            continue
        shape, dtype = headers[key]
        if shape != want:
            shown = "(" + ", ".join(str(w) for w in want) + ")"
            raise ConfigError(f"{path}: {key!r} has shape {shape}, expected {shown}")
        if dtype.kind not in "fiu":
            raise ConfigError(f"{path}: {key!r} is not numeric (dtype {dtype})")
    if "fingerprint" in headers:
        shape, dtype = headers["fingerprint"]
        if shape != () or dtype.kind not in "US" or dtype.itemsize > 4 * MAX_ID_CHARS:
            raise ConfigError(f"{path}: 'fingerprint' must be one string, got {dtype} {shape}")


def _load_npz(path: Path, horizon: int | None = None, n_windows: int | None = None) -> dict[str, Any]:
    """The arrays of a prediction NPZ, each loaded only after its declared shape and dtype passed."""
    _check_npz_headers(path, _npz_headers(path), horizon, n_windows)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line
        raise ConfigError(f"{path}: not a readable NPZ file ({type(exc).__name__}: {exc})") from None


def _is_id(value: Any) -> bool:
    """Whether a JSON value may name a window or a scene: a string or an integer (never a float or a bool)."""
    return isinstance(value, str) or (isinstance(value, int) and not isinstance(value, bool))


def _json_number(path: Path, number: int, owner: dict, key: str, what: str) -> float:
    """``owner[key]`` as a finite float; ``ConfigError`` naming the file, line and field otherwise."""
    value = owner[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}:{number}: {what} {key!r} must be a number, got {json.dumps(value)[:40]}")
    value = float(value)
    if not np.isfinite(value):
        raise ConfigError(f"{path}:{number}: {what} {key!r} is not finite")
    return value


def _trajnet_tracks(path: Path, docs: list[tuple[int, dict]], fingerprint: str | None) -> dict[str, Any]:
    """Trajnet++-style predictions: ``scene`` lines naming windows, ``track`` lines of their future steps.

    A repeated ``(scene, prediction_number, frame)`` is an error naming both lines.
    """
    scenes: dict[Any, str] = {}
    points: dict[str, dict[int, dict[float, tuple[float, float]]]] = {}
    seen: dict[tuple[str, int, float], int] = {}
    for number, doc in docs:
        if "scene" in doc:
            scene = doc["scene"]
            if not isinstance(scene, dict) or "id" not in scene or "window_id" not in scene:
                raise ConfigError(f"{path}:{number}: a scene line needs an object with 'id' and 'window_id'")
            for key in ("id", "window_id"):
                if not _is_id(scene[key]):
                    raise ConfigError(f"{path}:{number}: scene {key!r} must be a string or an integer, "
                                      f"got {json.dumps(scene[key])[:40]}")
            scenes[scene["id"]] = str(scene["window_id"])
            points.setdefault(str(scene["window_id"]), {})
    for number, doc in docs:
        if "track" not in doc:
            continue
        track = doc["track"]
        if not isinstance(track, dict):
            raise ConfigError(f"{path}:{number}: 'track' must be an object, got {json.dumps(track)[:40]}")
        missing = [k for k in ("scene_id", "f", "x", "y") if k not in track]
        if missing:
            raise ConfigError(f"{path}:{number}: a track line needs 'scene_id' of a scene line, 'f', 'x', 'y' "
                              f"(missing {missing[0]!r})")
        scene_id = track["scene_id"]
        if not _is_id(scene_id) or scene_id not in scenes:
            raise ConfigError(f"{path}:{number}: track 'scene_id' {json.dumps(scene_id)[:40]} is not the id of "
                              "a scene line")
        k = track.get("prediction_number", 0)
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ConfigError(f"{path}:{number}: track 'prediction_number' must be an integer >= 0, "
                              f"got {json.dumps(k)[:40]}")
        frame, x, y = (_json_number(path, number, track, key, "track") for key in ("f", "x", "y"))
        window = scenes[scene_id]
        first = seen.setdefault((window, k, frame), number)
        if first != number:
            raise ConfigError(f"{path}:{number}: repeats the track of scene {scene_id!r}, prediction {k}, "
                              f"frame {frame:g} (first at line {first})")
        points[window].setdefault(k, {})[frame] = (x, y)
    ids = list(points)
    if not ids:
        raise ConfigError(f"{path}: no forecast")
    paths = []
    for window in ids:
        per_k = points[window]
        if not per_k:
            raise ConfigError(f"{path}: window {window} has no track lines")
        steps = [sorted(per_k[k]) for k in sorted(per_k)]
        if any(st != steps[0] for st in steps):
            raise ConfigError(f"{path}: window {window} has predictions of different frames")
        paths.append([[per_k[k][f] for f in steps[0]] for k in sorted(per_k)])
    counts = {len(p) for p in paths}
    lengths = {len(p[0]) for p in paths}
    if len(counts) > 1 or len(lengths) > 1:
        raise ConfigError(f"{path}: windows have different numbers of predictions {sorted(counts)} or of steps "
                          f"{sorted(lengths)}")
    array = np.asarray(paths, dtype=np.float64)  # (n, K, H, 2)
    out: dict[str, Any] = {"window_id": np.asarray(ids, dtype=str), "mean": array.mean(axis=1)}
    if array.shape[1] > 1:
        out["samples"] = array
    if fingerprint is not None:
        out["fingerprint"] = np.asarray(fingerprint)
    return out


def _json_array(path: Path, number: int, doc: dict, key: str, *, strict: bool = False) -> np.ndarray | None:
    """``doc[key]`` as a float array (``None`` when absent); ``ConfigError`` naming the line and the first value that
    is not a number (a string, ``true``, ``null``), or where the nesting is ragged. ``strict``: the line may hold
    ``true`` or ``false``, which numpy would read as 1 and 0, so every value is looked at."""
    value = doc.get(key)
    if value is None:
        return None
    if not strict:
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):  # ragged (numpy refuses inhomogeneous nesting)
            array = None
        if array is not None and array.dtype.kind in "fi" and array.ndim > 0:
            return array.astype(np.float64)
    problem = _not_numbers(value)
    if problem:
        raise ConfigError(f"{path}:{number}: {key!r} {problem}")
    return np.asarray(value, dtype=np.float64)


def _not_numbers(value: Any) -> str:
    """Why ``value`` is not a nested list of numbers of one (rectangular) shape; ``""`` when it is."""
    def at(index: tuple[int, ...]) -> str:
        return "".join(f"[{i}]" for i in index)

    if not isinstance(value, list):
        return f"is {json.dumps(value)[:40]}, not a nested list of numbers"
    level: list[tuple[tuple[int, ...], Any]] = [((), value)]
    while level:
        lists = [(i, v) for i, v in level if isinstance(v, list)]
        if not lists:  # the numbers
            for i, v in level:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    return f"holds {json.dumps(v)[:40]} at {at(i)}, not a number"
            return ""
        if len(lists) != len(level):
            i, v = next((i, v) for i, v in level if not isinstance(v, list))
            return f"is ragged: {at(i)} is {json.dumps(v)[:40]} where {at(lists[0][0])} is a list"
        (first, items) = lists[0]
        for i, v in lists:
            if len(v) != len(items):
                return f"is ragged: {at(i)} has {len(v)} item(s) where {at(first)} has {len(items)}"
        level = [((*i, k), x) for i, v in lists for k, x in enumerate(v)]
    return ""


def _load_ndjson(path: Path) -> dict[str, Any]:
    fingerprint, ids, mean, cov, samples, joint = None, [], [], [], [], []
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}); a prediction file is .npz or ndjson") from None
    docs = []
    with_booleans: set[int] = set()  # lines whose arrays are looked at value by value (_json_array)
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if "true" in line or "false" in line:
            with_booleans.add(number)
        try:
            doc = json.loads(line)
        except (json.JSONDecodeError, RecursionError) as exc:
            raise ConfigError(f"{path}:{number}: not JSON ({getattr(exc, 'msg', 'nested too deeply')})") from None
        if not isinstance(doc, dict):
            raise ConfigError(f"{path}:{number}: expected a JSON object, got {json.dumps(doc)[:40]}")
        docs.append((number, doc))
    for number, doc in docs:
        if "fingerprint" in doc and "window_id" not in doc:
            if not isinstance(doc["fingerprint"], str):
                raise ConfigError(f"{path}:{number}: 'fingerprint' must be a string")
            fingerprint = doc["fingerprint"]
    if any("scene" in doc or "track" in doc for _, doc in docs):
        return _trajnet_tracks(path, docs, fingerprint)
    for number, doc in docs:
        if "fingerprint" in doc and "window_id" not in doc:
            continue
        if "window_id" not in doc or "mean" not in doc:
            raise ConfigError(f"{path}:{number}: a forecast line needs 'window_id' and 'mean'")
        if not _is_id(doc["window_id"]):
            raise ConfigError(f"{path}:{number}: 'window_id' must be a string or an integer, "
                              f"got {json.dumps(doc['window_id'])[:40]}")
        ids.append(str(doc["window_id"]))
        strict = number in with_booleans
        mean.append(_json_array(path, number, doc, "mean", strict=strict))
        cov.append(_json_array(path, number, doc, "cov", strict=strict))
        samples.append(_json_array(path, number, doc, "samples", strict=strict))
        joint.append(_json_array(path, number, doc, "joint_cov", strict=strict))
    out: dict[str, Any] = {"window_id": np.asarray(ids, dtype=str)}
    if fingerprint is not None:
        out["fingerprint"] = np.asarray(fingerprint)
    for key, values in (("mean", mean), ("cov", cov), ("samples", samples), ("joint_cov", joint)):
        given = [v is not None for v in values]
        if any(given) and not all(given):
            first = ids[given.index(False)]
            raise ConfigError(f"{path}: window {first} has no {key!r} while others have one")
        if values and all(given):
            shapes = {v.shape for v in values}
            if len(shapes) > 1:
                first = next(i for i, v in zip(ids, values) if v.shape != values[0].shape)
                raise ConfigError(f"{path}: {key!r} has shape {values[0].shape[:4]} in window {ids[0]} but "
                                  f"{next(v.shape for v in values if v.shape != values[0].shape)[:4]} in window "
                                  f"{first}")
            out[key] = np.stack(values)
    return out


def _is_zip(path: Path) -> bool:
    """Whether a prediction file is an NPZ: a ``.npz`` suffix in any case, or a zip archive's first bytes."""
    if path.suffix.lower() == ".npz":
        return True
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"PK\x03\x04"
    except OSError:
        return False


def _check_shape(path: Path, key: str, value: np.ndarray, expected: tuple, ids: np.ndarray) -> np.ndarray:
    value = np.asarray(value)
    ok = value.ndim == len(expected) and all(e is None or e == s for e, s in zip(expected, value.shape))
    if not ok:
        shown = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ConfigError(f"{path}: {key!r} has shape {value.shape}, expected {shown}")
    if value.dtype.kind not in "fiu":
        raise ConfigError(f"{path}: {key!r} is not numeric (dtype {value.dtype})")
    value = value.astype(np.float64)
    finite = np.isfinite(value).reshape(value.shape[0], -1).all(axis=1)
    if not finite.all():
        raise ConfigError(f"{path}: {key!r} has non-finite values in window {ids[np.argmin(finite)]}")
    return value


def read_predictions(path: str | Path, *, horizon: int | None = None, n_windows: int | None = None) -> PredictionTable:
    """Read and check a prediction file (``.npz`` in any case, or any zip archive; else ndjson).

    An NPZ's arrays are checked from their ``.npy`` headers (names among
    :data:`NPZ_KEYS`, shapes, dtypes, the bounds ``MAX_*``) before any is
    decompressed, so that a small file cannot make the reader allocate much.

    Parameters
    ----------
    path : str or Path
    horizon : int, optional
        Expected number of future steps ``H``.
    n_windows : int, optional
        Windows of the split scored: the file may declare at most ``2 n_windows + 1000`` (a few
        extra ones are read, so that the error can name them).

    Returns
    -------
    PredictionTable

    Raises
    ------
    ConfigError
        A missing or unreadable file, no fingerprint, repeated ids, a wrong
        shape, non-finite values, a covariance that is not symmetric PSD (the
        message names the window).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"prediction file {path} does not exist")
    data = _load_npz(path, horizon, n_windows) if _is_zip(path) else _load_ndjson(path)
    for key in ("window_id", "mean"):
        if key not in data:
            raise ConfigError(f"{path}: no {key!r}")
    if "fingerprint" not in data:
        raise ConfigError(f"{path}: no 'fingerprint' (copy it from the exported windows or their .json sidecar)")
    ids = np.asarray(data["window_id"])
    if ids.dtype.kind not in "USiu":
        raise ConfigError(f"{path}: 'window_id' must be strings or integers, got dtype {ids.dtype}")
    ids = ids.astype(str)
    if ids.ndim != 1:
        raise ConfigError(f"{path}: 'window_id' has shape {ids.shape}, expected (n,)")
    unique, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        raise ConfigError(f"{path}: window {unique[np.argmax(counts > 1)]} occurs {counts.max()} times")
    n = ids.size
    mean = _check_shape(path, "mean", data["mean"], (n, horizon, 2), ids)
    h = mean.shape[1]
    cov = _check_shape(path, "cov", data["cov"], (n, h, 2, 2), ids) if "cov" in data else None
    samples = _check_shape(path, "samples", data["samples"], (n, None, h, 2), ids) if "samples" in data else None
    if samples is not None and samples.shape[1] < MIN_SAMPLES:
        raise ConfigError(f"{path}: 'samples' holds {samples.shape[1]} sample(s) per window, fewer than the "
                          f"{MIN_SAMPLES} a sample forecast needs (a full-rank 2-D covariance needs 3 points)")
    if cov is not None:
        defect = psd_defect(cov, PSD_TOLERANCE)
        if defect is not None:
            (w, step), what, detail = defect
            raise ConfigError(f"{path}: 'cov' is {what} in window {ids[w]} (step {step}; {detail})")
    joint = None
    if "joint_cov" in data:
        joint = _check_shape(path, "joint_cov", data["joint_cov"], (n, 2 * h, 2 * h), ids)
        _check_joint(path, joint, cov, ids)
    return PredictionTable(path=path, fingerprint=str(np.asarray(data["fingerprint"])), ids=ids, mean=mean,
                           cov=cov, samples=samples, joint_cov=joint)


def _check_joint(path: Path, joint: np.ndarray, cov: np.ndarray | None, ids: np.ndarray) -> None:
    """Symmetric PSD joint covariances ``(n, 2H, 2H)`` whose diagonal blocks agree with ``cov`` ``(n, H, 2, 2)``."""
    n = joint.shape[0]
    defect = psd_defect(joint, PSD_TOLERANCE)
    if defect is not None:
        (w,), what, detail = defect
        raise ConfigError(f"{path}: 'joint_cov' is {what} in window {ids[w]} ({detail})")
    scale = np.maximum(np.abs(joint).reshape(n, -1).max(axis=1), 1e-300)
    if cov is not None:
        gap = np.abs(joint_step_blocks(joint) - cov).reshape(n, -1).max(axis=1) > BLOCK_AGREEMENT_TOL * scale
        if gap.any():
            raise ConfigError(f"{path}: 'cov' disagrees with the diagonal blocks of 'joint_cov' in window "
                              f"{ids[np.argmax(gap)]}")


class PredictionFile(BasePredictor):
    """A "predictor" replaying the forecasts of a prediction file (see the module docstring).

    Parameters
    ----------
    path : str
        The prediction file.
    sha256 : str
        The digest of its bytes when the job was made (:func:`file_sha256`);
        a file changed since fails the job.
    fingerprint : str
        The fingerprint of the split it was checked against.
    """

    stochastic = False

    def __init__(self, path: str = "", sha256: str = "", fingerprint: str = ""):
        self.path = path
        self.sha256 = sha256
        self.fingerprint = fingerprint

    def _fit(self, train: Windows, val: Windows | None) -> None:
        if file_sha256(self.path) != self.sha256:
            raise ConfigError(f"{self.path} changed since the run was set up (SHA-256 {self.sha256} expected)")
        self._table = read_predictions(self.path)
        if self._table.fingerprint != self.fingerprint:
            raise ConfigError(f"{self.path}: fingerprint {self._table.fingerprint!r}, expected {self.fingerprint!r}")

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        forecast = self._table.forecast_for(window_ids(obs))
        if forecast.horizon != horizon:
            raise ConfigError(f"{self.path}: forecasts of {forecast.horizon} steps, the split asks for {horizon}")
        return forecast


def prediction_file_predictor(name: str, *, path: str, sha256: str, fingerprint: str) -> PredictionFile:
    """The :class:`PredictionFile` of a job that scores a prediction file, named ``name`` (its rows' predictor)."""
    predictor = PredictionFile(path=path, sha256=sha256, fingerprint=fingerprint)
    predictor.name = name
    return predictor
