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
from toolkit.errors import ConfigError, PredictorError
from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor, check_forecast, class_path, import_class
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
    """A forecast with its covariance multiplied by a factor per step.

    Samples (when present) are spread around their mean by ``sqrt(factor)``,
    which multiplies their moment covariance by the factor; the mean is kept.
    A joint covariance becomes ``D J D`` with ``D`` the diagonal of
    ``sqrt(factor)`` of each step (both axes): its diagonal blocks are the
    scaled per-step covariances and its correlations are kept.

    Parameters
    ----------
    forecast : Forecast
        Probabilistic, ``horizon`` steps.
    factors : ndarray, shape (horizon,) or scalar

    Returns
    -------
    Forecast
    """
    cov = _check_probabilistic(forecast, "scale_forecast")
    f = np.broadcast_to(np.asarray(factors, dtype=np.float64), (forecast.horizon,))
    if np.any(~np.isfinite(f)) or np.any(f <= 0):
        raise ValueError(f"covariance factors must be positive and finite, got {f}")
    if forecast.samples is not None:
        centre = forecast.samples.mean(axis=1, keepdims=True)
        samples = centre + np.sqrt(f)[None, None, :, None] * (forecast.samples - centre)
        if getattr(forecast, "_derived", False):
            return Forecast(mean=forecast.mean, samples=samples)
        return Forecast(mean=forecast.mean, cov=cov * f[None, :, None, None], samples=samples)
    if forecast.joint_cov is not None:
        d = np.repeat(np.sqrt(f), 2)
        return Forecast(mean=forecast.mean, joint_cov=forecast.joint_cov * d[None, :, None] * d[None, None, :])
    return Forecast(mean=forecast.mean, cov=cov * f[None, :, None, None])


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
        self.factors_, info = self._calibrate(forecast, calibration.future)
        self.calibration_info_ = {"source": source, "n_calibration": len(calibration), **info}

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
        return {"inner_class": class_path(type(self.inner)), "state": state}

    def _load_state(self, directory: Path, state: dict[str, Any]) -> None:
        """Load the inner predictor (its class must be importable) and the fitted factors."""
        self.inner = import_class(state["inner_class"]).load(directory / "inner")
        fitted = state.get("state") or {}
        if fitted:
            self.factors_ = np.asarray(fitted["factors_"], dtype=np.float64)
            self.calibration_info_ = fitted["calibration_info_"]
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


#: Recalibration wrappers by method (every method of :data:`METHODS` but ``none``).
RECALIBRATORS: dict[str, type[RecalibratedPredictor]] = {"scale": VarianceScaling, "conformal": ConformalRegions}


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
