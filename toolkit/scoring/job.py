"""The toolkit's job executor: one job's split, predictor, evaluation and result, in this process.

:func:`execute_job` is what the runner (:mod:`toolkit.runs`) is handed, by
its dotted name :data:`EXECUTOR`, to run a job: it reads the job's data,
makes its predictor, evaluates it (:func:`toolkit.scoring.evaluate.evaluate`)
and turns the evaluation into a :class:`~toolkit.results.result.JobResult`
(:func:`job_result`), with the showcase arrays that figures read.
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.data.protocols import Split
from toolkit.data.splits import SplitSettings, build_split
from toolkit.errors import ToolkitError
from toolkit.forecast import Forecast
from toolkit.interrupts import ESCAPES, escape_reason, interrupted_by_user
from toolkit.metrics.table import LEADERBOARD_METRICS
from toolkit.metrics.trajectory import SAMPLE_METRIC_SAMPLES, multivariate_ranks
from toolkit.plugin_code import code_identity
from toolkit.predictors.online import stream_schedule
from toolkit.predictors.prediction_files import prediction_file_predictor
from toolkit.predictors.registry import create_predictor, load_plugin
from toolkit.progress import report_phase
from toolkit.results.result import JobResult, failed_record, scored_result, stored_facts
from toolkit.runs.execute import JobContext
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.scoring.evaluate import EvalResult, evaluate
from toolkit.scoring.forecast_cache import ForecastCache, forecast_cache_dir
from toolkit.windows import Windows

__all__ = ["EXECUTOR", "execute_job", "job_forecast_cache", "job_result", "job_split", "job_split_settings",
           "showcase_arrays",
           "SHOWCASE_FIRST",
           "SHOWCASE_TOP", "SHOWCASE_SAMPLES", "SHOWCASE_SEED"]

#: The dotted name of :func:`execute_job`, as the runner and its worker processes are given it.
EXECUTOR = "toolkit.scoring.job:execute_job"

#: Windows whose forecasts are kept for figures: the first ones, the most uncertain, the most wrong.
SHOWCASE_FIRST = 10
SHOWCASE_TOP = 3
SHOWCASE_SAMPLES = 30
#: Seed of the paths a mixture forecast's showcase windows keep, drawn from its mixture with their components.
SHOWCASE_SEED = 0


def job_split_settings(spec: JobSpec) -> SplitSettings:
    """What a job's split depends on, windows with neighbours: jobs with equal settings share one split.

    Train, validation and test windows carry up to
    :data:`~toolkit.data.neighbours.DEFAULT_MAX_NEIGHBOURS` neighbours
    (:mod:`toolkit.data.neighbours`), so that interaction-aware predictors
    see the other pedestrians (observed steps only, through
    :meth:`~toolkit.windows.Windows.observed`) and the scene metrics apply.
    """
    return SplitSettings(
        spec.dataset, spec.protocol, obs_len=spec.obs_len, pred_len=spec.pred_len, stride=spec.stride,
        seed=spec.seed, dt=spec.dt, fps=spec.fps, fold=spec.fold, data_dir=spec.data_dir, source=spec.source,
        neighbours=True, windows=spec.windows,
    )


def job_split(spec: JobSpec) -> Split:
    """The split a job runs on (:func:`toolkit.data.splits.build_split` of :func:`job_split_settings`)."""
    return build_split(job_split_settings(spec))


def job_forecast_cache(spec: JobSpec) -> ForecastCache | None:
    """The forecast cache of a job (:mod:`toolkit.scoring.forecast_cache`); ``None`` when off or for a prediction file.

    Under the model cache's ``cache_dir`` override when given; ``retrain``
    forces the forecast to be computed again (and kept).
    """
    if spec.prediction_file is not None:  # its forecast is the file: nothing to save by caching it
        return None
    directory = forecast_cache_dir(spec.overrides.get("cache_dir"))
    if directory is None:
        return None
    extra = {"predictor": spec.predictor, "quick": bool(spec.quick),
             "plugins": [Path(p).name if p.endswith(".py") else p for p in spec.plugins],
             "plugin_code": code_identity(spec.plugins, spec.plugin_code) if spec.plugins else []}
    return ForecastCache(directory, extra, read=not spec.overrides.get("retrain", False))


def execute_job(spec: JobSpec, context: JobContext | None = None) -> JobResult:
    """Run one job in this process and return its result (the runner's :class:`~toolkit.runs.execute.JobExecutor`).

    A predictor's failure becomes a failed result; a failure to set up the
    job (unknown names, missing data, a broken plug-in) too.

    Parameters
    ----------
    spec : JobSpec
    context : JobContext, optional
        Its ``cache`` keeps the splits made by earlier jobs of this process
        (filled in), so that jobs on the same data read it once; its
        ``on_ready`` is called with the job's key once it is set up (plug-ins
        imported, data read, predictor made), just before the predictor is
        fitted: the moment the job's own clock starts; its ``worker`` labels
        the result's timings (:data:`toolkit.results.result.TIMING_KEYS`;
        default ``<host>:<pid>``), its ``process_start`` is the seconds the
        worker process took from its launch to this job (its first).
    """
    context = context or JobContext()
    return _execute(spec, job_key(spec), context.cache, context.on_ready, context.worker, context.process_start)


def _execute(spec: JobSpec, key: str, splits: dict[SplitSettings, Split], on_ready: Callable[[str], None] | None,
             worker: str, process_start: float) -> JobResult:
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    timings: dict[str, Any] = {
        "worker": worker or f"{socket.gethostname()}:{os.getpid()}", "host": socket.gethostname(),
        "pid": os.getpid(), "started": time.time(), "process_start": float(process_start),
    }

    def lap(phase: str, since: float) -> float:
        now = time.perf_counter()
        timings[phase] = now - since
        return now

    try:
        mark = t0
        for p in spec.plugins:
            load_plugin(p)
        mark = lap("plugins", mark)
        skey = job_split_settings(spec)
        if skey not in splits:
            report_phase("loading")
            splits[skey] = build_split(skey)
        mark = lap("data", mark)
        if spec.prediction_file is not None:
            predictor = prediction_file_predictor(spec.predictor, **asdict(spec.prediction_file))
        else:
            predictor = create_predictor(spec.predictor, quick=spec.quick, overrides=spec.overrides)
        mark = lap("create", mark)
        if on_ready is not None:
            on_ready(key)
        result = evaluate(predictor, splits[skey], seed=spec.seed, keep_forecast=True,
                          forecast_cache=job_forecast_cache(spec))
        lap("score", mark)
    except ToolkitError as exc:
        return failed_record(spec, str(exc), seconds=time.perf_counter() - t0)
    except ESCAPES as exc:  # sys.exit() in a predictor's constructor: the job fails, not the run
        if interrupted_by_user(exc):
            raise
        return failed_record(spec, f"predictor {spec.predictor!r} {escape_reason(exc)} while its job was set up",
                             seconds=time.perf_counter() - t0)
    for phase in ("fit_seconds", "predict_seconds"):  # the evaluation's own clocks; the rest is scoring
        value = getattr(result, phase)
        if not math.isnan(value):
            timings["score"] -= value
    timings["cpu"] = time.process_time() - cpu0
    timings["fit_cpu"], timings["predict_cpu"] = result.fit_cpu_seconds, result.predict_cpu_seconds
    return job_result(spec, result, splits[skey].test, seconds=time.perf_counter() - t0, timings=timings)


def job_result(spec: JobSpec, result: EvalResult, test: Windows, *, seconds: float,
               timings: dict[str, Any] | None = None) -> JobResult:
    """The result of an evaluated job (succeeded, or failed in the predictor).

    Its facts are those of :data:`toolkit.results.result.FACTS` that the
    evaluation knows (its attributes of the same names) and ``dt``; its
    forecast times (``t_file``, ``t_frame``) are those of the online stream of
    the test windows (:func:`toolkit.predictors.online.stream_schedule`: the
    rank of each window's source file and the frame of its last observed
    step), so that every predictor's windows are ordered in time as ``+aci``
    forecasts them.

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
        ``facts["timings"]`` (:data:`~toolkit.results.result.TIMING_KEYS`)
        known so far; ``record`` (the time spent here) and ``ended`` are added.
    """
    t0 = time.perf_counter()
    known = {"dt": float(test.dt)}
    facts = {name: known[name] if name in known else getattr(result, name) for name in stored_facts()
             if name in known or hasattr(result, name)}
    metric, index = _metric_arrays(result.per_window)
    extra = showcase_arrays(result.forecast, test) if result.forecast is not None else {}
    times = None
    if len(test) and len(result.agents) == len(test):
        schedule = stream_schedule(test)
        times = (schedule.file_rank, schedule.forecast_time)
    return scored_result(spec, status=result.status, error=result.error, facts=facts, agents=result.agents,
                         metric_arrays=metric, metric_index=index, step_curves=result.per_step, extra_arrays=extra,
                         seconds=seconds, timings=timings, started=t0, times=times)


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


def showcase_arrays(forecast: Forecast, test: Windows) -> dict[str, np.ndarray]:
    """Forecasts of a few test windows, kept in the record so figures need no retraining.

    Returns ``p_index`` (m,), ``p_kind`` (m,) ("first", "uncertain", "wrong"),
    ``p_obs`` (m, obs_len, 2), ``p_truth`` (m, horizon, 2), ``p_mean``
    (m, horizon, 2), and where the forecast has them ``p_cov`` (m, horizon, 2, 2)
    and ``p_samples`` (m, S, horizon, 2) with S <= 30; for a mixture forecast
    (``forecast.mixture``) ``p_samples`` holds S = 30 paths drawn from the
    showcase windows' mixture (seed :data:`SHOWCASE_SEED`; the same
    distribution as the forecast's own samples, which keep no component), with
    ``p_component`` (m, S), the component each was drawn from, and
    ``p_weights`` (m, K), the mixture's weights; plus ``c_mean_cov``
    (horizon, 2, 2), the covariance per step averaged over all test windows,
    and for a probabilistic forecast ``r_rank`` (n,), the multivariate rank of
    each true path, with ``r_rank_size`` (the number of possible ranks).
    """
    n = forecast.n
    last = np.maximum(test.future_steps - 1, 0)  # a future cut short: its last step that exists
    rows = np.arange(n)
    fde = np.linalg.norm(forecast.mean[rows, last] - test.future[rows, last], axis=-1)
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
        out["c_mean_cov"] = forecast.cov.mean(axis=0)
    if forecast.mixture is not None:
        kept = forecast.mixture.subset(idx)
        out["p_samples"], out["p_component"] = kept.sample(SHOWCASE_SAMPLES, SHOWCASE_SEED, components=True)
        out["p_weights"] = kept.weight_array()
    elif forecast.samples is not None:
        out["p_samples"] = forecast.samples[idx, :SHOWCASE_SAMPLES]
    if n and (forecast.cov is not None or forecast.samples is not None):
        if test.cut_short:  # ranked over the steps each future has
            ranks = np.zeros(n, dtype=np.int64)
            for h, index in test.horizon_groups():
                ranks[index] = multivariate_ranks(forecast.subset(index).first_steps(h), test.future[index, :h])
        else:
            ranks = multivariate_ranks(forecast, test.future)
        out["r_rank"] = ranks
        out["r_rank_size"] = np.asarray(_rank_size(forecast), dtype=np.int64)
    return out


def _rank_size(forecast: Forecast) -> int:
    """Possible ranks of :func:`multivariate_ranks` with its default number of sample paths: ``m + 1``."""
    from_samples = forecast.samples is not None
    m = min(forecast.samples.shape[1], SAMPLE_METRIC_SAMPLES) if from_samples else SAMPLE_METRIC_SAMPLES
    return int(m) + 1
