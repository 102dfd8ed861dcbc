"""The layout of a job record: what is kept of a finished job, written and read in this module only.

A :class:`JobRecord` has a JSON document and named arrays. The results
store (:mod:`toolkit.results.store`) writes them to ``<key>.json`` and
``<key>.npz``; the local and Dask backends pass them between processes in the
same form.

The JSON document
-----------------
``key``, ``layout``
    The job key and :data:`RECORD_LAYOUT`; a record of another layout is not
    read (the store recomputes it).
``spec``
    The job's configuration (:meth:`toolkit.runs.jobs.JobSpec.to_dict`).
``status``, ``error``, ``seconds``
    ``"ok"`` or ``"failed"``, the one-line reason, the wall time of the job.
``facts``
    What the job ran on and learned: ``n_windows``, ``dt`` (seconds per
    step), ``fit_seconds``, ``predict_seconds``, ``params``, ``fit_info``,
    ``probabilistic``, ``sample_kind``, ``leaky``, ``toolkit_version``, ``created_at``,
    and ``timings`` (where and when it ran, see :data:`TIMING_KEYS`). Empty
    but for the version when the job failed before it knew them; records
    written before ``timings`` existed read back without them.
``metric_arrays``
    Metric key to the name of the array holding its per-window values.
``row``
    The job's own leaderboard row (:func:`toolkit.results.aggregate.job_row`),
    for people and JSON tools (``jq '.row.ade'``); never read back.
``arrays_sha256``
    In the results store: the SHA-256 of the record's ``.npz`` file, so that
    a record vouches for its arrays (:func:`check_record`).

The arrays
----------
``agent`` ``(n,)``
    Pedestrian of each test window.
``w_<key>`` ``(n,)``
    Per-window values of metric ``key`` (scene metrics too, when the test
    windows carry neighbours).
``k_<key>`` ``(n, n_levels)``
    Per-window coverage curve behind the calibration summaries that share
    it, stored once under the first of their keys (see ``metric_arrays``).
``s_<key>`` ``(n, horizon)``
    Per-step curve ``key`` of :data:`toolkit.metrics.steps.STEP_CURVES`.
``p_*``, ``c_mean_cov``
    Forecasts of a few test windows and the mean covariance per step, for
    figures (:func:`showcase_arrays`).
``r_rank`` ``(n,)``, ``r_rank_size`` ``()``
    A probabilistic forecast's multivariate rank of each true path among its
    sample paths (:func:`toolkit.metrics.trajectory.multivariate_ranks`,
    average pre-rank) and the number of possible ranks ``m + 1``, for the
    rank histogram (:func:`rank_counts`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np

from toolkit._version import __version__
from toolkit.results.aggregate import ScoredJob, job_row
from toolkit.scoring.evaluate import EvalResult
from toolkit.forecast import Forecast
from toolkit.metrics.table import LEADERBOARD_METRICS
from toolkit.metrics.trajectory import SAMPLE_METRIC_SAMPLES, multivariate_ranks
from toolkit.runs.jobs import KEY_IGNORED_OVERRIDES, SPEC_FIELDS_OUTSIDE_KEY, JobSpec, job_key
from toolkit.windows import Windows

__all__ = [
    "RECORD_LAYOUT", "JobRecord", "Showcase", "job_record", "failed_record", "to_document", "from_document",
    "record_json", "check_layout", "scored_job", "metric_values", "step_curve", "pedestrians", "time_step",
    "showcase", "mean_covariance", "rank_counts", "showcase_arrays", "SHOWCASE_FIRST", "SHOWCASE_TOP",
    "SHOWCASE_SAMPLES", "check_record", "spec_matches", "TIMING_KEYS", "job_timings",
]

#: Version of the layout described in the module docstring (1: before ``facts`` and ``metric_arrays``;
#: 2: before ``sample_kind``, when Gaussian forecasts were sampled per step even with a joint covariance;
#: 3: before the multivariate ranks ``r_rank``; 4: before the scene metrics, when jobs ran without neighbours;
#: 5: before ``kde_clipped``).
RECORD_LAYOUT = 6

#: Windows whose forecasts are kept for figures: the first ones, the most uncertain, the most wrong.
SHOWCASE_FIRST = 10
SHOWCASE_TOP = 3
SHOWCASE_SAMPLES = 30

#: ``facts["timings"]``: where and when a job ran, and its wall time by phase (seconds unless said otherwise).
#: ``fit`` and ``predict`` are the facts ``fit_seconds`` and ``predict_seconds``, not repeated here.
TIMING_KEYS = {
    "worker": "the worker slot or process that ran the job (local: local-<slot>; Dask: the worker's address)",
    "host": "host name of the worker",
    "pid": "process id of the worker",
    "started": "Unix time at which the job's set-up began",
    "ended": "Unix time at which its record was complete",
    "process_start": "seconds from the worker process's launch to its first job (0 for later jobs and Dask)",
    "plugins": "importing the plug-ins",
    "data": "reading the data and cutting the windows (0 when an earlier job of the process made the split)",
    "create": "making the predictor (the first time, importing its module, e.g. torch)",
    "score": "evaluation beyond fit and predict: read-only copies, forecast checks, every metric",
    "record": "building the record: its leaderboard row and the showcase arrays",
    "cpu": "CPU seconds of the worker process during the job (all its threads)",
    "fit_cpu": "CPU seconds of the worker process during fit",
    "predict_cpu": "CPU seconds of the worker process during predict",
}

_PEDESTRIANS = "agent"
_STEP_PREFIX = "s_"
_MEAN_COV = "c_mean_cov"
_RANKS, _RANK_SIZE = "r_rank", "r_rank_size"


@dataclass
class JobRecord:
    """A finished job (succeeded or failed), as kept by the results store.

    Attributes
    ----------
    key : str
    spec : dict
        The job's configuration.
    status : str
        ``"ok"`` or ``"failed"``.
    error : str
    row : dict
        The job's own leaderboard row (for people and JSON tools).
    arrays : dict
        Named arrays (see the module docstring).
    seconds : float
    facts : dict
        What the job ran on and learned.
    metric_arrays : dict
        Metric key to array name.
    """

    key: str
    spec: dict[str, Any]
    status: str
    error: str = ""
    row: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    seconds: float = float("nan")
    facts: dict[str, Any] = field(default_factory=dict)
    metric_arrays: dict[str, str] = field(default_factory=dict)


# ---------------------------------------------------------------- writing


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _metric_arrays(per_window: dict[str, np.ndarray | None]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The arrays of a job's per-window metric values (each coverage curve once) and their index."""
    arrays: dict[str, np.ndarray] = {}
    index: dict[str, str] = {}
    curve_names: dict[Callable, str] = {}
    for spec in LEADERBOARD_METRICS:
        values = per_window.get(spec.key)
        if values is None:
            continue
        name = f"w_{spec.key}" if spec.reduce is None else curve_names.setdefault(spec.fn, f"k_{spec.key}")
        if name not in arrays:
            arrays[name] = np.asarray(values, dtype=np.float64)
        index[spec.key] = name
    return arrays, index


def job_record(spec: JobSpec, result: EvalResult, test: Windows, *, seconds: float,
               timings: dict[str, Any] | None = None) -> JobRecord:
    """The record of an evaluated job (succeeded, or failed in the predictor).

    Parameters
    ----------
    spec : JobSpec
    result : EvalResult
        Its forecast, when kept, gives the showcase arrays.
    test : Windows
        The test windows the result scored (``(n, obs_len, 2)`` observed,
        ``(n, horizon, 2)`` future).
    seconds : float
        Wall time of the job.
    timings : dict, optional
        ``facts["timings"]`` (:data:`TIMING_KEYS`) known so far; ``record``
        (the time spent here) and ``ended`` are added.
    """
    t0 = time.perf_counter()
    facts = _plain({
        "n_windows": result.n_windows,
        "dt": float(test.dt),
        "fit_seconds": result.fit_seconds,
        "predict_seconds": result.predict_seconds,
        "params": result.params,
        "fit_info": result.fit_info,
        "probabilistic": result.probabilistic,
        "sample_kind": result.sample_kind,
        "leaky": result.leaky,
        "toolkit_version": __version__,
        "created_at": _now(),
    })
    arrays: dict[str, np.ndarray] = {_PEDESTRIANS: np.asarray(result.agents, dtype=str)}
    metric, index = _metric_arrays(result.per_window)
    arrays.update(metric)
    for key, values in result.per_step.items():
        if values is not None:
            arrays[_STEP_PREFIX + key] = np.asarray(values, dtype=np.float64)
    if result.forecast is not None:
        arrays.update(showcase_arrays(result.forecast, test))
    record = JobRecord(job_key(spec), spec.to_dict(), result.status, result.error, arrays=arrays, seconds=seconds,
                       facts=facts, metric_arrays=index)
    record.row = job_row(scored_job(record))
    if timings is not None:
        record.facts["timings"] = _plain({**timings, "record": time.perf_counter() - t0, "ended": time.time()})
    return record


def failed_record(spec: JobSpec, error: str, *, seconds: float = float("nan")) -> JobRecord:
    """The record of a job that failed before it was scored (set-up, a killed or timed-out worker)."""
    record = JobRecord(job_key(spec), spec.to_dict(), "failed", error, seconds=seconds,
                       facts={"toolkit_version": __version__})
    record.row = job_row(scored_job(record))
    return record


def showcase_arrays(forecast: Forecast, test: Windows) -> dict[str, np.ndarray]:
    """Forecasts of a few test windows, kept in the record so figures need no retraining.

    Returns ``p_index`` (m,), ``p_kind`` (m,) ("first", "uncertain", "wrong"),
    ``p_obs`` (m, obs_len, 2), ``p_truth`` (m, horizon, 2), ``p_mean``
    (m, horizon, 2), and where the forecast has them ``p_cov`` (m, horizon, 2, 2)
    and ``p_samples`` (m, S, horizon, 2) with S <= 30; plus ``c_mean_cov``
    (horizon, 2, 2), the covariance per step averaged over all test windows,
    and for a probabilistic forecast ``r_rank`` (n,), the multivariate rank of
    each true path, with ``r_rank_size`` (the number of possible ranks).
    """
    n = forecast.n
    fde = np.linalg.norm(forecast.mean[:, -1] - test.future[:, -1], axis=-1)
    picks: list[tuple[int, str]] = [(i, "first") for i in range(min(n, SHOWCASE_FIRST))]
    if forecast.cov is not None:
        spread = np.sqrt(np.clip(np.linalg.det(forecast.cov[:, -1]), 0.0, None))
        picks += [(int(i), "uncertain") for i in np.argsort(-spread, kind="stable")[:SHOWCASE_TOP]]
    picks += [(int(i), "wrong") for i in np.argsort(-fde, kind="stable")[:SHOWCASE_TOP]]
    idx = np.array([i for i, _ in picks], dtype=np.int64)
    out = {
        "p_index": idx,
        "p_kind": np.array([k for _, k in picks]),
        "p_obs": test.obs[idx],
        "p_truth": test.future[idx],
        "p_mean": forecast.mean[idx],
    }
    if forecast.cov is not None:
        out["p_cov"] = forecast.cov[idx]
        out[_MEAN_COV] = forecast.cov.mean(axis=0)
    if forecast.samples is not None:
        out["p_samples"] = forecast.samples[idx, :SHOWCASE_SAMPLES]
    if n and (forecast.cov is not None or forecast.samples is not None):
        ranks = multivariate_ranks(forecast, test.future)
        out[_RANKS] = ranks
        out[_RANK_SIZE] = np.asarray(_rank_size(forecast), dtype=np.int64)
    return out


def _rank_size(forecast: Forecast) -> int:
    """Possible ranks of :func:`multivariate_ranks` with its default number of sample paths: ``m + 1``."""
    from_samples = forecast.samples is not None
    m = min(forecast.samples.shape[1], SAMPLE_METRIC_SAMPLES) if from_samples else SAMPLE_METRIC_SAMPLES
    return int(m) + 1


def to_document(record: JobRecord, *, arrays_sha256: str | None = None) -> dict[str, Any]:
    """The JSON document of a record (see the module docstring); arrays are not part of it.

    Parameters
    ----------
    record : JobRecord
    arrays_sha256 : str, optional
        SHA-256 of the record's arrays file (the results store adds it).
    """
    doc = {
        "key": record.key,
        "layout": RECORD_LAYOUT,
        "spec": record.spec,
        "status": record.status,
        "error": record.error,
        "seconds": record.seconds,
        "facts": record.facts,
        "metric_arrays": record.metric_arrays,
        "row": record.row,
    }
    if arrays_sha256 is not None:
        doc["arrays_sha256"] = arrays_sha256
    return doc


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _plain(value: Any) -> Any:
    """``value`` as it reads back from JSON, so that a record in memory equals the stored one."""
    return json.loads(json.dumps(value, default=_default))


def record_json(record: JobRecord, *, arrays_sha256: str | None = None) -> str:
    """The JSON text of :func:`to_document` (numpy values as numbers and lists, anything else as text)."""
    return json.dumps(to_document(record, arrays_sha256=arrays_sha256), sort_keys=True, default=_default)


# ---------------------------------------------------------------- reading


def check_layout(doc: dict[str, Any]) -> None:
    """Raise ``ValueError`` unless ``doc`` is a record document of :data:`RECORD_LAYOUT`."""
    layout = doc.get("layout", 1) if isinstance(doc, dict) else None
    if layout != RECORD_LAYOUT:
        raise ValueError(f"written in record layout {layout}; this version reads layout {RECORD_LAYOUT}")


def from_document(doc: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> JobRecord:
    """The record of a JSON document (and its arrays).

    Raises
    ------
    ValueError
        For a document of another layout, or one that lacks a field.
    """
    check_layout(doc)
    try:
        return JobRecord(
            key=doc["key"], spec=doc["spec"], status=doc["status"], error=doc.get("error", ""),
            row=doc.get("row", {}), arrays=dict(arrays or {}), seconds=doc.get("seconds", float("nan")),
            facts=doc.get("facts", {}), metric_arrays=doc.get("metric_arrays", {}),
        )
    except (KeyError, TypeError) as exc:
        raise ValueError(f"record document lacks {exc}") from None


def metric_values(record: JobRecord, key: str) -> np.ndarray | None:
    """Per-window values ``(n,)`` (curve metrics: curves ``(n, n_levels)``) of metric ``key``, or ``None``."""
    name = record.metric_arrays.get(key)
    return None if name is None else record.arrays.get(name)


def step_curve(record: JobRecord, key: str) -> np.ndarray | None:
    """Per-window values at each step ``(n, horizon)`` of step curve ``key``, or ``None``."""
    return record.arrays.get(_STEP_PREFIX + key)


def pedestrians(record: JobRecord) -> np.ndarray:
    """Pedestrian of each test window, shape ``(n,)`` (empty for a job that was not scored)."""
    return record.arrays.get(_PEDESTRIANS, np.zeros(0, dtype=str))


def time_step(record: JobRecord) -> float:
    """Seconds per step of the job's test windows (0.4 when the job never read them)."""
    return float(record.facts.get("dt") or 0.4)


def mean_covariance(record: JobRecord) -> np.ndarray | None:
    """The forecast covariance per step averaged over the test windows, ``(horizon, 2, 2)``, or ``None``."""
    return record.arrays.get(_MEAN_COV)


def rank_counts(record: JobRecord) -> np.ndarray | None:
    """How often the true path took each multivariate rank ``1 .. m + 1``: ``(m + 1,)`` counts, or ``None``."""
    ranks, size = record.arrays.get(_RANKS), record.arrays.get(_RANK_SIZE)
    if ranks is None or size is None:
        return None
    return np.bincount(np.asarray(ranks, dtype=np.int64) - 1, minlength=int(size))[: int(size)]


@dataclass(frozen=True)
class Showcase:
    """Forecasts of the few test windows a record keeps for figures.

    Attributes
    ----------
    index : ndarray of int, shape (m,)
        Position of each window in the test windows.
    kind : ndarray of str, shape (m,)
        Why it was kept: ``"first"``, ``"uncertain"`` or ``"wrong"``.
    obs : ndarray, shape (m, obs_len, 2)
    truth, mean : ndarray, shape (m, horizon, 2)
    cov : ndarray, shape (m, horizon, 2, 2), or None
    samples : ndarray, shape (m, S, horizon, 2), or None
    """

    index: np.ndarray
    kind: np.ndarray
    obs: np.ndarray
    truth: np.ndarray
    mean: np.ndarray
    cov: np.ndarray | None = None
    samples: np.ndarray | None = None


def showcase(record: JobRecord) -> Showcase | None:
    """The showcase windows of a record, or ``None`` when it keeps none."""
    a = record.arrays
    if "p_index" not in a:
        return None
    return Showcase(a["p_index"], a["p_kind"], a["p_obs"], a["p_truth"], a["p_mean"], a.get("p_cov"),
                    a.get("p_samples"))


def scored_job(record: JobRecord) -> ScoredJob:
    """The record as aggregation sees it: labels from the spec, facts, and values by metric key."""
    spec, facts = record.spec, record.facts
    values = {key: v for key in record.metric_arrays if (v := metric_values(record, key)) is not None}
    steps = {name[len(_STEP_PREFIX):]: v for name, v in record.arrays.items() if name.startswith(_STEP_PREFIX)}
    params = facts.get("params")
    if params is None:  # failed before the predictor existed: what it was asked to take
        params = {k: v for k, v in spec.get("overrides", {}).items() if k != "seed"}
    return ScoredJob(
        dataset=spec["dataset"], protocol=spec["protocol"], predictor=spec["predictor"], seed=spec.get("seed", 0),
        tags=dict(spec.get("tag", {})), status=record.status, error=record.error,
        n_windows=facts.get("n_windows"), fit_seconds=facts.get("fit_seconds"),
        predict_seconds=facts.get("predict_seconds"), params=params, fit_info=facts.get("fit_info"),
        probabilistic=facts.get("probabilistic"), sample_kind=facts.get("sample_kind"), leaky=facts.get("leaky"),
        dt=time_step(record),
        toolkit_version=facts.get("toolkit_version"), created_at=facts.get("created_at"),
        pedestrians=pedestrians(record), values=values, step_curves=steps,
    )


def job_timings(record: JobRecord) -> dict[str, Any]:
    """``facts["timings"]`` of a record (see :data:`TIMING_KEYS`), ``{}`` when it has none."""
    timings = record.facts.get("timings")
    return dict(timings) if isinstance(timings, dict) else {}


def _key_part(spec: dict[str, Any]) -> dict[str, Any]:
    """A configuration without the fields and overrides that are not part of its key."""
    out = {k: v for k, v in spec.items() if k not in SPEC_FIELDS_OUTSIDE_KEY}
    if isinstance(out.get("overrides"), dict):
        out["overrides"] = {k: v for k, v in out["overrides"].items() if k not in KEY_IGNORED_OVERRIDES}
    return out


def spec_matches(stored: Any, expected: dict[str, Any]) -> bool:
    """Whether a stored configuration is the expected one.

    Where the data lies, the grouping and the overrides left out of job keys
    (:data:`~toolkit.runs.jobs.KEY_IGNORED_OVERRIDES`: the model cache, the
    networks' device) are ignored, as in the key.
    """
    if not isinstance(stored, dict):
        return False
    return json.dumps(_key_part(stored), sort_keys=True, default=str) == json.dumps(_key_part(expected),
                                                                                    sort_keys=True, default=str)


def check_record(record: JobRecord) -> None:
    """Raise ``ValueError`` (one line) unless a stored record's arrays are whole and consistent.

    A stored record is a succeeded job: its pedestrians ``agent`` give the
    number of test windows ``n`` (equal to ``facts["n_windows"]``); every
    per-window array (``w_*``, ``k_*``), per-step curve (``s_*``) and metric
    index entry has ``n`` rows; every numeric array is finite; the showcase
    indices lie in ``[0, n)``.
    """
    if record.status != "ok":
        raise ValueError(f"status {record.status!r} in the store, which keeps succeeded jobs only")
    arrays = record.arrays
    if _PEDESTRIANS not in arrays:
        raise ValueError("no pedestrians array")
    agents = arrays[_PEDESTRIANS]
    if agents.ndim != 1 or agents.dtype.kind not in "US":
        raise ValueError(f"pedestrians array of shape {agents.shape} and dtype {agents.dtype}")
    n = len(agents)
    n_windows = record.facts.get("n_windows")
    if not isinstance(n_windows, int) or isinstance(n_windows, bool) or n_windows != n or n == 0:
        raise ValueError(f"{n} pedestrians for n_windows {n_windows!r}")
    if not isinstance(record.metric_arrays, dict) or not record.metric_arrays:
        raise ValueError("no metric arrays")
    for key, name in record.metric_arrays.items():
        if name not in arrays:
            raise ValueError(f"metric {key!r} names the missing array {name!r}")
    for name, a in arrays.items():
        if a.dtype.kind in "US":
            continue
        if a.dtype.kind not in "fiub":
            raise ValueError(f"array {name!r} has dtype {a.dtype}")
        if name.startswith(("w_", "k_", _STEP_PREFIX)) and (a.ndim < 1 or a.shape[0] != n):
            raise ValueError(f"array {name!r} has shape {a.shape}, expected {n} rows")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"array {name!r} has non-finite values")
    index = arrays.get("p_index")
    if index is not None and (index.ndim != 1 or np.any(index < 0) or np.any(index >= n)):
        raise ValueError("showcase indices outside the test windows")
