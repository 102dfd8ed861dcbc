"""One job's result (:class:`JobResult`): its facts, declared once, and its arrays, written and read here only.

A :class:`JobResult` is what is kept of a finished job: the job's key and
configuration, its status, the facts declared in :data:`FACTS` and named
arrays. Scoring makes it (:func:`toolkit.scoring.job.execute_job`), the
results store (:mod:`toolkit.results.store`) writes it to ``<key>.json`` and
``<key>.npz``, the local and Dask backends pass it between processes in the
same form, aggregation (:mod:`toolkit.results.aggregate`) reads it, and the
leaderboard shows its facts by the same table
(:func:`toolkit.results.leaderboard.leaderboard_columns`).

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
    What the job ran on and learned: the stored facts of :data:`FACTS`
    (``n_windows``, ``dt``, ``fit_seconds``, ``predict_seconds``, ``params``,
    ``fit_info``, ``probabilistic``, ``sample_kind``, ``leaky``,
    ``toolkit_version``, ``created_at``), and ``timings`` (where and when it
    ran, see :data:`TIMING_KEYS`) and, for a job with plug-ins,
    ``plugin_code``: the local code it ran, file to SHA-256
    (:func:`toolkit.plugin_code.ran_code`, :func:`job_plugin_code`). Empty
    but for the version when the job failed before it knew them.
``metric_arrays``
    Metric key to the name of the array holding its per-window values.
``arrays_sha256``
    In the results store: the SHA-256 of the record's ``.npz`` file, so that
    a record vouches for its arrays (:func:`check_record`).
``record_sha256``
    In the results store: the SHA-256 of the document itself without this
    field (:func:`document_sha256`: its JSON with sorted keys), so that a
    record vouches for everything it serves: the configuration, facts,
    error, the index of its metric arrays and, through ``arrays_sha256``,
    the arrays (:func:`check_document`).

The arrays
----------
``agent`` ``(n,)``
    Pedestrian of each test window.
``t_file`` ``(n,)``, ``t_frame`` ``(n,)``
    When each test window was forecast: the rank of its source file among
    the job's (sorted names) and the frame of its last observed step, the
    times of the online stream (:func:`toolkit.predictors.online.stream_schedule`);
    they order the windows in time (:func:`stream_times`) for the rolling
    coverage (:mod:`toolkit.results.shift`).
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
    figures (:func:`toolkit.scoring.job.showcase_arrays`); a mixture
    forecast's showcase paths come with the component each was drawn from
    (``p_component``) and the mixture's weights (``p_weights``), optional
    arrays: a record without them (a sample or Gaussian forecast, or a
    mixture's record written before they were kept) is read the same.
``r_rank`` ``(n,)``, ``r_rank_size`` ``()``
    A probabilistic forecast's multivariate rank of each true path among its
    sample paths (:func:`toolkit.metrics.trajectory.multivariate_ranks`,
    average pre-rank) and the number of possible ranks ``m + 1``, for the
    rank histogram (:func:`rank_counts`).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from typing import Any

import numpy as np

from toolkit._version import __version__
from toolkit.runs.jobs import KEY_IGNORED_OVERRIDES, SPEC_FIELDS_OUTSIDE_KEY, JobSpec, job_key

__all__ = [
    "RECORD_LAYOUT", "Fact", "FACTS", "fact", "stored_facts", "JobResult", "Showcase", "scored_result", "make_result",
    "failed_record", "to_document", "from_document", "record_json", "check_layout", "metric_values", "step_curve",
    "agents", "time_step", "showcase", "mean_covariance", "rank_counts", "check_record", "spec_matches",
    "TIMING_KEYS", "job_timings", "job_plugin_code", "WINDOW_ARRAY_PREFIXES", "stream_times", "document_sha256",
    "check_document",
]

#: Version of the layout described in the module docstring (1: before ``facts`` and ``metric_arrays``;
#: 2: before ``sample_kind``, when Gaussian forecasts were sampled per step even with a joint covariance;
#: 3: before the multivariate ranks ``r_rank``; 4: before the scene metrics, when jobs ran without neighbours;
#: 5: before ``kde_clipped``; 6: with a ``row``, the job's own leaderboard row, written and never read;
#: 7: before the forecast times ``t_file`` and ``t_frame``, without which no rolling coverage can be formed;
#: 8: before ``record_sha256``, when the checksum covered the arrays only, not the JSON that indexes them;
#: 9: before ``mixture_nll``, ``modes`` and ``mode_entropy``).
RECORD_LAYOUT = 10


@dataclass(frozen=True)
class Fact:
    """One fact of a job's result, declared once: the store keeps it, aggregation combines it, the CSV shows it.

    Attributes
    ----------
    name : str
        Its name: the key in the record's ``facts`` (or, with ``stored="record"``,
        the attribute of :class:`JobResult`) and its CSV column.
    doc : str
        What it says.
    kind : str
        How a CSV cell reads back (:func:`toolkit.results.leaderboard.typed_row`):
        ``"int"``, ``"float"``, ``"bool"``, ``"text"`` or ``"json"`` (shown as
        JSON text).
    column : str
        Where the leaderboard shows it: ``"lead"`` (after the labels),
        ``"tail"`` (after the metrics) or ``""`` (not shown).
    over_seeds : str
        The fact of a row over seeds: ``"first"`` (of the first successful
        seed), ``"all"`` (true when every successful seed's is), ``"mean"``
        (the mean over successful seeds, NaN for unknown),
        ``"status"`` (``ok`` when every seed succeeded) or ``"errors"`` (the
        failed seeds' distinct errors, joined by ``; ``).
    over_datasets : str
        The fact of a ``dataset="mean"`` row: ``"first"``, ``"sum"``,
        ``"any"`` (true when any dataset's is), ``"all"`` (true when every dataset's is), ``"by_dataset"`` (dataset
        name to its value) or ``"latest"`` (the greatest, as text).
    stored : str
        ``"facts"`` (under the record's ``facts``) or ``"record"`` (an
        attribute of its own: ``status``, ``error``).
    default : object
        Its value where a record does not hold it (``None``: an empty cell).
    """

    name: str
    doc: str
    kind: str = "text"
    column: str = "tail"
    over_seeds: str = "first"
    over_datasets: str = "first"
    stored: str = "facts"
    default: Any = None


#: Every fact of a job's result, in the order of the leaderboard's columns.
FACTS: tuple[Fact, ...] = (
    Fact("n_windows", "test windows scored", "int", column="lead", over_datasets="sum"),
    Fact("dt", "seconds per step of the test windows", "float", column=""),
    Fact("fit_seconds", "wall time of fit", "float", over_seeds="mean", over_datasets="sum"),
    Fact("predict_seconds", "wall time of predict", "float", over_seeds="mean", over_datasets="sum"),
    Fact("probabilistic", "whether the forecast had a covariance or samples", "bool"),
    Fact("sample_kind", "how sample-view metrics got the forecast's paths (native, joint, per-step)"),
    Fact("leaky", "whether the predictor saw test futures (a prediction file that says so)", "bool",
         over_datasets="any"),
    Fact("online", "whether the predictor learned from the test stream's delayed truths (+aci): not an offline "
         "forecast", "bool", over_datasets="any", default=False),
    Fact("forecast_cached", "whether the forecast was read from the forecast cache (only scored: no fit, no "
         "predict) rather than computed", "bool", over_seeds="all", over_datasets="all", default=False),
    Fact("source", "where the row was made: computed (by this run) or reference (kept in the reference bundle "
         "shipped with the toolkit, toolkit.results.reference)", default="computed"),
    Fact("status", "ok or failed", over_seeds="status", stored="record"),
    Fact("error", "why the job failed, in one line", over_seeds="errors", stored="record"),
    Fact("params", "the predictor's hyper-parameters", "json"),
    Fact("fit_info", "what fitting learned", "json", over_datasets="by_dataset"),
    Fact("toolkit_version", "version of the toolkit that ran the job"),
    Fact("created_at", "when the result was made (UTC, ISO 8601)", over_datasets="latest"),
)

_FACTS_BY_NAME = {f.name: f for f in FACTS}


def fact(name: str) -> Fact:
    """The declared fact ``name``; ``KeyError`` for an undeclared one."""
    return _FACTS_BY_NAME[name]


def stored_facts() -> list[str]:
    """Names of the facts kept under a record's ``facts``, in declared order."""
    return [f.name for f in FACTS if f.stored == "facts"]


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
    "record": "building the result: its arrays and the showcase arrays",
    "cpu": "CPU seconds of the worker process during the job (all its threads)",
    "fit_cpu": "CPU seconds of the worker process during fit",
    "predict_cpu": "CPU seconds of the worker process during predict",
}

_AGENTS = "agent"
_TIME_FILE, _TIME_FRAME = "t_file", "t_frame"
_STEP_PREFIX = "s_"
_MEAN_COV = "c_mean_cov"
_RANKS, _RANK_SIZE = "r_rank", "r_rank_size"
#: Arrays that hold NaN at the future steps a window lacks (futures cut short, ``--windows cvm``).
_MAY_LACK_STEPS = (_STEP_PREFIX, "p_truth")
#: Arrays with one row per test window: pedestrians, forecast times, per-window metric values and curves,
#: per-step curves.
WINDOW_ARRAY_PREFIXES = (_AGENTS, "t_", "w_", "k_", _STEP_PREFIX)


@dataclass
class JobResult:
    """A finished job (succeeded or failed): what the store keeps and aggregation reads.

    Attributes
    ----------
    key : str
    spec : dict
        The job's configuration (:meth:`toolkit.runs.jobs.JobSpec.to_dict`).
    status : str
        ``"ok"`` or ``"failed"``.
    error : str
        Why it failed, in one line.
    arrays : dict
        Named arrays (see the module docstring).
    seconds : float
        Wall time of the job.
    facts : dict
        The stored facts of :data:`FACTS` and ``timings``.
    metric_arrays : dict
        Metric key to array name.
    strata : dict
        Stratum name to a boolean mask ``(n,)`` of the test windows in it, for
        stratified leaderboard rows (:mod:`toolkit.results.aggregate`); set
        by the parent from the job's split, never stored.
    """

    key: str
    spec: dict[str, Any]
    status: str
    error: str = ""
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    seconds: float = float("nan")
    facts: dict[str, Any] = field(default_factory=dict)
    metric_arrays: dict[str, str] = field(default_factory=dict)
    strata: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def dataset(self) -> str:
        return self.spec["dataset"]

    @property
    def protocol(self) -> str:
        return self.spec["protocol"]

    @property
    def predictor(self) -> str:
        return self.spec["predictor"]

    @property
    def seed(self) -> int:
        return self.spec.get("seed", 0)

    @property
    def tags(self) -> dict[str, Any]:
        """Extra labels of its leaderboard row (e.g. ``sweep_param``, ``sweep_value``, ``stratum``)."""
        return dict(self.spec.get("tag", {}))

    def fact(self, name: str) -> Any:
        """The value of the declared fact ``name`` (:data:`FACTS`), ``None`` when unknown.

        ``params`` of a job that failed before its predictor existed are the
        overrides it was asked to take (but its seed), or the prediction file
        it was to score; ``dt`` is 0.4 when the job never read its windows.
        """
        if fact(name).stored == "record":
            return getattr(self, name)
        if name == "dt":
            return time_step(self)
        value = self.facts.get(name)
        if name == "params" and value is None:
            value = self.spec.get("prediction_file") or {
                k: v for k, v in self.spec.get("overrides", {}).items() if k != "seed"}
        return fact(name).default if value is None else value

    @property
    def n_windows(self) -> int | None:
        return self.facts.get("n_windows")

    @property
    def agents(self) -> np.ndarray:
        """Pedestrian of each test window, shape ``(n,)`` (empty for a job that was not scored)."""
        return agents(self)

    @property
    def values(self) -> dict[str, np.ndarray]:
        """Metric key to per-window values ``(n,)`` (curve metrics: ``(n, n_levels)``; shared arrays shared)."""
        return {key: v for key in self.metric_arrays if (v := metric_values(self, key)) is not None}

    @property
    def step_curves(self) -> dict[str, np.ndarray]:
        """Step-curve key to per-window values at each step ``(n, horizon)``."""
        return {name[len(_STEP_PREFIX):]: v for name, v in self.arrays.items() if name.startswith(_STEP_PREFIX)}

    def relabelled(self, tags: dict[str, Any]) -> JobResult:
        """This job with extra ``tags`` on its row (e.g. its stratum), without strata."""
        return replace(self, spec={**self.spec, "tag": {**self.tags, **tags}}, strata={})

    def failed(self, error: str) -> JobResult:
        """This job as a failure (``error``), its facts kept but no values."""
        return replace(self, status="failed", error=error, arrays={}, metric_arrays={}, strata={})

    def windows(self, mask: np.ndarray, tags: dict[str, Any]) -> JobResult:
        """This job cut down to the test windows of ``mask`` ``(n,)``, relabelled with extra ``tags``.

        Only the arrays with a row per window are kept (each cut once, so
        arrays shared by several metrics stay shared); ``n_windows`` counts
        the windows kept.
        """
        arrays = {name: a[mask] for name, a in self.arrays.items() if name.startswith(WINDOW_ARRAY_PREFIXES)}
        return replace(self.relabelled(tags), arrays=arrays, facts={**self.facts, "n_windows": int(mask.sum())})


# ---------------------------------------------------------------- writing


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def scored_result(spec: JobSpec, *, status: str, error: str, facts: dict[str, Any], agents: np.ndarray,
                  metric_arrays: dict[str, np.ndarray], metric_index: dict[str, str],
                  step_curves: dict[str, np.ndarray | None], extra_arrays: dict[str, np.ndarray], seconds: float,
                  timings: dict[str, Any] | None = None, started: float | None = None,
                  times: tuple[np.ndarray, np.ndarray] | None = None) -> JobResult:
    """The result of an evaluated job (succeeded, or failed in the predictor), in the layout of this module.

    Parameters
    ----------
    spec : JobSpec
    status, error : str
    facts : dict
        The stored facts of :data:`FACTS` but ``toolkit_version`` and
        ``created_at`` (added here).
    agents : ndarray of str, shape (n,)
    metric_arrays : dict
        Array name (``w_<key>``, ``k_<key>``) to per-window values ``(n,)`` or curves ``(n, n_levels)``.
    metric_index : dict
        Metric key to its name in ``metric_arrays``.
    step_curves : dict
        Step-curve key to ``(n, horizon)`` (``None``: does not apply).
    extra_arrays : dict
        Showcase and rank arrays (``p_*``, ``c_mean_cov``, ``r_rank``, ``r_rank_size``).
    seconds : float
        Wall time of the job.
    timings : dict, optional
        ``facts["timings"]`` (:data:`TIMING_KEYS`) known so far; ``record``
        (the time since ``started``) and ``ended`` are added.
    started : float, optional
        ``time.perf_counter()`` when the building of this result began (default: now).
    times : tuple of ndarray, optional
        ``(file rank, frame)`` ``(n,)`` each: when each window was forecast (``t_file``, ``t_frame``).

    Raises
    ------
    ValueError
        When ``facts`` names a fact that :data:`FACTS` does not declare.
    """
    unknown = sorted(set(facts) - set(stored_facts()))
    if unknown:
        raise ValueError(f"facts {unknown} are not declared in toolkit.results.result.FACTS")
    record_facts = _plain({**facts, "toolkit_version": __version__, "created_at": _now()})
    arrays: dict[str, np.ndarray] = {_AGENTS: np.asarray(agents, dtype=str), **metric_arrays}
    arrays.update(_time_arrays(times))
    for key, values in step_curves.items():
        if values is not None:
            arrays[_STEP_PREFIX + key] = np.asarray(values, dtype=np.float64)
    arrays.update(extra_arrays)
    result = JobResult(job_key(spec), spec.to_dict(), status, error, arrays=arrays, seconds=seconds,
                       facts=record_facts, metric_arrays=dict(metric_index))
    if timings is not None:
        since = time.perf_counter() if started is None else started
        result.facts["timings"] = _plain({**timings, "record": time.perf_counter() - since, "ended": time.time()})
    return result


def make_result(dataset: str, protocol: str, predictor: str, *, seed: int = 0, tags: dict[str, Any] | None = None,
                status: str = "ok", error: str = "", agents: np.ndarray | None = None,
                values: dict[str, np.ndarray] | None = None, step_curves: dict[str, np.ndarray] | None = None,
                strata: dict[str, np.ndarray] | None = None, times: tuple[np.ndarray, np.ndarray] | None = None,
                **facts: Any) -> JobResult:
    """A result made in memory, e.g. of values scored elsewhere, in the layout of this module.

    Parameters
    ----------
    dataset, protocol, predictor : str
    seed : int
    tags : dict, optional
        Extra labels of its row.
    status, error : str
    agents : ndarray of str, shape (n,)
    values : dict
        Metric key to per-window values ``(n,)`` or curves ``(n, n_levels)``
        (one array given for several keys is stored once).
    step_curves : dict
        Step-curve key to ``(n, horizon)``.
    strata : dict
        Stratum name to a boolean mask ``(n,)``.
    times : tuple of ndarray, optional
        ``(file rank, frame)`` ``(n,)`` each: when each window was forecast.
    **facts
        Stored facts of :data:`FACTS` (``n_windows``, ``fit_seconds``, ...).

    Raises
    ------
    ValueError
        When a fact is not declared in :data:`FACTS`.
    """
    unknown = sorted(set(facts) - set(stored_facts()))
    if unknown:
        raise ValueError(f"facts {unknown} are not declared in toolkit.results.result.FACTS")
    arrays: dict[str, np.ndarray] = {}
    if agents is not None:
        arrays[_AGENTS] = np.asarray(agents)
    arrays.update(_time_arrays(times))
    index: dict[str, str] = {}
    names: dict[int, str] = {}
    for key, v in (values or {}).items():
        name = names.setdefault(id(v), f"{'w' if np.ndim(v) == 1 else 'k'}_{key}")
        arrays[name] = v
        index[key] = name
    arrays.update({_STEP_PREFIX + key: v for key, v in (step_curves or {}).items()})
    spec = {"dataset": dataset, "protocol": protocol, "predictor": predictor, "seed": seed, "tag": dict(tags or {})}
    key = f"{dataset}-{protocol}-{predictor}-s{seed}"
    return JobResult(key, spec, status, error, arrays=arrays, facts=dict(facts), metric_arrays=index,
                     strata=dict(strata or {}))


def _time_arrays(times: tuple[np.ndarray, np.ndarray] | None) -> dict[str, np.ndarray]:
    if times is None:
        return {}
    files, frames = times
    return {_TIME_FILE: np.asarray(files, dtype=np.int64), _TIME_FRAME: np.asarray(frames, dtype=np.float64)}


def failed_record(spec: JobSpec, error: str, *, seconds: float = float("nan")) -> JobResult:
    """The result of a job that failed before it was scored (set-up, a killed or timed-out worker)."""
    return JobResult(job_key(spec), spec.to_dict(), "failed", error, seconds=seconds,
                     facts={"toolkit_version": __version__})


def to_document(record: JobResult, *, arrays_sha256: str | None = None) -> dict[str, Any]:
    """The JSON document of a record (see the module docstring); arrays are not part of it.

    Parameters
    ----------
    record : JobResult
    arrays_sha256 : str, optional
        SHA-256 of the record's arrays file (the results store adds it, and
        with it ``record_sha256``, the checksum of the document itself).
    """
    doc: dict[str, Any] = {
        "key": record.key,
        "layout": RECORD_LAYOUT,
        "spec": record.spec,
        "status": record.status,
        "error": record.error,
        "seconds": record.seconds,
        "facts": record.facts,
        "metric_arrays": record.metric_arrays,
    }
    if arrays_sha256 is not None:
        doc["arrays_sha256"] = arrays_sha256
        doc = _plain(doc)
        doc["record_sha256"] = document_sha256(doc)
    return doc


def document_sha256(doc: dict[str, Any]) -> str:
    """The SHA-256 of a record document without its ``record_sha256``: of its JSON text with sorted keys."""
    body = {k: v for k, v in doc.items() if k != "record_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=_default).encode("utf-8")).hexdigest()


def check_document(doc: Any) -> None:
    """Raise ``ValueError`` (one line) unless a stored document vouches for itself (``record_sha256``).

    Every field a record serves (configuration, status, error, facts, the
    metric index, the arrays' checksum) is covered, so that an edit of any of
    them, such as two metrics' arrays swapped in ``metric_arrays``, is found.
    """
    if not isinstance(doc, dict):
        raise ValueError(f"the JSON holds {type(doc).__name__}, not a record")
    if doc.get("record_sha256") != document_sha256(doc):
        raise ValueError("the JSON does not match its own checksum (record_sha256): it was edited or damaged")


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _plain(value: Any) -> Any:
    """``value`` as it reads back from JSON, so that a record in memory equals the stored one."""
    return json.loads(json.dumps(value, default=_default))


def record_json(record: JobResult, *, arrays_sha256: str | None = None) -> str:
    """The JSON text of :func:`to_document` (numpy values as numbers and lists, anything else as text)."""
    return json.dumps(to_document(record, arrays_sha256=arrays_sha256), sort_keys=True, default=_default)


# ---------------------------------------------------------------- reading


def check_layout(doc: dict[str, Any]) -> None:
    """Raise ``ValueError`` unless ``doc`` is a record document of :data:`RECORD_LAYOUT`."""
    layout = doc.get("layout", 1) if isinstance(doc, dict) else None
    if layout != RECORD_LAYOUT:
        raise ValueError(f"written in record layout {layout}; this version reads layout {RECORD_LAYOUT}")


def from_document(doc: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> JobResult:
    """The record of a JSON document (and its arrays).

    Raises
    ------
    ValueError
        For a document of another layout, or one that lacks a field.
    """
    check_layout(doc)
    try:
        return JobResult(
            key=doc["key"], spec=doc["spec"], status=doc["status"], error=doc.get("error", ""),
            arrays=dict(arrays or {}), seconds=doc.get("seconds", float("nan")),
            facts=doc.get("facts", {}), metric_arrays=doc.get("metric_arrays", {}),
        )
    except (KeyError, TypeError) as exc:
        raise ValueError(f"record document lacks {exc}") from None


def metric_values(record: JobResult, key: str) -> np.ndarray | None:
    """Per-window values ``(n,)`` (curve metrics: curves ``(n, n_levels)``) of metric ``key``, or ``None``."""
    name = record.metric_arrays.get(key)
    return None if name is None else record.arrays.get(name)


def step_curve(record: JobResult, key: str) -> np.ndarray | None:
    """Per-window values at each step ``(n, horizon)`` of step curve ``key``, or ``None``."""
    return record.arrays.get(_STEP_PREFIX + key)


def agents(record: JobResult) -> np.ndarray:
    """Pedestrian of each test window, shape ``(n,)`` (empty for a job that was not scored)."""
    return record.arrays.get(_AGENTS, np.zeros(0, dtype=str))


def stream_times(record: JobResult) -> tuple[np.ndarray, np.ndarray] | None:
    """When each test window was forecast: file rank ``(n,)`` and frame of its last observed step ``(n,)``.

    ``None`` for a record without them (not scored, or made in memory without times).
    """
    files, frames = record.arrays.get(_TIME_FILE), record.arrays.get(_TIME_FRAME)
    return None if files is None or frames is None else (files, frames)


def time_step(record: JobResult) -> float:
    """Seconds per step of the job's test windows (0.4 when the job never read them)."""
    return float(record.facts.get("dt") or 0.4)


def mean_covariance(record: JobResult) -> np.ndarray | None:
    """The forecast covariance per step averaged over the test windows, ``(horizon, 2, 2)``, or ``None``."""
    return record.arrays.get(_MEAN_COV)


def rank_counts(record: JobResult) -> np.ndarray | None:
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
    components : ndarray of int, shape (m, S), or None
        For a mixture forecast: the component each sample path was drawn from.
    weights : ndarray, shape (m, K), or None
        For a mixture forecast: its weights in each window.
    """

    index: np.ndarray
    kind: np.ndarray
    obs: np.ndarray
    truth: np.ndarray
    mean: np.ndarray
    cov: np.ndarray | None = None
    samples: np.ndarray | None = None
    components: np.ndarray | None = None
    weights: np.ndarray | None = None


def showcase(record: JobResult) -> Showcase | None:
    """The showcase windows of a record, or ``None`` when it keeps none."""
    a = record.arrays
    if "p_index" not in a:
        return None
    return Showcase(a["p_index"], a["p_kind"], a["p_obs"], a["p_truth"], a["p_mean"], a.get("p_cov"),
                    a.get("p_samples"), a.get("p_component"), a.get("p_weights"))


def job_plugin_code(record: JobResult) -> dict[str, str]:
    """``facts["plugin_code"]`` of a record: the plug-in code it ran, file to SHA-256; ``{}`` when it has none."""
    code = record.facts.get("plugin_code")
    return {str(k): str(v) for k, v in code.items()} if isinstance(code, dict) else {}


def job_timings(record: JobResult) -> dict[str, Any]:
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


def check_record(record: JobResult) -> None:
    """Raise ``ValueError`` (one line) unless a stored record's arrays are whole and consistent.

    A stored record is a succeeded job: its pedestrians ``agent`` give the
    number of test windows ``n`` (equal to ``facts["n_windows"]``); every
    per-window array (``w_*``, ``k_*``), per-step curve (``s_*``) and metric
    index entry has ``n`` rows, and so have the forecast times (``t_*``); every
    numeric array is finite (per-step curves and the showcase truths may hold
    NaN at the steps of a future cut short, but nothing infinite); the showcase
    indices lie in ``[0, n)``.
    """
    if record.status != "ok":
        raise ValueError(f"status {record.status!r} in the store, which keeps succeeded jobs only")
    arrays = record.arrays
    if _AGENTS not in arrays:
        raise ValueError("no pedestrians array")
    agents = arrays[_AGENTS]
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
        if name.startswith(("t_", "w_", "k_", _STEP_PREFIX)) and (a.ndim < 1 or a.shape[0] != n):
            raise ValueError(f"array {name!r} has shape {a.shape}, expected {n} rows")
        if name.startswith(_MAY_LACK_STEPS):  # NaN past a future cut short, never infinite
            if np.any(np.isinf(a)):
                raise ValueError(f"array {name!r} has infinite values")
        elif not np.all(np.isfinite(a)):
            raise ValueError(f"array {name!r} has non-finite values")
    index = arrays.get("p_index")
    if index is not None and (index.ndim != 1 or np.any(index < 0) or np.any(index >= n)):
        raise ValueError("showcase indices outside the test windows")
