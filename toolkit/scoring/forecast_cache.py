"""The forecast cache: a predictor's forecast of a split's test windows, keyed by everything it depends on.

A rerun of the same grid into a new ``--out`` finds each job's forecast
here and only scores it: no fit, no predict. Scoring a cached forecast gives
the very numbers of the run that stored it (the forecast is kept bit for bit,
in float64).

The key is a SHA-256 over

- :data:`FORECAST_CACHE_FORMAT` and the toolkit's version;
- the predictor: its registered name, its class, its hyper-parameters
  (``get_params``, which holds ``seed``, ``mc_samples`` and every other
  inference parameter), the values of its variant and runtime parameters
  (``mc``, ``device``, ...), recursively for a wrapper's inner predictor
  (recalibration, ``+aci``), the revision of its forecasts when its class
  declares one (``forecast_revision``: the recalibration wrappers', raised
  when the same parameters came to give another forecast), and its model cache key when it has one
  (:meth:`toolkit.predictors.base.BasePredictor.model_cache_key`: the
  networks', which also covers the training code's cache format);
- the plug-ins it was loaded from (their code by digest, as the job key holds it:
  :func:`toolkit.plugin_code.code_identity`);
- the data: the fingerprints of the training and validation windows (with
  their neighbours), the fingerprint of the test windows as
  ``export-windows`` writes it (:func:`toolkit.data.exchange.split_fingerprint`:
  protocol, window rule, lengths, ids and observed positions) and a hash of
  the test windows' contents (neighbours and, for a predictor that learns
  from the stream, futures);
- the seed given to ``predict``, the horizon, and whether the forecast is
  online.

Parameters that say where things are cached (``cache_dir``) or force
retraining (``retrain``) are left out of the key; ``retrain`` skips reading
the cache (the fresh forecast replaces the entry).

An entry is two files under the cache directory: ``<key>.npz`` (the
forecast's arrays, a mixture forecast's components among them) and ``<key>.json`` (the key, the format, the predictor's
parameters and fit facts, and one SHA-256 over a digest of the arrays' bytes
(:data:`DATA_DIGEST`) *and* the rest of the JSON). Both are written atomically, the arrays first. An entry
whose JSON does not parse, whose key, format or checksum does not match, or
whose arrays do not load or do not fit the test windows is reported with one
warning line, moved aside (``<key>.damaged-<UTC time>...``, kept for
inspection) and recomputed, as the model cache does.

The directory is ``$TRAJ_FORECAST_CACHE`` (``off`` disables the cache), else
``forecasts`` beside the model cache (under ``--cache-dir``, else
``$TRAJ_CACHE_DIR``, else ``<user cache>/traj-toolkit``).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import (
    atomic_write_bytes,
    atomic_write_text,
    check_entry_blob,
    entry_checksum,
    read_entry_record,
    read_npz_arrays,
    to_jsonable,
)
from toolkit._memo import IdentityMemo
from toolkit._version import __version__
from toolkit.data.exchange import split_fingerprint
from toolkit.data.protocols import Split
from toolkit.forecast import Forecast
from toolkit.mixture import GaussianMixture
from toolkit.names import file_part

__all__ = ["FORECAST_CACHE_FORMAT", "FORECAST_CACHE_ENV_VAR", "KEY_OMITTED_PARAMS", "CachedForecast",
           "ForecastCache", "forecast_cache_dir", "predictor_identity"]

log = logging.getLogger(__name__)

#: Version of the entry layout; bump to invalidate every stored forecast (1: before a mixture
#: forecast's components, ``mixture_means``, ``mixture_covs`` and ``mixture_weights``, were kept).
FORECAST_CACHE_FORMAT = 2
#: How an entry's checksum digests its arrays (:func:`toolkit._io.data_digest`): CRC-32, 3.5 times faster than
#: SHA-256 over files of up to 900 MB. An entry written with SHA-256 (the digest before this one, under the
#: same version: the version is in the key) is checked with it once, then its JSON is rewritten to vouch for
#: the same arrays with this digest.
DATA_DIGEST = "crc32"
#: Environment variable naming the forecast cache directory (``off`` disables the cache).
FORECAST_CACHE_ENV_VAR = "TRAJ_FORECAST_CACHE"
#: Parameters that say where models are cached or force retraining: not part of a forecast's key.
KEY_OMITTED_PARAMS = frozenset({"cache_dir", "retrain"})

_ARRAYS = ("mean", "cov", "samples", "joint_cov")
#: The arrays of a mixture forecast's components (:class:`toolkit.mixture.GaussianMixture`), when it has them.
_MIXTURE_ARRAYS = {"mixture_means": "means", "mixture_covs": "covs", "mixture_weights": "weights"}


#: The data fingerprints of the last splits keyed (:func:`split_data_keys`).
_DATA_KEYS = IdentityMemo(size=8)


def split_data_keys(split: Split, *, online: bool) -> dict[str, str | None]:
    """The fingerprints of a split's data that a forecast's key holds: ``train``, ``val``, ``windows`` and ``test``.

    Hashing the windows of a large scene takes a tenth of a second; a worker
    keys every predictor's forecast of the split it keeps
    (:class:`toolkit.runs.execute.KeptValues`), so the fingerprints are kept
    while the same split object lives (predictors only ever see read-only
    copies of its windows).
    """
    return _DATA_KEYS.get((split,), (bool(online),), lambda: _split_data_keys(split, online))


def _split_data_keys(split: Split, online: bool) -> dict[str, str | None]:
    test = split.test
    val = split.val if len(split.val) else None
    return {
        "train": split.train.fingerprint(),
        "val": val.fingerprint() if val is not None else None,
        "windows": split_fingerprint([split]).digest,
        "test": test.fingerprint() if online else test.observed().fingerprint(),
    }


def forecast_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path | None:
    """The forecast cache directory, ``None`` when disabled (see the module docstring).

    Parameters
    ----------
    cache_dir : str or Path, optional
        The model cache directory asked for (``--cache-dir``); forecasts go
        to its ``forecasts`` folder.
    """
    env = os.environ.get(FORECAST_CACHE_ENV_VAR, "").strip()
    if env.lower() == "off":
        return None
    if env:
        return Path(env).expanduser()
    if cache_dir:
        return Path(cache_dir).expanduser() / "forecasts"
    models = os.environ.get("TRAJ_CACHE_DIR", "")
    if models:
        return Path(models).expanduser() / "forecasts"
    import platformdirs

    return Path(platformdirs.user_cache_dir("traj-toolkit")) / "forecasts"


def _call(obj: Any, method: str, *args: Any) -> Any:
    fn = getattr(obj, method, None)
    return fn(*args) if callable(fn) else None


def predictor_identity(predictor: Any) -> dict[str, Any]:
    """What a predictor's forecast depends on, JSON-able: class, name, parameters, variant, runtime, inner.

    Parameters
    ----------
    predictor : Predictor
        Made, not necessarily fitted.
    """
    params = _call(predictor, "get_params") or {}
    params = {k: v for k, v in dict(params).items() if k not in KEY_OMITTED_PARAMS}
    out: dict[str, Any] = {
        "class": f"{type(predictor).__module__}.{type(predictor).__qualname__}",
        "name": getattr(predictor, "name", ""),
        "params": params,
        "variant": dict(_call(predictor, "variant_settings") or {}),
        "runtime": {k: getattr(predictor, k, None) for k in getattr(predictor, "runtime_params", ())
                    if k not in KEY_OMITTED_PARAMS},
    }
    revision = getattr(type(predictor), "forecast_revision", None)
    if revision is not None:  # a class whose forecasts changed for the same parameters says so
        out["revision"] = revision
    inner = getattr(predictor, "inner", None)
    if inner is not None and not isinstance(inner, str):
        out["inner"] = predictor_identity(inner)
    return out


@dataclass
class CachedForecast:
    """A forecast read from the cache, with the facts of the run that computed it.

    Attributes
    ----------
    forecast : Forecast
    params : dict
        The predictor's hyper-parameters after fitting, as the result records them.
    fit_info : dict
        What fitting learned (``describe_fit``).
    """

    forecast: Forecast
    params: dict[str, Any] = field(default_factory=dict)
    fit_info: dict[str, Any] = field(default_factory=dict)


@dataclass
class ForecastCache:
    """The forecast cache of one job: where entries live, and the job's facts that enter the key.

    Attributes
    ----------
    directory : Path
    extra : dict
        JSON-able facts of the job that enter every key (the registered
        predictor name, the plug-ins' identities).
    read : bool
        Whether entries are read (``False`` under forced retraining: they are
        only written).
    """

    directory: Path
    extra: dict[str, Any] = field(default_factory=dict)
    read: bool = True

    def key(self, predictor: Any, split: Split, *, seed: int, online: bool) -> str:
        """The key of ``predictor``'s forecast of ``split``'s test windows with ``seed`` (see the module docstring).

        The predictor's model cache key
        (:meth:`~toolkit.predictors.base.BasePredictor.model_cache_key`) is
        asked before fitting; ``None`` when it has none.
        """
        test = split.test
        val = split.val if len(split.val) else None
        model_key = _call(predictor, "model_cache_key", split.train, val)
        payload = {
            "format": FORECAST_CACHE_FORMAT,
            "toolkit_version": __version__,
            "job": self.extra,
            "predictor": predictor_identity(predictor),
            "model_key": model_key,
            **split_data_keys(split, online=online),
            "seed": int(seed),
            "horizon": int(test.pred_len),
            "online": bool(online),
        }
        text = json.dumps(payload, sort_keys=True, default=str)
        name = file_part(str(getattr(predictor, "name", "forecast")))
        return f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:24]}"

    def _paths(self, key: str) -> tuple[Path, Path]:
        return self.directory / f"{key}.json", self.directory / f"{key}.npz"

    def load(self, key: str, n: int, horizon: int) -> CachedForecast | None:
        """The entry of ``key`` for ``n`` windows of ``horizon`` steps; ``None`` when absent, unread or unusable.

        An unusable entry is reported with one warning line and moved aside.
        """
        if not self.read:
            return None
        json_path, npz_path = self._paths(key)
        if not json_path.exists() and not npz_path.exists():
            return None
        upgraded: list[dict[str, Any]] = []

        def check(blob: memoryview) -> None:
            check_entry_blob(blob, record, what="arrays")
            if record.get("data_digest") != DATA_DIGEST:  # written with SHA-256: vouched for anew below
                newer = {k: v for k, v in record.items() if k != "sha256"} | {"data_digest": DATA_DIGEST}
                upgraded.append(newer | {"sha256": entry_checksum(blob, newer)})

        try:
            record = read_entry_record(json_path, fmt=FORECAST_CACHE_FORMAT, key=key)
            arrays = read_npz_arrays(npz_path, (*_ARRAYS, *_MIXTURE_ARRAYS), check=check)
            mixture = None
            if "mixture_means" in arrays:
                mixture = GaussianMixture(arrays["mixture_means"], arrays["mixture_covs"],
                                          arrays.get("mixture_weights"))
            forecast = Forecast(**{name: arrays.get(name) for name in _ARRAYS}, mixture=mixture)
            if forecast.mean.shape[:2] != (n, horizon):
                raise ValueError(f"forecast of shape {forecast.mean.shape[:2]}, expected ({n}, {horizon})")
            params, fit_info = record.get("params", {}), record.get("fit_info", {})
            if not isinstance(params, dict) or not isinstance(fit_info, dict):
                raise ValueError("params or fit_info is not a mapping")
        except Exception as exc:  # noqa: BLE001 - any damage means: recompute
            where = self._move_aside(key)
            detail = (str(exc).splitlines() or [""])[0]
            log.warning("forecast cache entry %s is unusable (%s: %s); %s, computing the forecast again",
                        json_path.with_suffix(""), type(exc).__name__, detail, where)
            return None
        if upgraded:  # its next reading checks the faster digest; a cache that cannot be written stays as it is
            try:
                atomic_write_text(json_path, json.dumps(upgraded[0], sort_keys=True, indent=1))
            except OSError as exc:
                log.debug("could not rewrite %s with the %s digest: %s", json_path, DATA_DIGEST, exc)
        return CachedForecast(forecast, params, fit_info)

    def store(self, key: str, forecast: Forecast, *, params: dict[str, Any], fit_info: dict[str, Any]) -> None:
        """Keep ``forecast`` under ``key`` (arrays, then the JSON); a write that fails is one warning, not an error."""
        arrays = {"mean": forecast.mean}
        if forecast.cov is not None and not getattr(forecast, "_derived", False):
            arrays["cov"] = forecast.cov  # a covariance derived from the samples is derived again on loading
        for name in ("samples", "joint_cov"):
            value = getattr(forecast, name)
            if value is not None:
                arrays[name] = value
        if forecast.mixture is not None:
            for name, attr in _MIXTURE_ARRAYS.items():
                value = getattr(forecast.mixture, attr)
                if value is not None:
                    arrays[name] = value
        buffer = io.BytesIO()
        np.savez(buffer, **{k: np.ascontiguousarray(v, dtype=np.float64) for k, v in arrays.items()})
        data = buffer.getvalue()
        record = {"format": FORECAST_CACHE_FORMAT, "key": key, "toolkit_version": __version__,
                  "params": to_jsonable(params), "fit_info": to_jsonable(fit_info),
                  "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        record = json.loads(json.dumps(record, default=str))  # the checksum covers what is read back
        record["data_digest"] = DATA_DIGEST
        record["sha256"] = entry_checksum(data, record)
        json_path, npz_path = self._paths(key)
        try:
            atomic_write_bytes(npz_path, data)
            atomic_write_text(json_path, json.dumps(record, sort_keys=True, indent=1))
        except OSError as exc:
            log.warning("could not keep the forecast under %s: %s", self.directory, exc)

    def _move_aside(self, key: str) -> str:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        moved = []
        for path in self._paths(key):
            if not path.exists():
                continue
            target = path.with_name(f"{path.name}.damaged-{stamp}-{os.getpid()}")
            try:
                path.rename(target)
            except OSError:
                return "could not be moved aside"
            moved.append(target.name)
        return f"moved aside to {', '.join(moved)}" if moved else "nothing to move aside"
