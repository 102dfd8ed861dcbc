"""The shared evaluator: fit, predict on hidden futures, score every metric.

Every predictor is scored by the same code: it is fitted on the split's
train (and validation) windows, asked to forecast the test windows with
their futures removed, its forecast is checked (type, shape, finite values,
PSD covariance), and the metric table is applied to it: the trajectory
metrics always, the scene metrics (collisions, joint errors) when the test
windows carry neighbours.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolkit.data.protocols import Split
from toolkit.errors import PredictorError, ToolkitError
from toolkit.forecast import Forecast
from toolkit.interrupts import ESCAPES, escape_reason, interrupted_by_user
from toolkit.metrics.steps import step_curves
from toolkit.metrics.table import METRICS, apply_metrics, scene_metric_values
from toolkit.predictors.base import check_forecast
from toolkit.progress import report_phase
from toolkit.scoring.forecast_cache import ForecastCache
from toolkit.windows import Windows

__all__ = ["EvalResult", "evaluate", "score_forecast", "score_test_windows", "non_finite_metric", "is_online"]

log = logging.getLogger(__name__)


@dataclass
class EvalResult:
    """The outcome of one predictor on one split.

    Attributes
    ----------
    per_window : dict
        Metric key to per-window values ``(n,)``, or ``None`` where the metric
        does not apply (probabilistic metrics of a deterministic forecast).
    agents : ndarray of str, shape (n,)
        Pedestrian of each test window.
    status : str
        ``"ok"`` or ``"failed"`` (then ``error`` says why in one line).
    fit_seconds, predict_seconds : float
        Wall time of ``fit`` and of ``predict``.
    fit_cpu_seconds, predict_cpu_seconds : float
        CPU time of this process (all its threads) during ``fit`` and ``predict``.
    online : bool
        The predictor learned from the test stream's delayed truths (``predict_online``).
    sample_kind : str or None
        How the sample-view metrics got the forecast's paths
        (:attr:`toolkit.forecast.Forecast.sample_kind`: ``"native"``,
        ``"joint"`` or ``"per-step"``); ``None`` when deterministic or failed.
    forecast_cached : bool
        The forecast was read from the forecast cache
        (:mod:`toolkit.scoring.forecast_cache`): no fit, no predict (their
        clocks are NaN; ``params`` and ``fit_info`` are those stored with it).
    source : str
        Where its leaderboard row is made: ``"computed"`` (here; the rows of
        the reference bundle say ``"reference"``, :mod:`toolkit.results.reference`).
    """

    dataset: str
    protocol: str
    predictor: str
    params: dict[str, Any]
    n_windows: int
    per_window: dict[str, np.ndarray | None] = field(default_factory=dict)
    per_step: dict[str, np.ndarray | None] = field(default_factory=dict)
    agents: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    fit_seconds: float = float("nan")
    predict_seconds: float = float("nan")
    fit_cpu_seconds: float = float("nan")
    predict_cpu_seconds: float = float("nan")
    fit_info: dict[str, Any] = field(default_factory=dict)
    leaky: bool = False
    online: bool = False
    probabilistic: bool = False
    sample_kind: str | None = None
    forecast_cached: bool = False
    source: str = "computed"
    status: str = "ok"
    error: str = ""
    forecast: Forecast | None = None


def score_forecast(forecast: Forecast, truth: np.ndarray | Windows) -> dict[str, np.ndarray | None]:
    """Per-window values of every metric of :data:`toolkit.metrics.METRICS`, and of the scene metrics.

    Parameters
    ----------
    forecast : Forecast
        ``(n, horizon, 2)`` mean, optional cov/samples.
    truth : ndarray, shape (n, horizon, 2), or Windows
        The true futures; or the test windows themselves, whose futures are
        the truth and whose neighbours (when they carry them) add the
        metrics of :data:`toolkit.metrics.SCENE_METRICS`. Col-I compares each
        window with the forecasts of this same batch: a neighbour that has no
        window of the same scene sequence in it is not forecast and is left
        out (see :func:`toolkit.metrics.social.col_i`).

    Returns
    -------
    dict
        Metric key to ``(n,)`` values; ``None`` for probabilistic metrics of a
        deterministic forecast. Scene metrics are absent for windows without
        neighbours.
    """
    if not isinstance(truth, Windows):
        return apply_metrics(METRICS, forecast, truth)
    values = apply_metrics(METRICS, forecast, truth.future)
    if truth.neighbours is not None:
        values.update(scene_metric_values(forecast, truth))
    return values


def score_test_windows(
    forecast: Forecast, test: Windows
) -> tuple[dict[str, np.ndarray | None], dict[str, np.ndarray | None], str]:
    """Per-window metrics and per-step curves of a forecast of the test windows, futures cut short honoured.

    Windows whose future has all ``pred_len`` steps are scored as they are
    (:func:`score_forecast`, :func:`toolkit.metrics.steps.step_curves`).
    Windows whose future was cut short after ``h`` steps (NaN after them,
    :attr:`toolkit.windows.Windows.future_steps`) are scored over those
    ``h`` steps: the windows of each ``h`` together, on the forecast's first
    ``h`` steps (:meth:`toolkit.forecast.Forecast.first_steps`), so the ADE
    is the mean over the steps that exist and the FDE the error at the last
    of them, and every other metric likewise; scene metrics compare windows
    of the same ``h``. Per-step curves are NaN at the steps a window lacks.

    Parameters
    ----------
    forecast : Forecast
        ``(n, pred_len, 2)`` mean, optional cov / samples.
    test : Windows
        ``n`` test windows with futures ``(n, pred_len, 2)``.

    Returns
    -------
    per_window : dict
        Metric key to ``(n,)`` (or ``(n, k)``) values; ``None`` where a metric does not apply.
    per_step : dict
        Curve key to ``(n, pred_len)`` values (NaN past a window's last step), or ``None``.
    bad : str
        :func:`non_finite_metric`'s description of the first value that is not finite; ``""`` when all are.
    """
    if not test.cut_short:
        per_window = score_forecast(forecast, test)
        per_step = step_curves(forecast, test.future)
        return per_window, per_step, non_finite_metric(per_window) or non_finite_metric(per_step, kind="per-step value")
    n, horizon = len(test), test.pred_len
    per_window: dict[str, np.ndarray | None] = {}
    per_step: dict[str, np.ndarray | None] = {}
    for h, index in test.horizon_groups():
        part = forecast.subset(index).first_steps(h)
        truth = test.subset(index).first_steps(h)
        values = score_forecast(part, truth)
        curves = step_curves(part, truth.future)
        bad = non_finite_metric(values) or non_finite_metric(curves, kind="per-step value")
        if bad:
            return {}, {}, f"{bad} (among the windows of {h} future steps)"
        for key, v in values.items():
            if v is None:
                per_window[key] = None
                continue
            out = per_window.get(key)
            if out is None:
                out = per_window[key] = np.full((n, *v.shape[1:]), np.nan)
            out[index] = v
        for key, v in curves.items():
            if v is None:
                per_step[key] = None
                continue
            out = per_step.get(key)
            if out is None:
                out = per_step[key] = np.full((n, horizon), np.nan)
            out[index, :h] = v
    return per_window, per_step, non_finite_metric(per_window)


def non_finite_metric(values: dict[str, np.ndarray | None], *, kind: str = "metric") -> str:
    """Describe the first metric whose values (or whose mean) are not finite; ``""`` when all are.

    ``None`` (a metric that does not apply) counts as explicitly empty, not as bad.

    Parameters
    ----------
    values : dict
        Metric key to per-window values ``(n,)`` or ``(n, k)``, or ``None``.
    kind : str
        What the values are, for the message.
    """
    for key, v in values.items():
        if v is None:
            continue
        v = np.asarray(v, dtype=np.float64)
        finite = np.isfinite(v)
        if not finite.all():
            first = tuple(np.argwhere(~finite)[0])
            return f"{kind} {key!r} is not finite ({v[first]} in window {int(first[0])})"
        with np.errstate(over="ignore", invalid="ignore"):
            mean = np.mean(v, axis=0) if len(v) else np.zeros(0)
        if not np.all(np.isfinite(mean)):
            return f"{kind} {key!r} has finite values whose mean overflows"
    return ""


@contextmanager
def _guard_inputs(name: str, stage: str, given: dict[str, tuple[Windows, Windows]]) -> Iterator[None]:
    """Turn any change of the windows handed to a predictor into a :class:`PredictorError` naming it.

    Parameters
    ----------
    name : str
        The predictor.
    stage : str
        ``"fit"`` or ``"predict"``.
    given : dict
        Role (``"train"``, ``"val"``, ``"obs"``) to ``(handed, original)``:
        the read-only copy the predictor received and the windows it was copied from.
    """
    try:
        yield
    except ValueError as exc:
        if "read-only" in str(exc):
            raise PredictorError(
                f"predictor {name!r} modified its input windows in {stage} (they are read-only): {exc}"
            ) from None
        raise
    changed = [f"{role}.{field}" for role, (handed, original) in given.items()
               for field in handed.differences(original)]
    if changed:
        raise PredictorError(f"predictor {name!r} modified its input windows in {stage}: {', '.join(changed)}")


def is_online(predictor: Any) -> bool:
    """Whether a predictor learns from the test stream: ``online = True`` and a ``predict_online`` method.

    The evaluator hands such a predictor the test windows *with* their
    futures, through ``check_stream(test)`` (before fitting) and
    ``predict_online(test, horizon, *, seed)`` instead of ``predict``; it is
    trusted to use a truth only once it lies in the past of the window it
    forecasts (the ``+aci`` wrapper's rule, proved by its tests). Every other
    predictor sees the observed steps only.
    """
    return bool(getattr(predictor, "online", False)) and callable(getattr(predictor, "predict_online", None))


def _params_of(predictor: Any) -> dict[str, Any]:
    get = getattr(predictor, "get_params", None)
    try:
        return dict(get()) if callable(get) else {}
    except Exception:  # noqa: BLE001 - a plug-in's get_params must not end the run
        return {}


def evaluate(
    predictor: Any,
    split: Split,
    *,
    seed: int = 0,
    keep_forecast: bool = False,
    forecast_cache: ForecastCache | None = None,
) -> EvalResult:
    """Fit ``predictor`` on the split and score its forecasts of the test windows.

    A predictor that raises or returns an invalid forecast does not stop the
    caller: the result has ``status="failed"`` and a one-line ``error``; so
    does one that calls ``sys.exit()`` or raises ``KeyboardInterrupt`` itself
    (the user's own Ctrl-C still stops the caller: :mod:`toolkit.interrupts`).
    The predictor receives private read-only copies of the windows (``fit``:
    train and validation; ``predict``: the test windows without futures; an
    online predictor, :func:`is_online`, gets them with futures); an
    attempt to change them fails the result with a reason naming the
    predictor, and the split itself is never changed. The phases ``fitting``,
    ``predicting`` and ``scoring`` are reported through
    :func:`toolkit.progress.report_phase`. Metric values that are
    not finite (e.g. an overflow on a huge coordinate) fail the result too, so
    an ``ok`` result only ever carries finite numbers.

    Parameters
    ----------
    predictor : Predictor
    split : Split
    seed : int
        Passed to ``predict``.
    keep_forecast : bool
        Keep the forecast in the result (for plots).
    forecast_cache : ForecastCache, optional
        Where the forecast is looked up before fitting (a hit skips fit and
        predict, and is scored as the run that stored it was) and kept after
        predicting.

    Returns
    -------
    EvalResult
    """
    name = getattr(predictor, "name", type(predictor).__name__)
    test = split.test
    horizon = test.pred_len
    result = EvalResult(
        dataset=split.dataset,
        protocol=split.protocol,
        predictor=name,
        params=_params_of(predictor),
        n_windows=len(test),
        agents=test.agent,
        leaky=split.leaky,
        online=is_online(predictor),
        probabilistic=bool(getattr(predictor, "probabilistic", True)),
    )
    if len(test) == 0:
        result.status, result.error = "failed", f"no test windows for {split.dataset} under {split.protocol}"
        return result
    if result.online and test.cut_short:
        result.status, result.error = "failed", (
            f"predictor {name!r} learns from the test stream's truths, which the {split.windows!r} windows of "
            f"{split.dataset} cut short; use the sgan or trajectron window rule")
        return result
    cache_key = cached = None
    if forecast_cache is not None:
        try:
            cache_key = forecast_cache.key(predictor, split, seed=seed, online=result.online)
            cached = forecast_cache.load(cache_key, len(test), horizon)
        except Exception as exc:  # noqa: BLE001 - a predictor that cannot be keyed is computed, not cached
            log.debug("predictor %r: no forecast cache (%s: %s)", name, type(exc).__name__, exc)
            cache_key = cached = None
    if cached is not None:
        forecast = cached.forecast
        result.params, result.fit_info, result.forecast_cached = cached.params, cached.fit_info, True
        return _score(result, forecast, test, name, keep_forecast)
    stage = "fit"
    try:
        check_stream = getattr(predictor, "check_stream", None)
        if result.online and callable(check_stream):  # refuse a stream it cannot learn from, before any work
            stage = "the check of its test stream"
            check_stream(test.read_only())
            stage = "fit"
        t0, cpu0 = time.perf_counter(), time.process_time()
        # private read-only copies: a predictor cannot change what other jobs (or the scoring) see
        given = {"train": (split.train.read_only(), split.train)}
        if len(split.val):
            given["val"] = (split.val.read_only(), split.val)
        report_phase("fitting")
        with _guard_inputs(name, stage, given):
            predictor.fit(given["train"][0], given["val"][0] if "val" in given else None)
        result.fit_seconds, result.fit_cpu_seconds = time.perf_counter() - t0, time.process_time() - cpu0
        stage = "predict"
        # an online predictor gets the test windows with their futures, to learn from them as they arrive
        obs = test if result.online else test.observed()
        given = {"test" if result.online else "obs": (obs.read_only(), obs)}
        t0, cpu0 = time.perf_counter(), time.process_time()
        report_phase("predicting")
        with _guard_inputs(name, stage, given):
            handed = next(iter(given.values()))[0]
            if result.online:
                forecast = predictor.predict_online(handed, horizon, seed=seed)
            else:
                forecast = predictor.predict(handed, horizon, seed=seed)
        result.predict_seconds, result.predict_cpu_seconds = time.perf_counter() - t0, time.process_time() - cpu0
        forecast = check_forecast(forecast, len(test), horizon, name)
    except PredictorError as exc:
        result.status, result.error = "failed", str(exc)
        log.warning("%s", exc)
        return result
    except ToolkitError as exc:
        result.status, result.error = "failed", f"predictor {name!r} failed in {stage}: {exc}"
        log.warning("%s", result.error)
        return result
    except Exception as exc:  # noqa: BLE001 - isolate any failure of a predictor
        result.status, result.error = "failed", f"predictor {name!r} raised in {stage}: {type(exc).__name__}: {exc}"
        log.warning("%s", result.error)
        return result
    except ESCAPES as exc:  # sys.exit() or an interrupt raised by the predictor's code: its job fails, not the run
        if interrupted_by_user(exc):
            raise
        result.status, result.error = "failed", f"predictor {name!r} {escape_reason(exc)} in {stage}"
        log.warning("%s", result.error)
        return result
    result.params = _params_of(predictor)
    describe = getattr(predictor, "describe_fit", None)
    if callable(describe):
        try:
            result.fit_info = dict(describe())
        except Exception:  # noqa: BLE001
            result.fit_info = {}
    if cache_key is not None:
        forecast_cache.store(cache_key, forecast, params=result.params, fit_info=result.fit_info)
    return _score(result, forecast, test, name, keep_forecast)


def _score(result: EvalResult, forecast: Forecast, test: Windows, name: str, keep_forecast: bool) -> EvalResult:
    """Score a checked forecast of the test windows into ``result`` (failed when a value is not finite)."""
    result.probabilistic = forecast.is_probabilistic
    result.sample_kind = forecast.sample_kind
    report_phase("scoring")
    with np.errstate(over="ignore", invalid="ignore"):
        per_window, per_step, bad = score_test_windows(forecast, test)
    if bad:
        result.status, result.error = "failed", f"predictor {name!r}: {bad} (a forecast or data value overflows)"
        log.warning("%s", result.error)
        return result
    result.per_window, result.per_step = per_window, per_step
    if keep_forecast:
        result.forecast = forecast
    return result
