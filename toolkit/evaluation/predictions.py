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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.data.exchange import window_ids
from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.gaussian import joint_step_blocks, symmetric_eigenvalues, symmetrise
from toolkit.predictors.base import BasePredictor
from toolkit.windows import Windows

__all__ = [
    "PredictionTable", "PredictionFile", "read_predictions", "file_sha256", "parse_prediction_options",
    "prediction_file_predictor",
]

#: Tolerance of the PSD check, relative to the largest covariance entry of the window.
PSD_TOLERANCE = 1e-9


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
                "export the windows again with the same datasets, protocol, lengths and seed")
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


def _load_npz(path: Path) -> dict[str, Any]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line
        raise ConfigError(f"{path}: not a readable NPZ file ({type(exc).__name__}: {exc})") from None


def _trajnet_tracks(path: Path, docs: list[tuple[int, dict]], fingerprint: str | None) -> dict[str, Any]:
    """Trajnet++-style predictions: ``scene`` lines naming windows, ``track`` lines of their future steps."""
    scenes: dict[Any, str] = {}
    points: dict[str, dict[int, dict[float, tuple[float, float]]]] = {}
    for number, doc in docs:
        if "scene" in doc:
            scene = doc["scene"]
            if "id" not in scene or "window_id" not in scene:
                raise ConfigError(f"{path}:{number}: a scene line needs 'id' and 'window_id'")
            scenes[scene["id"]] = str(scene["window_id"])
            points.setdefault(str(scene["window_id"]), {})
    for number, doc in docs:
        if "track" not in doc:
            continue
        track = doc["track"]
        try:
            window = scenes[track["scene_id"]]
            k = int(track.get("prediction_number", 0))
            points[window].setdefault(k, {})[float(track["f"])] = (float(track["x"]), float(track["y"]))
        except KeyError as exc:
            raise ConfigError(f"{path}:{number}: a track line needs 'scene_id' of a scene line, 'f', 'x', 'y' "
                              f"(missing {exc})") from None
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


def _load_ndjson(path: Path) -> dict[str, Any]:
    fingerprint, ids, mean, cov, samples, joint = None, [], [], [], [], []
    try:
        lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot be read ({exc})") from None
    docs = []
    for number, line in enumerate(lines, start=1):
        try:
            docs.append((number, json.loads(line)))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}:{number}: not JSON ({exc.msg})") from None
    for _, doc in docs:
        if "fingerprint" in doc and "window_id" not in doc:
            fingerprint = doc["fingerprint"]
    if any("scene" in doc or "track" in doc for _, doc in docs):
        return _trajnet_tracks(path, docs, fingerprint)
    for number, doc in docs:
        if "fingerprint" in doc and "window_id" not in doc:
            fingerprint = doc["fingerprint"]
            continue
        if "window_id" not in doc or "mean" not in doc:
            raise ConfigError(f"{path}:{number}: a forecast line needs 'window_id' and 'mean'")
        ids.append(str(doc["window_id"]))
        mean.append(doc["mean"])
        cov.append(doc.get("cov"))
        samples.append(doc.get("samples"))
        joint.append(doc.get("joint_cov"))
    out: dict[str, Any] = {"window_id": np.asarray(ids, dtype=str)}
    if fingerprint is not None:
        out["fingerprint"] = np.asarray(fingerprint)
    for key, values in (("mean", mean), ("cov", cov), ("samples", samples), ("joint_cov", joint)):
        given = [v is not None for v in values]
        if any(given) and not all(given):
            first = ids[given.index(False)]
            raise ConfigError(f"{path}: window {first} has no {key!r} while others have one")
        if values and all(given):
            try:
                out[key] = np.asarray(values, dtype=np.float64)
            except ValueError:
                raise ConfigError(f"{path}: {key!r} has different shapes in different windows") from None
    return out


def _check_shape(path: Path, key: str, value: np.ndarray, expected: tuple, ids: np.ndarray) -> np.ndarray:
    value = np.asarray(value)
    ok = value.ndim == len(expected) and all(e is None or e == s for e, s in zip(expected, value.shape))
    if not ok:
        shown = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
        raise ConfigError(f"{path}: {key!r} has shape {value.shape}, expected {shown}")
    try:
        value = value.astype(np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: {key!r} is not numeric") from None
    finite = np.isfinite(value).reshape(value.shape[0], -1).all(axis=1)
    if not finite.all():
        raise ConfigError(f"{path}: {key!r} has non-finite values in window {ids[np.argmin(finite)]}")
    return value


def read_predictions(path: str | Path, *, horizon: int | None = None) -> PredictionTable:
    """Read and check a prediction file (``.npz``, else ndjson).

    Parameters
    ----------
    path : str or Path
    horizon : int, optional
        Expected number of future steps ``H``.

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
    data = _load_npz(path) if path.suffix == ".npz" else _load_ndjson(path)
    for key in ("window_id", "mean"):
        if key not in data:
            raise ConfigError(f"{path}: no {key!r}")
    if "fingerprint" not in data:
        raise ConfigError(f"{path}: no 'fingerprint' (copy it from the exported windows or their .json sidecar)")
    ids = np.asarray(data["window_id"]).astype(str)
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
    if samples is not None and samples.shape[1] < 1:
        raise ConfigError(f"{path}: 'samples' holds no sample")
    if cov is not None:
        scale = np.maximum(np.abs(cov).reshape(n, -1).max(axis=1), 1e-12)[:, None]
        asym = np.abs(cov[..., 0, 1] - cov[..., 1, 0]) > PSD_TOLERANCE * scale + 1e-12
        if asym.any():
            raise ConfigError(f"{path}: 'cov' is not symmetric in window {ids[np.argmax(asym.any(axis=1))]}")
        negative = symmetric_eigenvalues(cov).min(axis=-1) < -PSD_TOLERANCE * scale - 1e-12
        if negative.any():
            w = int(np.argmax(negative.any(axis=1)))
            step = int(np.argmax(negative[w]))
            raise ConfigError(f"{path}: 'cov' is not positive semi-definite in window {ids[w]} (step {step})")
    joint = None
    if "joint_cov" in data:
        joint = _check_shape(path, "joint_cov", data["joint_cov"], (n, 2 * h, 2 * h), ids)
        _check_joint(path, joint, cov, ids)
    return PredictionTable(path=path, fingerprint=str(np.asarray(data["fingerprint"])), ids=ids, mean=mean,
                           cov=cov, samples=samples, joint_cov=joint)


def _check_joint(path: Path, joint: np.ndarray, cov: np.ndarray | None, ids: np.ndarray) -> None:
    """Symmetric PSD joint covariances ``(n, 2H, 2H)`` whose diagonal blocks agree with ``cov`` ``(n, H, 2, 2)``."""
    n = joint.shape[0]
    scale = np.maximum(np.abs(joint).reshape(n, -1).max(axis=1), 1e-12)
    asym = np.abs(joint - np.swapaxes(joint, 1, 2)).reshape(n, -1).max(axis=1) > PSD_TOLERANCE * scale + 1e-12
    if asym.any():
        raise ConfigError(f"{path}: 'joint_cov' is not symmetric in window {ids[np.argmax(asym)]}")
    smallest = np.linalg.eigvalsh(symmetrise(joint)).min(axis=1)
    negative = smallest < -1e-8 * scale - 1e-12
    if negative.any():
        w = int(np.argmax(negative))
        raise ConfigError(f"{path}: 'joint_cov' is not positive semi-definite in window {ids[w]} "
                          f"(smallest eigenvalue {smallest[w]:.3g})")
    if cov is not None:
        gap = np.abs(joint_step_blocks(joint) - cov).reshape(n, -1).max(axis=1) > 1e-8 * scale + 1e-12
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
