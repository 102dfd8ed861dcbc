"""Recalibration wrappers for any probabilistic predictor.

A wrapper fits its inner predictor exactly as the evaluator would fit it
alone (``inner.fit(train, val)``), forecasts the calibration windows, and
learns how to rescale the inner forecast's covariance so that its regions
cover the truth as often as they claim. Forecasts keep the inner mean; a
Gaussian forecast gets its covariance multiplied by a factor per step, a
sample forecast gets its samples spread around their mean by the square root
of that factor (so its moment covariance scales the same way).

Calibration windows are the validation windows. Without validation windows,
the training windows are split by pedestrian: pedestrians in order of their
first training window, the last ones holding (at least) the last
:data:`HOLDOUT_FRACTION` (20 %) of the windows are held out for calibration
and the inner predictor is fitted on the others. (With a single pedestrian,
its last 20 % of windows are held out.)

Methods
-------
``scale`` (:class:`VarianceScaling`)
    One factor (or one per horizon step) chosen so that the 2-D coverage of
    Gaussian ellipses on the calibration windows matches nominal: the factor
    minimises the mean absolute calibration error over
    :data:`~toolkit.metrics.calibration.NOMINAL_LEVELS` (``objective="coverage"``),
    or maximises the Gaussian likelihood, ``s = mean(d^2) / 2``
    (``objective="likelihood"``).
``conformal`` (:class:`ConformalRegions`)
    Split conformal prediction with the squared Mahalanobis distance as the
    nonconformity score, per step (``scope="step"``) or the largest over the
    steps of a window (``scope="trajectory"``). With ``n`` calibration scores
    and target coverage ``1 - alpha``, the threshold ``q`` is the
    ``ceil((n + 1)(1 - alpha))``-th smallest score, and the region is the
    inner ellipse ``d^2 <= q``, expressed as the Gaussian ellipse of level
    ``1 - alpha`` of the covariance multiplied by ``q / chi2_2^{-1}(1 - alpha)``.

    Guarantee: if calibration and test windows are exchangeable, the
    probability that a new window's truth lies in the ``1 - alpha`` ellipse
    (per step with ``scope="step"``; at every step at once with
    ``scope="trajectory"``) is at least ``1 - alpha``, marginally over
    calibration and test draws, whatever the inner predictor. It holds only
    for that level: the other ellipses of the rescaled Gaussian carry no
    guarantee. Overlapping windows of one pedestrian, validation windows
    taken later in time than training, and an inner predictor that uses the
    validation windows itself (early stopping) make it approximate; with
    fewer than ``1/alpha - 1`` calibration windows the threshold is the
    largest score and no guarantee holds (``describe_fit`` says so).

Names: the registry (:mod:`toolkit.predictors.registry`) owns
``<predictor>+scale`` and ``<predictor>+conformal`` and builds them from
:data:`RECALIBRATORS`; this module knows nothing of names.

The registry imports this module, and listing the registered predictors
(``cli.py predictors``) must stay quick: the metrics (and scipy under them)
and the data floor are imported by the functions that use them, when they run.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import to_jsonable
from toolkit.choices import METHODS
from toolkit.errors import ConfigError, NotFittedError, PredictorError
from toolkit.forecast import Forecast
from toolkit.mixture import GaussianMixture
from toolkit.predictors.base import BasePredictor, check_forecast, class_path, import_class
from toolkit.predictors.online import (
    DEFAULT_GAMMA,
    DEFAULT_WINDOW,
    check_learning_rate,
    check_update,
    delayed_aci_thresholds,
    stream_schedule,
)
from toolkit.speed import observed_speed
from toolkit.windows import Windows

__all__ = [
    "METHODS",
    "HOLDOUT_FRACTION",
    "CALIBRATION_SEED",
    "holdout_by_agent",
    "fit_variance_scale",
    "fit_conformal_scale",
    "scale_forecast",
    "RecalibratedPredictor",
    "VarianceScaling",
    "ConformalRegions",
    "AdaptiveConformalRegions",
    "SpeedConformalRegions",
    "mean_observed_speed",
    "min_bin_windows",
    "RECALIBRATORS",
    "wrap_predictor",
]

log = logging.getLogger(__name__)

#: Share of training windows held out for calibration when there are no validation windows.
HOLDOUT_FRACTION = 0.2
#: Seed of the inner forecast of the calibration windows.
CALIBRATION_SEED = 0


# ------------------------------------------------------------ pure functions
def holdout_by_agent(windows: Windows, fraction: float = HOLDOUT_FRACTION) -> tuple[Windows, Windows]:
    """Split windows into a fitting part and a held-out part by pedestrian.

    Pedestrians are ordered by their first window; the last ones are held
    out until at least ``fraction`` of the windows are. With one pedestrian,
    its last ``fraction`` of windows are held out.

    Parameters
    ----------
    windows : Windows
    fraction : float
        In ``(0, 1)``.

    Returns
    -------
    fit_part, held_out : Windows
    """
    from toolkit.data.protocols import split_by_agent  # on use (see the module docstring)

    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"holdout_fraction must lie in (0, 1), got {fraction}")
    n = len(windows)
    if n < 2:
        raise ConfigError(f"need at least 2 training windows to hold some out for calibration, got {n}")
    return split_by_agent(windows, n_windows=max(1, int(math.ceil(fraction * n))), order="appearance")


def _check_probabilistic(forecast: Forecast, what: str) -> np.ndarray:
    if forecast.cov is None:
        raise PredictorError(f"{what}: the inner forecast has no covariance or samples to recalibrate")
    return forecast.cov


def fit_variance_scale(
    forecast: Forecast,
    truth: np.ndarray,
    *,
    per_step: bool = False,
    objective: str = "coverage",
    levels: np.ndarray | None = None,
) -> np.ndarray:
    """Covariance factor(s) that calibrate a forecast's 2-D ellipses.

    Parameters
    ----------
    forecast : Forecast
        Of the calibration windows, ``(n, horizon, 2)``, probabilistic.
    truth : ndarray, shape (n, horizon, 2)
    per_step : bool
        One factor per step instead of one for all.
    objective : {"coverage", "likelihood"}
        ``coverage``: minimise the mean absolute calibration error of the
        ellipse coverage over ``levels``; ``likelihood``: the maximum-likelihood
        factor ``mean(d^2) / 2``.
    levels : ndarray, optional
        Default :data:`~toolkit.metrics.calibration.NOMINAL_LEVELS`.

    Returns
    -------
    ndarray, shape (horizon,)
        Factor per step (all equal unless ``per_step``).
    """
    from toolkit.metrics.calibration import NOMINAL_LEVELS  # on use (see the module docstring)
    from toolkit.metrics.coverage import mahalanobis_sq

    _check_probabilistic(forecast, "fit_variance_scale")
    if objective not in ("coverage", "likelihood"):
        raise ConfigError(f"objective must be 'coverage' or 'likelihood', got {objective!r}")
    d2 = mahalanobis_sq(forecast, truth)  # (n, horizon)
    if d2.shape[0] == 0:
        raise ConfigError("no calibration windows to fit a variance scale on")
    lv = NOMINAL_LEVELS if levels is None else np.asarray(levels, dtype=np.float64)
    columns = [d2[:, t] for t in range(d2.shape[1])] if per_step else [d2.reshape(-1)]
    factors = np.array([_best_scale(c, objective, lv) for c in columns])
    return factors if per_step else np.full(d2.shape[1], factors[0])


def _best_scale(d2: np.ndarray, objective: str, levels: np.ndarray) -> float:
    """The factor ``s`` for squared distances ``d2`` (scaled covariance gives ``d2 / s``)."""
    d2 = np.sort(np.maximum(d2, 0.0))
    if objective == "likelihood" or not np.any(d2 > 0):
        return float(max(d2.mean() / 2.0, 1e-12))
    q = -2.0 * np.log1p(-levels)  # chi-square 2 dof quantiles
    # coverage at level p with factor s is F(s q_p), F the empirical CDF of d2; the error is
    # piecewise constant in s, so try a fine logarithmic grid spanning every level's matching factor
    matching = np.quantile(d2, levels) / q
    matching = matching[matching > 0]
    lo, hi = np.log(matching.min() / 2.0), np.log(matching.max() * 2.0)
    grid = np.exp(np.linspace(lo, hi, 4001))
    candidates = np.concatenate([grid, matching])
    covered = np.searchsorted(d2, candidates[:, None] * q[None, :], side="right") / d2.size
    error = np.abs(covered - levels).mean(axis=1)
    best = np.flatnonzero(error <= error.min() + 1e-12)
    # among equally good factors, the geometric middle of the best ones
    return float(np.exp(np.median(np.log(candidates[best]))))


def fit_conformal_scale(
    forecast: Forecast, truth: np.ndarray, *, coverage: float = 0.95, scope: str = "step"
) -> tuple[np.ndarray, dict[str, Any]]:
    """Split-conformal covariance factor(s) from calibration windows.

    Parameters
    ----------
    forecast : Forecast
        Of the calibration windows, probabilistic.
    truth : ndarray, shape (n, horizon, 2)
    coverage : float
        Target ``1 - alpha`` in ``(0, 1)``.
    scope : {"step", "trajectory"}
        ``step``: one threshold per step from that step's scores (coverage per
        step); ``trajectory``: one threshold from each window's largest score
        over its steps (the whole future inside the regions at once).

    Returns
    -------
    factors : ndarray, shape (horizon,)
        ``q / chi2_2^{-1}(coverage)`` per step.
    info : dict
        ``n_calibration``, ``rank`` (the order statistic used), ``threshold``
        (the ``q`` values) and ``guarantee`` (False when there are too few
        windows for the finite-sample guarantee).
    """
    from toolkit.metrics.coverage import mahalanobis_sq  # on use (see the module docstring)

    _check_probabilistic(forecast, "fit_conformal_scale")
    if not 0.0 < coverage < 1.0:
        raise ConfigError(f"coverage must lie in (0, 1), got {coverage}")
    if scope not in ("step", "trajectory"):
        raise ConfigError(f"scope must be 'step' or 'trajectory', got {scope!r}")
    d2 = mahalanobis_sq(forecast, truth)
    n, horizon = d2.shape
    if n == 0:
        raise ConfigError("no calibration windows for conformal calibration")
    rank = int(math.ceil((n + 1) * coverage))
    guarantee = rank <= n
    if not guarantee:
        log.warning(
            "conformal calibration: %d windows are too few for coverage %.3g (need %d); "
            "using the largest score, without the finite-sample guarantee",
            n, coverage, int(math.ceil(coverage / (1 - coverage))),
        )
    idx = min(rank, n) - 1
    chi2_quantile = -2.0 * math.log1p(-coverage)
    if scope == "step":
        threshold = np.sort(d2, axis=0)[idx]
    else:
        threshold = np.full(horizon, np.sort(d2.max(axis=1))[idx])
    factors = np.maximum(threshold / chi2_quantile, 1e-12)
    info = {"n_calibration": n, "rank": rank, "threshold": threshold.tolist(), "guarantee": bool(guarantee)}
    return factors, info


def scale_forecast(forecast: Forecast, factors: np.ndarray) -> Forecast:
    """A forecast with its covariance multiplied by a factor per step (or per window and step).

    Samples (when present) are spread around their mean by ``sqrt(factor)``,
    which multiplies their moment covariance by the factor; the mean is kept.
    A mixture forecast stays a mixture: each component's covariance is
    multiplied by the factor and its mean's offset from the mixture's mean by
    ``sqrt(factor)``, which multiplies the mixture's moment covariance by the
    factor exactly and keeps its mean and weights; its samples are spread by
    ``sqrt(factor)`` around the mixture's mean, so that paths drawn from the
    mixture become paths drawn from the scaled one.
    A joint covariance becomes ``D J D`` with ``D`` the diagonal of
    ``sqrt(factor)`` of each step (both axes): its diagonal blocks are the
    scaled per-step covariances and its correlations are kept.

    Parameters
    ----------
    forecast : Forecast
        Probabilistic, ``n`` windows of ``horizon`` steps.
    factors : ndarray, shape (horizon,) or (n, horizon), or scalar

    Returns
    -------
    Forecast
    """
    cov = _check_probabilistic(forecast, "scale_forecast")
    n = forecast.mean.shape[0]
    raw = np.asarray(factors, dtype=np.float64)
    f = np.broadcast_to(raw, (n, forecast.horizon)) if raw.ndim == 2 else np.broadcast_to(raw, (forecast.horizon,))
    if np.any(~np.isfinite(f)) or np.any(f <= 0):
        raise ValueError(f"covariance factors must be positive and finite, got {f}")
    per_window = f.ndim == 2
    cov_factor = f[:, :, None, None] if per_window else f[None, :, None, None]
    if forecast.mixture is not None and forecast.joint_cov is None:
        return _scale_mixture_forecast(forecast, cov, f if per_window else f[None, :])
    if forecast.samples is not None:
        centre = forecast.samples.mean(axis=1, keepdims=True)
        spread = np.sqrt(f)[:, None, :, None] if per_window else np.sqrt(f)[None, None, :, None]
        samples = centre + spread * (forecast.samples - centre)
        if getattr(forecast, "_derived", False):
            return Forecast(mean=forecast.mean, samples=samples)
        return Forecast(mean=forecast.mean, cov=cov * cov_factor, samples=samples)
    if forecast.joint_cov is not None:
        d = np.repeat(np.sqrt(f), 2, axis=-1)
        if per_window:
            return Forecast(mean=forecast.mean, joint_cov=forecast.joint_cov * d[:, :, None] * d[:, None, :])
        return Forecast(mean=forecast.mean, joint_cov=forecast.joint_cov * d[None, :, None] * d[None, None, :])
    return Forecast(mean=forecast.mean, cov=cov * cov_factor)


# ------------------------------------------------------------------ wrappers
class RecalibratedPredictor(BasePredictor):
    """Base of the recalibration wrappers: fit, calibrate, rescale the inner forecast.

    Parameters
    ----------
    inner : predictor
        Any probabilistic predictor (``fit``/``predict``; ``save``/``load``
        for persistence).
    holdout_fraction : float
        Share of training windows held out by pedestrian when there are no
        validation windows.
    """

    method = "none"
    #: How the method is named in descriptions.
    label = "none"
    probabilistic = True
    #: Whether the evaluator hands it the test windows with their futures (``predict_online``).
    online = False
    #: Fitted arrays saved besides ``factors_`` (float arrays, kept as JSON lists).
    extra_state: tuple[str, ...] = ()

    #: Enters the forecast cache's key (:func:`toolkit.scoring.forecast_cache.predictor_identity`). 2: a mixture
    #: forecast stays a mixture (:func:`scale_forecast`); before, it became its samples spread around their mean.
    forecast_revision = 2

    def __init__(self, inner: Any = None, holdout_fraction: float = HOLDOUT_FRACTION):
        self.inner = inner
        self.holdout_fraction = holdout_fraction

    # ------------------------------------------------------------- params
    def _own_param_names(self) -> list[str]:
        return [p for p in self.param_names() if p != "inner"]

    def get_params(self) -> dict[str, Any]:
        """Own hyper-parameters, the inner predictor's name and its hyper-parameters."""
        inner = self.inner
        get = getattr(inner, "get_params", None)
        return {
            "inner": getattr(inner, "name", type(inner).__name__),
            "inner_params": dict(get()) if callable(get) else {},
            **{k: getattr(self, k) for k in self._own_param_names()},
        }

    def set_params(self, **params: Any) -> RecalibratedPredictor:
        """Set own hyper-parameters; others go to the inner predictor."""
        own = set(self._own_param_names())
        inner_params = {k: v for k, v in params.items() if k not in own and k != "inner"}
        for k in own & set(params):
            setattr(self, k, params[k])
        if "inner" in params:
            self.inner = params["inner"]
        if inner_params:
            self.inner.set_params(**inner_params)
        return self

    # -------------------------------------------------------------- fitting
    def _fit(self, train: Windows, val: Windows | None) -> None:
        if self.inner is None:
            raise ConfigError(f"{self.name}: no inner predictor to recalibrate")
        if val is not None and len(val) > 0:
            self.inner.fit(train, val)
            calibration, source = val, "val"
        else:
            fit_part, calibration = holdout_by_agent(train, self.holdout_fraction)
            self.inner.fit(fit_part, None)
            source = "train-holdout"
        forecast = self.inner.predict(calibration.observed(), calibration.pred_len, seed=CALIBRATION_SEED)
        if isinstance(forecast, Forecast):
            check_forecast(forecast, len(calibration), calibration.pred_len, self._inner_name())
        if not isinstance(forecast, Forecast) or forecast.cov is None:
            raise PredictorError(
                f"{self.name}: inner predictor {getattr(self.inner, 'name', '?')!r} gives no covariance "
                "or samples to recalibrate"
            )
        self.factors_, info = self._calibrate_windows(forecast, calibration)
        self.calibration_info_ = {"source": source, "n_calibration": len(calibration), **info}

    def _calibrate_windows(self, forecast: Forecast, calibration: Windows) -> tuple[np.ndarray, dict[str, Any]]:
        """Calibrate on the calibration windows themselves; default: on their futures only (:meth:`_calibrate`)."""
        return self._calibrate(forecast, calibration.future)

    def _calibrate(self, forecast: Forecast, truth: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        raise NotImplementedError  # pragma: no cover - abstract

    def factors_for(self, horizon: int) -> np.ndarray:
        """Covariance factor per step for a horizon; steps past the calibrated ones reuse the last factor.

        Returns
        -------
        ndarray, shape (horizon,)
        """
        f = np.asarray(self.factors_, dtype=np.float64)
        if horizon <= f.size:
            return f[:horizon]
        return np.concatenate([f, np.full(horizon - f.size, f[-1])])

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        forecast = self.inner.predict(obs, horizon, seed=seed)
        if not isinstance(forecast, Forecast) or forecast.cov is None:
            raise PredictorError(f"{self.name}: inner forecast has no covariance or samples to rescale")
        check_forecast(forecast, len(obs), horizon, self._inner_name())
        return check_forecast(scale_forecast(forecast, self.factors_for(horizon)), len(obs), horizon, self.name)

    def _inner_name(self) -> str:
        """How messages name the inner predictor: ``"<own name>'s inner <inner name>"``."""
        return f"{self.name}'s inner {getattr(self.inner, 'name', type(self.inner).__name__)}"

    def describe_fit(self) -> dict[str, Any]:
        """The fitted factor(s), where they were calibrated, and the inner predictor's own fit."""
        if not getattr(self, "fitted_", False):
            return {}
        f = np.asarray(self.factors_)
        factors: Any = float(f[0]) if np.allclose(f, f[0]) else f.tolist()
        inner_describe = getattr(self.inner, "describe_fit", None)
        return {
            "method": self.method,
            "factor": factors,
            **to_jsonable(self.calibration_info_),
            "inner": dict(inner_describe()) if callable(inner_describe) else {},
        }

    # ---------------------------------------------------------- persistence
    def _init_params(self) -> dict[str, Any]:
        """Own parameters only: the inner predictor is saved in ``inner/`` and loaded from there."""
        return {k: getattr(self, k) for k in self._own_param_names()}

    def _save_state(self, directory: Path) -> dict[str, Any]:
        """Write the inner predictor in ``inner/``; keep its class and the fitted factors."""
        save_inner = getattr(self.inner, "save", None)
        if not callable(save_inner):
            raise ConfigError(f"{self.name}: the inner predictor has no save method")
        save_inner(directory / "inner")
        state: dict[str, Any] = {}
        if getattr(self, "fitted_", False):
            state = {"factors_": np.asarray(self.factors_).tolist(), "calibration_info_": self.calibration_info_}
            state.update({k: np.asarray(getattr(self, k)).tolist() for k in self.extra_state})
        return {"inner_class": class_path(type(self.inner)), "state": state}

    def _load_state(self, directory: Path, state: dict[str, Any]) -> None:
        """Load the inner predictor (its class must be importable) and the fitted factors."""
        self.inner = import_class(state["inner_class"]).load(directory / "inner")
        fitted = state.get("state") or {}
        if fitted:
            self.factors_ = np.asarray(fitted["factors_"], dtype=np.float64)
            self.calibration_info_ = fitted["calibration_info_"]
            for k in self.extra_state:
                setattr(self, k, np.asarray(fitted[k], dtype=np.float64))
            self.fitted_ = True  # also for files written before the header said "fitted"

    def __repr__(self) -> str:
        own = ", ".join(f"{k}={getattr(self, k)!r}" for k in self._own_param_names())
        return f"{type(self).__name__}(inner={self.inner!r}, {own})"


class VarianceScaling(RecalibratedPredictor):
    """Variance scaling: the inner covariance times a factor fitted on calibration windows.

    Parameters
    ----------
    inner : predictor
    per_step : bool
        One factor per horizon step instead of one for all.
    objective : {"coverage", "likelihood"}
        See :func:`fit_variance_scale`.
    holdout_fraction : float
    """

    method = "scale"
    label = "variance scaling"

    def __init__(
        self, inner: Any = None, per_step: bool = False, objective: str = "coverage",
        holdout_fraction: float = HOLDOUT_FRACTION,
    ):
        super().__init__(inner, holdout_fraction)
        self.per_step = per_step
        self.objective = objective

    def _calibrate(self, forecast: Forecast, truth: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        factors = fit_variance_scale(forecast, truth, per_step=bool(self.per_step), objective=self.objective)
        return factors, {}


class ConformalRegions(RecalibratedPredictor):
    """Split-conformal regions: inner ellipses rescaled to a calibrated threshold (see the module docstring).

    Parameters
    ----------
    inner : predictor
    coverage : float
        Target coverage ``1 - alpha`` of the regions.
    scope : {"step", "trajectory"}
        See :func:`fit_conformal_scale`.
    holdout_fraction : float
    """

    method = "conformal"
    label = "split-conformal regions"

    def __init__(
        self, inner: Any = None, coverage: float = 0.95, scope: str = "step",
        holdout_fraction: float = HOLDOUT_FRACTION,
    ):
        super().__init__(inner, holdout_fraction)
        self.coverage = coverage
        self.scope = scope

    def _calibrate(self, forecast: Forecast, truth: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        return fit_conformal_scale(forecast, truth, coverage=float(self.coverage), scope=self.scope)


def mean_observed_speed(windows: Windows) -> np.ndarray:
    """Mean speed (m/s) over the observed steps of each window.

    Parameters
    ----------
    windows : Windows
        Observed positions ``(n, obs_len, 2)``, ``obs_len >= 2``.

    Returns
    -------
    ndarray, shape (n,)
    """
    return observed_speed(windows.obs, windows.dt)


def min_bin_windows(coverage: float) -> int:
    """Fewest calibration windows for the conformal guarantee at ``coverage``: ``ceil(coverage / (1 - coverage))``."""
    return int(math.ceil(coverage / (1.0 - coverage) - 1e-9))


def _extend_steps(table: np.ndarray, horizon: int) -> np.ndarray:
    """The last axis of ``table`` cut or extended (repeating its last column) to ``horizon``."""
    if horizon <= table.shape[-1]:
        return table[..., :horizon]
    extra = np.repeat(table[..., -1:], horizon - table.shape[-1], axis=-1)
    return np.concatenate([table, extra], axis=-1)


class AdaptiveConformalRegions(RecalibratedPredictor):
    """Adaptive conformal regions: split conformal on validation windows, then ACI on the test stream.

    Fitting is that of ``+conformal`` (``scope="step"``): the inner predictor
    is fitted, the calibration windows' squared Mahalanobis distances per step
    give the starting thresholds. :meth:`predict` (what an offline caller
    gets) uses those thresholds alone, so without truths it is ``+conformal``.
    :meth:`predict_online`, which the evaluator calls for this wrapper, takes
    the test windows *with* their futures, forecasts them with the inner
    predictor from their observed steps, and runs per-step ACI over them in
    time order with delayed feedback (:mod:`toolkit.predictors.online`): a
    window's truth updates the thresholds only once its last future frame lies
    at or before the last observed frame of the window forecast, so no
    forecast depends on a truth that lies in its own future.

    Score: the squared Mahalanobis distance of the truth under the step's
    2x2 covariance, for sample forecasts too (under their moment covariance):
    the samples are spread by ``sqrt(factor)``, which scales that covariance
    exactly, so the leaderboard's ellipse coverage is what ACI steers.

    Parameters
    ----------
    inner : predictor
        Probabilistic.
    coverage : float
        Target coverage ``1 - alpha`` of the regions.
    gamma : float
        ACI learning rate in ``(0, 1)``; default
        :data:`~toolkit.predictors.online.DEFAULT_GAMMA` (see there why).
    window : int or None
        Scores known at once per step, at least :func:`min_bin_windows` (19
        at 95 %); default :data:`~toolkit.predictors.online.DEFAULT_WINDOW`
        (100; see there why); ``None``: every calibration score. A test score replaces the
        oldest known one as it arrives, so a smaller window lets the test
        stream's scores take over sooner (after ``window`` windows) than
        thousands of validation scores would (see
        :func:`~toolkit.predictors.online.initial_known_scores`).
    update : {"window", "frame"}
        When ACI steps: once per released window (default), or once per frame
        at which feedback arrives, by the share of that frame's windows that
        missed (see :func:`~toolkit.predictors.online.delayed_aci_thresholds`;
        on busy scenes the per-window steps lose misses to the clip at 0).
    holdout_fraction : float
    """

    method = "aci"
    label = "adaptive conformal regions (start: split conformal on validation windows; online ACI on the test stream)"
    online = True
    extra_state = ("calibration_scores_",)

    def __init__(
        self, inner: Any = None, coverage: float = 0.95, gamma: float = DEFAULT_GAMMA,
        window: int | None = DEFAULT_WINDOW, holdout_fraction: float = HOLDOUT_FRACTION, update: str = "window",
    ):
        super().__init__(inner, holdout_fraction)
        self.coverage = coverage
        self.gamma = gamma
        self.window = window
        self.update = update

    def _check_params(self) -> None:
        check_learning_rate(self.gamma)
        check_update(self.update)
        if self.window is not None:
            least = min_bin_windows(float(self.coverage))
            if isinstance(self.window, bool) or not isinstance(self.window, (int, np.integer)) or self.window < least:
                raise ConfigError(f"window (scores known at once) must be an integer >= {least} for coverage "
                                  f"{self.coverage}, got {self.window!r}")

    def _fit(self, train: Windows, val: Windows | None) -> None:
        self._check_params()
        super()._fit(train, val)

    def _calibrate(self, forecast: Forecast, truth: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        factors, info = fit_conformal_scale(forecast, truth, coverage=float(self.coverage), scope="step")
        from toolkit.metrics.coverage import mahalanobis_sq  # on use (see the module docstring)

        self.calibration_scores_ = mahalanobis_sq(forecast, truth)
        return factors, {**info, "gamma": float(self.gamma), "window": self.window, "update": self.update}

    def check_stream(self, test: Windows) -> None:
        """Refuse, before any work, a learning rate outside ``(0, 1)`` or a stream on which no feedback arrives.

        Raises
        ------
        ConfigError
            ``gamma`` outside ``(0, 1)``; test windows without futures; or no
            window whose truth is known before the last forecast of its file
            (fewer windows than the feedback delay: ACI would never update).
        """
        self._check_params()
        if test.future is None:
            raise ConfigError(f"{self.name}: online recalibration needs the test windows with their futures")
        if len(test) and stream_schedule(test).n_with_feedback() == 0:
            raise ConfigError(
                f"{self.name}: none of the {len(test)} test windows has its truth known before the last forecast "
                f"(a window's feedback arrives {test.pred_len} steps after it is forecast): ACI could never update"
            )

    def predict_online(self, test: Windows, horizon: int, *, seed: int = 0) -> Forecast:
        """Forecast test windows in time order, learning from their delayed truths (see the class docstring).

        Parameters
        ----------
        test : Windows
            Test windows with their futures ``(n, pred_len, 2)``, ``pred_len >= horizon``;
            the inner predictor sees only their observed steps.
        horizon : int
        seed : int

        Returns
        -------
        Forecast
            The inner forecast, covariances scaled per window and step so that
            the ellipse of level ``coverage`` is the window's ACI threshold.
        """
        if not getattr(self, "fitted_", False):
            raise NotFittedError(f"{self.name}: predict_online called before fit")
        self.check_stream(test)
        if not 1 <= horizon <= test.pred_len:
            raise ConfigError(f"{self.name}: horizon must lie in [1, {test.pred_len}] (the test futures), "
                              f"got {horizon}")
        forecast = self.inner.predict(test.observed(), int(horizon), seed=int(seed))
        if not isinstance(forecast, Forecast) or forecast.cov is None:
            raise PredictorError(f"{self.name}: inner forecast has no covariance or samples to rescale")
        from toolkit.metrics.coverage import mahalanobis_sq  # on use (see the module docstring)

        scores = mahalanobis_sq(forecast, test.future[:, :horizon])
        calibration = _extend_steps(np.asarray(self.calibration_scores_, dtype=np.float64), int(horizon))
        schedule = stream_schedule(test)
        thresholds, alphas = delayed_aci_thresholds(
            scores, calibration, schedule, coverage=float(self.coverage), gamma=float(self.gamma),
            window=None if self.window is None else int(self.window), update=str(self.update))
        chi2_quantile = -2.0 * math.log1p(-float(self.coverage))
        last = int(schedule.forecast_order()[-1])
        self.stream_info_ = {
            "n_stream": len(test), "final_alpha": alphas[last].tolist(), "final_threshold": thresholds[last].tolist(),
        }
        return scale_forecast(forecast, np.maximum(thresholds / chi2_quantile, 1e-12))

    def describe_fit(self) -> dict[str, Any]:
        """That of ``+conformal``, plus the last stream's final ``alpha_t`` and thresholds per step."""
        out = super().describe_fit()
        if out and getattr(self, "stream_info_", None):
            out["stream"] = to_jsonable(self.stream_info_)
        return out


class SpeedConformalRegions(RecalibratedPredictor):
    """Mondrian split-conformal regions: one threshold per step and observed-speed bin.

    The calibration windows are cut into :attr:`n_bins` bins at the
    quantiles of their mean observed speed (:func:`mean_observed_speed`);
    each bin gets its split-conformal thresholds per step from its own
    windows (as ``+conformal``, ``scope="step"``). A test window's bin is that
    of its own mean observed speed (no truth needed: this wrapper is offline).
    A bin with fewer than :func:`min_bin_windows` calibration windows (19 for
    95 %) falls back to the pooled thresholds. Guarantee: coverage at least
    ``coverage`` within each bin (not only on average) when calibration and
    test windows of the bin are exchangeable.

    Parameters
    ----------
    inner : predictor
    coverage : float
    n_bins : int
        Speed bins; default 3 (slow, medium, fast): with ~10^3 validation
        windows each bin keeps ~300, far above the 19 the guarantee needs,
        while ETH/UCY's error grows mostly between standing, walking and
        hurrying pedestrians.
    holdout_fraction : float
    """

    method = "conformal-speed"
    label = "split-conformal regions per observed-speed bin (Mondrian)"
    extra_state = ("speed_edges_", "bin_factors_")

    def __init__(
        self, inner: Any = None, coverage: float = 0.95, n_bins: int = 3, holdout_fraction: float = HOLDOUT_FRACTION,
    ):
        super().__init__(inner, holdout_fraction)
        self.coverage = coverage
        self.n_bins = n_bins

    def _calibrate_windows(self, forecast: Forecast, calibration: Windows) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(self.n_bins, bool) or not isinstance(self.n_bins, (int, np.integer)) or self.n_bins < 1:
            raise ConfigError(f"n_bins must be an integer >= 1, got {self.n_bins!r}")
        coverage = float(self.coverage)
        pooled, info = fit_conformal_scale(forecast, calibration.future, coverage=coverage, scope="step")
        speeds = mean_observed_speed(calibration)
        edges = np.quantile(speeds, np.arange(1, int(self.n_bins)) / int(self.n_bins))
        bins = np.searchsorted(edges, speeds, side="right")
        minimum = min_bin_windows(coverage)
        table = np.empty((int(self.n_bins), pooled.size))
        counts, fallback = [], []
        for b in range(int(self.n_bins)):
            mine = np.flatnonzero(bins == b)
            counts.append(int(mine.size))
            if mine.size >= minimum:
                table[b], _ = fit_conformal_scale(
                    _take(forecast, mine), calibration.future[mine], coverage=coverage, scope="step")
            else:
                table[b] = pooled
                fallback.append(b)
        self.speed_edges_ = edges
        self.bin_factors_ = table
        return pooled, {**info, "speed_edges": edges.tolist(), "bin_windows": counts, "pooled_bins": fallback}

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        forecast = self.inner.predict(obs, horizon, seed=seed)
        if not isinstance(forecast, Forecast) or forecast.cov is None:
            raise PredictorError(f"{self.name}: inner forecast has no covariance or samples to rescale")
        bins = np.searchsorted(np.asarray(self.speed_edges_, dtype=np.float64), mean_observed_speed(obs), side="right")
        table = _extend_steps(np.asarray(self.bin_factors_, dtype=np.float64), horizon)
        return scale_forecast(forecast, table[bins])


def _scale_mixture_forecast(forecast: Forecast, cov: np.ndarray, f: np.ndarray) -> Forecast:
    """:func:`scale_forecast` of a mixture forecast; ``f`` of shape (n or 1, horizon)."""
    mix = forecast.mixture
    centre, _ = mix.moments()  # (n, horizon, 2)
    root = np.sqrt(f)
    means = centre[:, None] + root[:, None, :, None] * (mix.means - centre[:, None])
    mixture = GaussianMixture(means, mix.covs * f[:, None, :, None, None], mix.weights)
    samples = None
    if forecast.samples is not None:
        samples = centre[:, None] + root[:, None, :, None] * (forecast.samples - centre[:, None])
    return Forecast(mean=forecast.mean, cov=cov * f[:, :, None, None], samples=samples, mixture=mixture)


def _take(forecast: Forecast, index: np.ndarray) -> Forecast:
    """The forecast of the windows selected by ``index`` (its covariance only: what calibration reads)."""
    return Forecast(mean=forecast.mean[index], cov=forecast.cov[index])


#: Recalibration wrappers by method (every method of :data:`METHODS` but ``none``).
RECALIBRATORS: dict[str, type[RecalibratedPredictor]] = {
    "scale": VarianceScaling, "conformal": ConformalRegions, "conformal-speed": SpeedConformalRegions,
    "aci": AdaptiveConformalRegions,
}


def wrap_predictor(inner: Any, method: str, **params: Any) -> Any:
    """The inner predictor wrapped by a recalibration method (``none``: the predictor itself).

    The wrapper's ``name`` is ``"<inner name>+<method>"``.

    Raises
    ------
    ConfigError
        Unknown method.
    """
    if method == "none":
        return inner
    if method not in RECALIBRATORS:
        raise ConfigError(f"unknown recalibration {method!r}; known: {', '.join(METHODS)}")
    wrapper = RECALIBRATORS[method](inner=inner, **params)
    wrapper.name = f"{getattr(inner, 'name', type(inner).__name__)}+{method}"
    return wrapper
