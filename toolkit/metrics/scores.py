"""Proper scores and sharpness of probabilistic forecasts.

Every metric takes ``(forecast, truth)`` and returns per-window values of
shape ``(n,)``; the score of a window is the mean over its ``horizon`` steps.
Lower is better for every score here.

Gaussian view (uses ``forecast.cov``; for sample forecasts the moment-matched
Gaussian of their samples):

* :func:`gaussian_nll` -- bivariate Gaussian negative log-likelihood (nats).
* :func:`crps_gaussian` -- per-axis CRPS in closed form (metres); sample
  forecasts are scored on their own samples instead (see :func:`crps_axis`).

Mixture view (the forecast's own density, where it has one):

* :func:`mixture_nll` -- negative log-likelihood under the forecast's exact
  density per step: the marginal Gaussian mixture of a mixture forecast
  (:class:`toolkit.mixture.GaussianMixture`), the Gaussian of a Gaussian
  forecast; empty for a sample forecast without components.
* :func:`mode_count`, :func:`mode_entropy` -- the mixture's modes (weights of
  at least :data:`toolkit.mixture.MODE_WEIGHT_FLOOR`) and the entropy of its
  weights; one mode and zero for a Gaussian forecast.

Sample view:

* :func:`kde_nll` -- negative log-likelihood under a kernel density estimate
  of the samples, in the convention of the trajectory-forecasting literature.
* :func:`energy_score` -- the multivariate CRPS of the 2-D position per step.

Sharpness (needs no truth, takes it only for the common signature):

* :func:`sharpness` -- ``sqrt(det cov)`` per step (m^2).
* :func:`std_axis` -- the standard deviation along one axis (m).

Samples of Gaussian forecasts
-----------------------------
Metrics that need samples draw them from a Gaussian forecast with fixed seeds
(:data:`SAMPLE_SEED`), so that a run is reproducible:

* :func:`kde_nll` draws :data:`KDE_SAMPLES` (2000) samples per step as
  ``mean + L z`` where ``L`` is the Cholesky factor of the covariance and
  ``z`` one set of standard-normal draws per step shared by all windows
  (common random numbers). Scott's bandwidth makes the kernel density
  estimate affine-equivariant, so the density of each window is that of the
  shared standard-normal cloud at the whitened truth, divided by ``det L``;
  the value equals :class:`scipy.stats.gaussian_kde` on those samples exactly,
  at the cost of one density evaluation per window instead of 2000 draws.
* every other metric that needs samples (energy score, sample coverage
  curves, best-of-K) draws :data:`SAMPLE_METRIC_SAMPLES` independent samples
  per window through the sample engine :mod:`toolkit.metrics._sampling`
  (:func:`iter_sample_chunks`: chunks of :data:`SAMPLE_CHUNK` windows, chunk
  ``i`` with the seed ``SeedSequence([seed, i])``); these metrics share one
  pass over the same draws (:func:`~toolkit.metrics._sampling.sample_statistics`).

Sample forecasts use their own samples: all of them for the KDE NLL and the
CRPS, the first :data:`SAMPLE_METRIC_SAMPLES` for the others.

The sampling constants and :func:`iter_sample_chunks`, :func:`chunk_seed`
(:mod:`toolkit.metrics._sampling`) and :func:`gaussian_kde_logpdf`
(:mod:`toolkit.metrics._kde`) are re-exported here, where they have always
been importable.
"""

from __future__ import annotations

import math

import numpy as np

from toolkit import gaussian
from toolkit.forecast import Forecast
from toolkit.metrics._checks import check_truth, require_cov
from toolkit.metrics._kde import KDE_VARIANCE_FLOOR, gaussian_kde_logpdf
from toolkit.metrics._sampling import (
    MEMO,
    SAMPLE_CHUNK,
    SAMPLE_METRIC_SAMPLES,
    SAMPLE_SEED,
    chunk_seed,
    energy_from_samples,
    iter_sample_chunks,
    sample_statistics,
    shared_k,
    window_blocks,
)

__all__ = [
    "KDE_SAMPLES",
    "KDE_LOG_DENSITY_FLOOR",
    "SAMPLE_METRIC_SAMPLES",
    "SAMPLE_SEED",
    "SAMPLE_CHUNK",
    "gaussian_nll",
    "gaussian_nll_per_step",
    "crps_gaussian",
    "crps_ensemble",
    "crps_axis",
    "crps_x",
    "crps_y",
    "kde_nll",
    "kde_clipped_share",
    "mixture_nll",
    "mode_count",
    "mode_entropy",
    "kde_log_density_per_step",
    "gaussian_kde_logpdf",
    "energy_score",
    "energy_score_per_step",
    "sharpness",
    "std_axis",
    "std_x",
    "std_y",
    "iter_sample_chunks",
    "chunk_seed",
]

#: Samples drawn per step from a Gaussian forecast for :func:`kde_nll` (the literature's count).
KDE_SAMPLES = 2000
#: Lower clip of the log-density per step in :func:`kde_nll` (the literature's convention).
KDE_LOG_DENSITY_FLOOR = -20.0


# ------------------------------------------------------------- Gaussian view
def gaussian_nll_per_step(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Negative log-likelihood of the truth under ``N(mean, cov)`` per step (nats).

    ``log(2 pi) + log(det cov) / 2 + d^2 / 2`` with ``d^2`` the squared
    Mahalanobis distance; covariances are regularised as in
    :func:`toolkit.gaussian.regularised_terms` (see
    :func:`toolkit.gaussian.neg_log_density`).

    Returns
    -------
    ndarray, shape (n, horizon)
    """
    cov = require_cov(forecast)
    truth = check_truth(forecast, truth)
    return gaussian.neg_log_density(truth - forecast.mean, cov)


def gaussian_nll(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Bivariate Gaussian negative log-likelihood averaged over steps, shape ``(n,)``, nats."""
    return gaussian_nll_per_step(forecast, truth).mean(axis=1)


def _crps_normal(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray) -> np.ndarray:
    # imported where it is used: listing predictors (every toolkit import) does not load scipy
    from scipy.special import erf

    sigma = np.maximum(sigma, math.sqrt(gaussian.VARIANCE_FLOOR))
    z = (y - mu) / sigma
    pdf = np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
    cdf = 0.5 * (1.0 + erf(z / math.sqrt(2.0)))
    return sigma * (z * (2.0 * cdf - 1.0) + 2.0 * pdf - 1.0 / math.sqrt(math.pi))


def crps_gaussian(forecast: Forecast, truth: np.ndarray, axis: int) -> np.ndarray:
    """CRPS of the Gaussian marginal along one axis, per step, in closed form.

    ``sigma * (z (2 Phi(z) - 1) + 2 phi(z) - 1 / sqrt(pi))`` with
    ``z = (y - mu) / sigma``.

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)
    axis : int
        0 for x, 1 for y.

    Returns
    -------
    ndarray, shape (n, horizon)
        Metres.
    """
    truth = check_truth(forecast, truth)
    sigma = gaussian.marginal_std(require_cov(forecast), axis)
    return _crps_normal(forecast.mean[..., axis], sigma, truth[..., axis])


def crps_ensemble(samples: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fair (unbiased) CRPS estimate of a 1-D ensemble.

    ``mean_i |x_i - y| - sum_{i,j} |x_i - x_j| / (2 m (m - 1))``, computed by
    sorting; with one member (``m = 1``) the second term is zero.

    Parameters
    ----------
    samples : ndarray, shape (..., m)
    y : ndarray, shape (...)

    Returns
    -------
    ndarray, shape (...)
    """
    samples = np.asarray(samples, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    m = samples.shape[-1]
    lead = np.broadcast_shapes(samples.shape[:-1], y.shape)
    if len(lead) == 0 or samples.shape[:-1] != lead or y.shape != lead:
        return _crps_ensemble(samples, y)
    # each ensemble on its own, over the first axis in blocks that stay in the processor's cache: the same
    # sums in the same order as over the whole array
    out = np.empty(lead)
    per_block = max(1, _CRPS_BLOCK // max(m * math.prod(lead[1:]), 1))
    for sl in window_blocks(lead[0], per_block):
        out[sl] = _crps_ensemble(samples[sl], y[sl])
    return out


#: Ensemble members scored at once by :func:`crps_ensemble` (of the same windows' steps).
_CRPS_BLOCK = 1 << 16


def _crps_ensemble(samples: np.ndarray, y: np.ndarray) -> np.ndarray:
    m = samples.shape[-1]
    first = np.abs(samples - y[..., None]).mean(axis=-1)
    if m < 2:
        return first
    ordered = np.sort(samples, axis=-1)
    weights = 2.0 * np.arange(1, m + 1) - m - 1.0
    pair_sum = 2.0 * (ordered * weights).sum(axis=-1)  # sum over i, j of |x_i - x_j|
    return first - pair_sum / (2.0 * m * (m - 1))


def crps_axis(forecast: Forecast, truth: np.ndarray, axis: int) -> np.ndarray:
    """Per-axis CRPS averaged over steps, shape ``(n,)``, metres.

    Gaussian forecasts: closed form (:func:`crps_gaussian`). Sample
    forecasts are scored on all their samples (:func:`crps_ensemble`, the fair
    estimator), so that a non-Gaussian forecast is judged as it is.
    """
    truth = check_truth(forecast, truth)
    if forecast.samples is not None:
        x = np.moveaxis(forecast.samples[..., axis], 1, -1)  # (n, horizon, m)
        return crps_ensemble(x, truth[..., axis]).mean(axis=1)
    return crps_gaussian(forecast, truth, axis).mean(axis=1)


def crps_x(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """CRPS along x averaged over steps, shape ``(n,)``, metres."""
    return crps_axis(forecast, truth, 0)


def crps_y(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """CRPS along y averaged over steps, shape ``(n,)``, metres."""
    return crps_axis(forecast, truth, 1)


# ------------------------------------------------------------------ sharpness
def sharpness(forecast: Forecast, truth: np.ndarray | None = None) -> np.ndarray:
    """Mean over steps of ``sqrt(det cov)``, shape ``(n,)``, m^2.

    Proportional to the area of every central ellipse (the 95 % ellipse has
    area ``pi * 5.99 * sqrt(det cov)``). ``truth`` is not used.
    """
    det = gaussian.det_2x2(require_cov(forecast))
    return np.sqrt(np.clip(det, 0.0, None)).mean(axis=1)


def std_axis(forecast: Forecast, axis: int) -> np.ndarray:
    """Mean over steps of the standard deviation along one axis, shape ``(n,)``, metres."""
    return gaussian.marginal_std(require_cov(forecast), axis).mean(axis=1)


def std_x(forecast: Forecast, truth: np.ndarray | None = None) -> np.ndarray:
    """Mean standard deviation along x, shape ``(n,)``, metres (``truth`` not used)."""
    return std_axis(forecast, 0)


def std_y(forecast: Forecast, truth: np.ndarray | None = None) -> np.ndarray:
    """Mean standard deviation along y, shape ``(n,)``, metres (``truth`` not used)."""
    return std_axis(forecast, 1)


# ------------------------------------------------------------- mixture view
def _is_gaussian(forecast: Forecast) -> bool:
    """A Gaussian forecast (a covariance and no samples): its density is ``N(mean, cov)`` per step."""
    return forecast.samples is None and forecast.cov is not None


def mixture_nll(forecast: Forecast, truth: np.ndarray) -> np.ndarray | None:
    """Negative log-likelihood under the forecast's exact density per step, mean over steps, ``(n,)``, nats.

    A mixture forecast: ``-log sum_k w_k N(y_t; mu_kt, S_kt)`` of its
    components (:meth:`toolkit.mixture.GaussianMixture.log_density_per_step`),
    not of the Gaussian fitted to its moments (:func:`gaussian_nll`); a
    Gaussian forecast: :func:`gaussian_nll` (its density is that Gaussian).
    ``None`` for a sample forecast without components, which has no density.
    """
    truth = check_truth(forecast, truth)
    if forecast.mixture is not None:
        return -forecast.mixture.log_density_per_step(truth).mean(axis=1)
    if _is_gaussian(forecast):
        return gaussian_nll(forecast, truth)
    return None


def mode_count(forecast: Forecast, truth: np.ndarray | None = None) -> np.ndarray | None:
    """Modes of a mixture forecast per window: components of weight >= ``MODE_WEIGHT_FLOOR``, ``(n,)``.

    1 for a Gaussian forecast; ``None`` for a sample forecast without components.
    """
    if forecast.mixture is not None:
        return forecast.mixture.mode_count()
    return np.ones(forecast.n) if _is_gaussian(forecast) else None


def mode_entropy(forecast: Forecast, truth: np.ndarray | None = None) -> np.ndarray | None:
    """Entropy of a mixture forecast's weights per window, ``(n,)``, nats (log K for K equal weights).

    0 for a Gaussian forecast; ``None`` for a sample forecast without components.
    """
    if forecast.mixture is not None:
        return forecast.mixture.weight_entropy()
    return np.zeros(forecast.n) if _is_gaussian(forecast) else None


# ---------------------------------------------------------------------- KDE
#: Samples of a sample forecast whose per-step KDEs are made at once: the windows of about 2^16 samples, whose
#: moments, whitened copies and kernel sums stay in the processor's cache (2.4 times faster than 4 million;
#: each window's KDE is its own, so the numbers are the same).
KDE_SAMPLE_BLOCK = 1 << 16


def kde_log_density_per_step(
    forecast: Forecast, truth: np.ndarray, n_samples: int = KDE_SAMPLES, seed: int = SAMPLE_SEED
) -> np.ndarray:
    """Log-density of the truth under a KDE of the forecast's samples, per step (unclipped).

    Sample forecasts: a KDE of all their samples at each step. Gaussian
    forecasts: a KDE of ``n_samples`` samples per step, ``mean + L z`` with
    one set of standard-normal draws ``z`` per step shared by all windows
    (seed ``seed``), evaluated exactly through the affine equivariance of
    Scott's bandwidth (see the module docstring).

    The result is kept for the same live ``(forecast, truth)`` objects (see
    :class:`toolkit._memo.IdentityMemo`), so :func:`kde_nll` and
    :func:`kde_clipped_share` share one computation; treat it as read-only.

    Returns
    -------
    ndarray, shape (n, horizon)
    """
    return MEMO.get((forecast, truth), ("kde", int(n_samples), int(seed)),
                    lambda: _kde_log_density_per_step(forecast, truth, n_samples, seed))


def _kde_log_density_per_step(forecast: Forecast, truth: np.ndarray, n_samples: int, seed: int) -> np.ndarray:
    truth = check_truth(forecast, truth)
    n, horizon = forecast.n, forecast.horizon
    out = np.empty((n, horizon))
    if forecast.samples is not None:
        samples = forecast.samples
        m = samples.shape[1]
        per_chunk = max(1, int(KDE_SAMPLE_BLOCK // max(m * horizon, 1)))
        for start in range(0, n, per_chunk):
            sl = slice(start, min(start + per_chunk, n))
            s = np.moveaxis(samples[sl], 1, 2)  # (c, horizon, m, 2)
            out[sl] = gaussian_kde_logpdf(s, truth[sl][:, :, None, :], dtype=np.float32)[..., 0]
        return out
    cov = require_cov(forecast)
    if n_samples < 2:
        raise ValueError(f"n_samples must be >= 2 for a kernel density estimate, got {n_samples}")
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((horizon, n_samples, 2))
    l11, l21, l22 = gaussian.floored_cholesky(gaussian.add_to_diagonal(cov, KDE_VARIANCE_FLOOR))
    w = np.stack(gaussian.whiten(truth - forecast.mean, l11, l21, l22), axis=-1)  # (n, horizon, 2) whitened truth
    per_chunk = max(1, int(4_000_000 // n_samples))
    for t in range(horizon):
        for start in range(0, n, per_chunk):
            sl = slice(start, min(start + per_chunk, n))
            out[sl, t] = gaussian_kde_logpdf(z[t], w[sl, t], dtype=np.float32)
    return out - np.log(l11 * l22)


def kde_nll(
    forecast: Forecast,
    truth: np.ndarray,
    n_samples: int = KDE_SAMPLES,
    seed: int = SAMPLE_SEED,
    floor: float = KDE_LOG_DENSITY_FLOOR,
) -> np.ndarray:
    """KDE negative log-likelihood per window, shape ``(n,)``, nats.

    The convention of the literature: at each step, a Gaussian KDE (Scott's
    bandwidth, as ``scipy.stats.gaussian_kde``) of the forecast's samples, its
    log-density at the truth clipped below at ``floor`` (-20), averaged over
    steps, negated. Gaussian forecasts are sampled (``n_samples``, default
    2000, seed ``seed``; see :func:`kde_log_density_per_step`).
    """
    log_density = kde_log_density_per_step(forecast, truth, n_samples, seed)
    return -np.maximum(log_density, floor).mean(axis=1)


def kde_clipped_share(
    forecast: Forecast,
    truth: np.ndarray,
    n_samples: int = KDE_SAMPLES,
    seed: int = SAMPLE_SEED,
    floor: float = KDE_LOG_DENSITY_FLOOR,
) -> np.ndarray:
    """Share of each window's steps whose KDE log-density falls below ``floor``, shape ``(n,)``, in [0, 1].

    The steps :func:`kde_nll` clips: where it is large, KDE-NLL says more
    about the clip than about the forecast (samples so concentrated that the
    truth lies outside their kernel's reach). Same KDE as :func:`kde_nll`.
    """
    log_density = kde_log_density_per_step(forecast, truth, n_samples, seed)
    return (log_density < floor).mean(axis=1)


# -------------------------------------------------------------- energy score
def energy_score_per_step(
    forecast: Forecast, truth: np.ndarray, n_samples: int = SAMPLE_METRIC_SAMPLES, seed: int = SAMPLE_SEED
) -> np.ndarray:
    """Energy score of the 2-D position per step, fair estimator, shape ``(n, horizon)``, metres.

    ``ES = mean_i ||x_i - y|| - sum_{i != j} ||x_i - x_j|| / (2 m (m - 1))``
    over the first ``n_samples`` samples (draws of a Gaussian forecast, see
    :func:`iter_sample_chunks`). The fair form is an unbiased estimate of the
    energy score of the distribution the samples come from, whatever ``m``.
    Steps are scored separately (a Gaussian forecast specifies no dependence
    between steps).
    """
    truth = check_truth(forecast, truth)
    out = np.empty((forecast.n, forecast.horizon))
    for sl, samples, y in iter_sample_chunks(forecast, truth, n_samples, seed):
        out[sl] = energy_from_samples(samples, y)
    return out


def energy_score(
    forecast: Forecast, truth: np.ndarray, n_samples: int = SAMPLE_METRIC_SAMPLES, seed: int = SAMPLE_SEED
) -> np.ndarray:
    """Energy score (the multivariate CRPS) averaged over steps, shape ``(n,)``, metres.

    See :func:`energy_score_per_step`; computed in the one pass over the
    samples that serves every sample-view metric
    (:func:`toolkit.metrics._sampling.sample_statistics`), so it sees the
    same draws of a Gaussian forecast.
    """
    return sample_statistics(forecast, truth, n_samples=n_samples, seed=seed, k=shared_k(n_samples)).energy
