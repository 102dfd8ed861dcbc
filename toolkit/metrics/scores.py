"""Proper scores and sharpness of probabilistic forecasts.

Every metric takes ``(forecast, truth)`` and returns per-window values of
shape ``(n,)``; the score of a window is the mean over its ``horizon`` steps.
Lower is better for every score here.

Gaussian view (uses ``forecast.cov``; for sample forecasts the moment-matched
Gaussian of their samples):

* :func:`gaussian_nll` -- bivariate Gaussian negative log-likelihood (nats).
* :func:`crps_gaussian` -- per-axis CRPS in closed form (metres); sample
  forecasts are scored on their own samples instead (see :func:`crps_axis`).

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
  per window with :meth:`~toolkit.forecast.Forecast.draw_samples`, in chunks
  of :data:`SAMPLE_CHUNK` windows, chunk ``i`` with the seed
  ``SeedSequence([seed, i])`` (see :func:`iter_sample_chunks`); these metrics
  share one pass over the same draws
  (:func:`toolkit.metrics.calibration.sample_statistics`).

Sample forecasts use their own samples: all of them for the KDE NLL and the
CRPS, the first :data:`SAMPLE_METRIC_SAMPLES` for the others.
"""

from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from typing import Any, Callable, Iterator

import numpy as np
from scipy.special import erf

from toolkit.forecast import Forecast
from toolkit.metrics.coverage import VARIANCE_FLOOR, _require_cov, mahalanobis_sq
from toolkit.metrics.errors import _check_truth

__all__ = [
    "KDE_SAMPLES",
    "KDE_LOG_DENSITY_FLOOR",
    "ENERGY_SAMPLES",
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
#: Variance (m^2) added to the diagonal of every covariance a kernel density estimate uses,
#: so that samples that coincide (a degenerate cloud) still give a finite density.
KDE_VARIANCE_FLOOR = 1e-10
#: Samples per window of the sample-view metrics other than the KDE NLL and the CRPS: the energy
#: score, the sample coverage curves and best-of-K (first ones of a sample forecast; draws of a
#: Gaussian one, shared by those metrics).
SAMPLE_METRIC_SAMPLES = 32
#: Samples per window used by :func:`energy_score`.
ENERGY_SAMPLES = SAMPLE_METRIC_SAMPLES
#: Default seed of every draw from a Gaussian forecast made by a metric.
SAMPLE_SEED = 0
#: Windows per chunk when metrics draw samples (the draws depend on it; see :func:`iter_sample_chunks`).
SAMPLE_CHUNK = 256

_LOG_2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------- memoisation
class _IdentityMemo:
    """A small cache keyed on the identity of live objects (no hashing of arrays).

    Several leaderboard columns are summaries of one costly computation (a
    calibration curve, the best of K samples); the evaluator calls each
    column's function on the same ``(forecast, truth)`` objects, so the result
    of the last few calls is kept and reused while those objects live.
    """

    def __init__(self, size: int = 8) -> None:
        self._size = size
        self._entries: OrderedDict[tuple, tuple[list[weakref.ref], Any]] = OrderedDict()

    def get(self, objects: tuple, extra: tuple, compute: Callable[[], Any]) -> Any:
        key = (tuple(id(o) for o in objects), extra)
        entry = self._entries.get(key)
        if entry is not None:
            refs, value = entry
            if all(r() is o for r, o in zip(refs, objects)):
                self._entries.move_to_end(key)
                return value
            del self._entries[key]
        value = compute()
        try:
            refs = [weakref.ref(o) for o in objects]
        except TypeError:  # an object without weak references: do not cache
            return value
        self._entries[key] = (refs, value)
        while len(self._entries) > self._size:
            self._entries.popitem(last=False)
        return value

    def clear(self) -> None:
        self._entries.clear()


MEMO = _IdentityMemo()


# ------------------------------------------------------------------ sampling
def chunk_seed(seed: int, chunk_index: int) -> int:
    """The seed of one chunk of windows: ``SeedSequence([seed, chunk_index])`` as an int."""
    return int(np.random.SeedSequence([int(seed), int(chunk_index)]).generate_state(1)[0])


def iter_sample_chunks(
    forecast: Forecast, truth: np.ndarray, n_samples: int, seed: int = SAMPLE_SEED, chunk: int = SAMPLE_CHUNK
) -> Iterator[tuple[slice, np.ndarray, np.ndarray]]:
    """Samples of a forecast, chunk by chunk of windows.

    A sample forecast gives its first ``n_samples`` samples (all of them when
    it holds fewer); a Gaussian forecast draws ``n_samples`` samples per
    window with :meth:`~toolkit.forecast.Forecast.draw_samples` (whole paths
    from its joint covariance when it has one, else independently per step),
    chunk ``i`` of
    ``chunk`` windows with the seed :func:`chunk_seed` ``(seed, i)``.

    Parameters
    ----------
    forecast : Forecast
    truth : ndarray, shape (n, horizon, 2)
    n_samples : int
    seed : int
    chunk : int
        Windows per chunk.

    Yields
    ------
    window_slice : slice
    samples : ndarray, shape (c, n_samples, horizon, 2)
    truth : ndarray, shape (c, horizon, 2)
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    if forecast.samples is None and forecast.cov is None:
        raise ValueError("this metric needs a probabilistic forecast (cov or samples)")
    for i, start in enumerate(range(0, forecast.n, chunk)):
        sl = slice(start, min(start + chunk, forecast.n))
        if forecast.samples is not None:
            samples = forecast.samples[sl, :n_samples]
        else:
            joint = None if forecast.joint_cov is None else forecast.joint_cov[sl]
            part = Forecast(mean=forecast.mean[sl], cov=forecast.cov[sl], joint_cov=joint)
            samples = part.draw_samples(n_samples, chunk_seed(seed, i))
        yield sl, samples, truth[sl]


# ------------------------------------------------------------- Gaussian view
def _det_and_inverse_terms(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    a = cov[..., 0, 0] + VARIANCE_FLOOR
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    c = cov[..., 1, 1] + VARIANCE_FLOOR
    det = a * c - b * b
    det = np.where(det > 0, det, VARIANCE_FLOOR**2)
    return a, b, c, det


def gaussian_nll_per_step(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Negative log-likelihood of the truth under ``N(mean, cov)`` per step (nats).

    ``log(2 pi) + log(det cov) / 2 + d^2 / 2`` with ``d^2`` the squared
    Mahalanobis distance; covariances are regularised as in
    :func:`~toolkit.metrics.coverage.mahalanobis_sq`.

    Returns
    -------
    ndarray, shape (n, horizon)
    """
    cov = _require_cov(forecast)
    d2 = mahalanobis_sq(forecast, truth)
    _, _, _, det = _det_and_inverse_terms(cov)
    return _LOG_2PI + 0.5 * np.log(det) + 0.5 * d2


def gaussian_nll(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Bivariate Gaussian negative log-likelihood averaged over steps, shape ``(n,)``, nats."""
    return gaussian_nll_per_step(forecast, truth).mean(axis=1)


def _crps_normal(mu: np.ndarray, sigma: np.ndarray, y: np.ndarray) -> np.ndarray:
    sigma = np.maximum(sigma, math.sqrt(VARIANCE_FLOOR))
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
    truth = _check_truth(forecast, truth)
    cov = _require_cov(forecast)
    sigma = np.sqrt(np.clip(cov[..., axis, axis], 0.0, None))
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
    truth = _check_truth(forecast, truth)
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
    cov = _require_cov(forecast)
    det = cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] * cov[..., 1, 0]
    return np.sqrt(np.clip(det, 0.0, None)).mean(axis=1)


def std_axis(forecast: Forecast, axis: int) -> np.ndarray:
    """Mean over steps of the standard deviation along one axis, shape ``(n,)``, metres."""
    cov = _require_cov(forecast)
    return np.sqrt(np.clip(cov[..., axis, axis], 0.0, None)).mean(axis=1)


def std_x(forecast: Forecast, truth: np.ndarray | None = None) -> np.ndarray:
    """Mean standard deviation along x, shape ``(n,)``, metres (``truth`` not used)."""
    return std_axis(forecast, 0)


def std_y(forecast: Forecast, truth: np.ndarray | None = None) -> np.ndarray:
    """Mean standard deviation along y, shape ``(n,)``, metres (``truth`` not used)."""
    return std_axis(forecast, 1)


# ---------------------------------------------------------------------- KDE
def _cholesky_2x2(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entries ``l11, l21, l22`` of the lower Cholesky factor of 2x2 SPD matrices ``(..., 2, 2)``."""
    a = cov[..., 0, 0]
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    c = cov[..., 1, 1]
    l11 = np.sqrt(np.maximum(a, VARIANCE_FLOOR**2))
    l21 = b / l11
    l22 = np.sqrt(np.maximum(c - l21 * l21, VARIANCE_FLOOR**2))
    return l11, l21, l22


def _sample_cov(samples: np.ndarray) -> np.ndarray:
    """Unbiased (``1/(m-1)``) covariance of ``(..., m, 2)`` samples, ``(..., 2, 2)``; zero when ``m = 1``."""
    m = samples.shape[-2]
    centred = samples - samples.mean(axis=-2, keepdims=True)
    scatter = np.einsum("...si,...sj->...ij", centred, centred)
    return scatter / max(m - 1, 1)


def scott_factor(m: int, dim: int = 2) -> float:
    """Scott's bandwidth factor ``m ** (-1 / (dim + 4))`` (that of ``scipy.stats.gaussian_kde``)."""
    return float(m) ** (-1.0 / (dim + 4))


#: Elements of the kernel matrix computed at once (small enough to stay in the processor's cache).
_KERNEL_BLOCK = 65536


def _log_kernel_sums(p0: np.ndarray, p1: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
    """``log sum_j exp(-|p_i - s_j|^2 / 2)`` for whitened points and samples, in cache-sized blocks.

    Parameters
    ----------
    p0, p1 : ndarray, shape (B or 1, k)
        Point coordinates.
    s0, s1 : ndarray, shape (B or 1, m)
        Sample coordinates.

    Returns
    -------
    ndarray, shape (B, k), float64
    """
    batch = max(p0.shape[0], s0.shape[0])
    k, m = p0.shape[1], s0.shape[1]
    out = np.empty((batch, k))
    rows = max(1, _KERNEL_BLOCK // max(k * m, 1))
    cols = k if k * m <= _KERNEL_BLOCK else max(1, _KERNEL_BLOCK // m)
    for b in range(0, batch, rows):
        bp = slice(b, b + rows) if p0.shape[0] > 1 else slice(0, 1)
        bs = slice(b, b + rows) if s0.shape[0] > 1 else slice(0, 1)
        a0, a1 = s0[bs, None, :], s1[bs, None, :]
        for c in range(0, k, cols):
            q = p0[bp, c : c + cols, None] - a0
            np.square(q, out=q)
            t = p1[bp, c : c + cols, None] - a1
            np.square(t, out=t)
            q += t
            qmin = q.min(axis=-1, keepdims=True)
            q -= qmin
            q *= -0.5
            np.exp(q, out=q)
            out[b : b + rows, c : c + cols] = np.log(q.sum(axis=-1, dtype=np.float64)) - 0.5 * qmin[..., 0]
    return out


def gaussian_kde_logpdf(samples: np.ndarray, points: np.ndarray, *, dtype: Any = np.float64) -> np.ndarray:
    """Log-density of a Gaussian kernel density estimate, batched.

    Equal to ``scipy.stats.gaussian_kde(samples.T).logpdf(points.T)`` for each
    batch element: Gaussian kernels with covariance ``f^2 S`` where ``S`` is
    the unbiased sample covariance and ``f = m^(-1/6)`` Scott's factor;
    :data:`KDE_VARIANCE_FLOOR` is added to the diagonal of ``S``.

    Parameters
    ----------
    samples : ndarray, shape (..., m, 2)
    points : ndarray, shape (..., k, 2)
        Leading dimensions broadcast against those of ``samples``.
    dtype : numpy dtype
        Precision of the kernel matrix (``float32`` halves the time; the
        result is then accurate to about ``1e-4``).

    Returns
    -------
    ndarray, shape (..., k)
    """
    samples = np.asarray(samples, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    if samples.ndim < 2 or samples.shape[-1] != 2 or points.ndim < 2 or points.shape[-1] != 2:
        raise ValueError(f"samples and points must end with (m, 2) and (k, 2), got {samples.shape}, {points.shape}")
    m = samples.shape[-2]
    factor = scott_factor(m)
    cov = _sample_cov(samples)
    cov[..., 0, 0] += KDE_VARIANCE_FLOOR
    cov[..., 1, 1] += KDE_VARIANCE_FLOOR
    l11, l21, l22 = _cholesky_2x2(cov * factor**2)
    centre = samples.mean(axis=-2, keepdims=True)  # whiten relative to the cloud: small numbers

    def whiten(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = xy - centre
        u0 = xy[..., 0] / l11[..., None]
        u1 = (xy[..., 1] - l21[..., None] * u0) / l22[..., None]
        return u0, u1

    s0, s1 = whiten(samples)
    p0, p1 = whiten(points)
    lead = np.broadcast_shapes(s0.shape[:-1], p0.shape[:-1])
    k = p0.shape[-1]

    def flat(a: np.ndarray, width: int) -> np.ndarray:
        if a.shape[:-1] == lead:
            return np.ascontiguousarray(a.reshape(-1, width), dtype=dtype)
        if int(np.prod(a.shape[:-1], dtype=np.int64)) == 1:
            return np.ascontiguousarray(a.reshape(1, width), dtype=dtype)
        return np.ascontiguousarray(np.broadcast_to(a, lead + (width,)).reshape(-1, width), dtype=dtype)

    sums = _log_kernel_sums(flat(p0, k), flat(p1, k), flat(s0, m), flat(s1, m))
    if sums.shape[0] == 1 and int(np.prod(lead, dtype=np.int64)) != 1:
        sums = np.broadcast_to(sums, (int(np.prod(lead, dtype=np.int64)), k))
    log_norm = math.log(m) + _LOG_2PI + np.log(l11 * l22)
    return sums.reshape(lead + (k,)) - np.broadcast_to(log_norm, lead)[..., None]


def kde_log_density_per_step(
    forecast: Forecast, truth: np.ndarray, n_samples: int = KDE_SAMPLES, seed: int = SAMPLE_SEED
) -> np.ndarray:
    """Log-density of the truth under a KDE of the forecast's samples, per step (unclipped).

    Sample forecasts: a KDE of all their samples at each step. Gaussian
    forecasts: a KDE of ``n_samples`` samples per step, ``mean + L z`` with
    one set of standard-normal draws ``z`` per step shared by all windows
    (seed ``seed``), evaluated exactly through the affine equivariance of
    Scott's bandwidth (see the module docstring).

    Returns
    -------
    ndarray, shape (n, horizon)
    """
    truth = _check_truth(forecast, truth)
    n, horizon = forecast.n, forecast.horizon
    out = np.empty((n, horizon))
    if forecast.samples is not None:
        samples = forecast.samples
        m = samples.shape[1]
        per_chunk = max(1, int(4_000_000 // max(m * horizon, 1)))
        for start in range(0, n, per_chunk):
            sl = slice(start, min(start + per_chunk, n))
            s = np.moveaxis(samples[sl], 1, 2)  # (c, horizon, m, 2)
            out[sl] = gaussian_kde_logpdf(s, truth[sl][:, :, None, :], dtype=np.float32)[..., 0]
        return out
    cov = _require_cov(forecast)
    if n_samples < 2:
        raise ValueError(f"n_samples must be >= 2 for a kernel density estimate, got {n_samples}")
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((horizon, n_samples, 2))
    reg = cov.copy()
    reg[..., 0, 0] += KDE_VARIANCE_FLOOR
    reg[..., 1, 1] += KDE_VARIANCE_FLOOR
    l11, l21, l22 = _cholesky_2x2(reg)
    d = truth - forecast.mean
    w0 = d[..., 0] / l11
    w1 = (d[..., 1] - l21 * w0) / l22
    w = np.stack([w0, w1], axis=-1)  # (n, horizon, 2) whitened truth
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


# -------------------------------------------------------------- energy score
def _energy_from_samples(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Fair energy score per step of ``(c, m, horizon, 2)`` samples; ``(c, horizon)``.

    The pair term runs over cyclic shifts of the sample index, in float32:
    shifts ``1 .. floor((m-1)/2)`` meet every unordered pair once, and for
    even ``m`` the shift ``m/2`` meets each of its pairs twice (weight 1/2).
    """
    x = np.moveaxis(samples, 1, -1)  # (c, horizon, 2, m)
    m = x.shape[-1]
    d0 = x[:, :, 0] - truth[:, :, 0, None]
    d1 = x[:, :, 1] - truth[:, :, 1, None]
    first = np.sqrt(d0 * d0 + d1 * d1).mean(axis=-1)
    if m < 2:
        return first
    x0 = np.ascontiguousarray(x[:, :, 0], dtype=np.float32)
    x1 = np.ascontiguousarray(x[:, :, 1], dtype=np.float32)
    xx0 = np.concatenate([x0, x0], axis=-1)
    xx1 = np.concatenate([x1, x1], axis=-1)
    pair_sum = np.zeros(first.shape)
    d0 = np.empty_like(x0)
    d1 = np.empty_like(x1)
    for shift in range(1, m // 2 + 1):
        np.subtract(xx0[..., shift : shift + m], x0, out=d0)
        np.subtract(xx1[..., shift : shift + m], x1, out=d1)
        np.multiply(d0, d0, out=d0)
        np.multiply(d1, d1, out=d1)
        d0 += d1
        np.sqrt(d0, out=d0)
        weight = 0.5 if 2 * shift == m else 1.0
        pair_sum += weight * d0.sum(axis=-1, dtype=np.float64)
    return first - pair_sum / (m * (m - 1))


def energy_score_per_step(
    forecast: Forecast, truth: np.ndarray, n_samples: int = ENERGY_SAMPLES, seed: int = SAMPLE_SEED
) -> np.ndarray:
    """Energy score of the 2-D position per step, fair estimator, shape ``(n, horizon)``, metres.

    ``ES = mean_i ||x_i - y|| - sum_{i != j} ||x_i - x_j|| / (2 m (m - 1))``
    over the first ``n_samples`` samples (draws of a Gaussian forecast, see
    :func:`iter_sample_chunks`). The fair form is an unbiased estimate of the
    energy score of the distribution the samples come from, whatever ``m``.
    Steps are scored separately (a Gaussian forecast specifies no dependence
    between steps).
    """
    truth = _check_truth(forecast, truth)
    out = np.empty((forecast.n, forecast.horizon))
    for sl, samples, y in iter_sample_chunks(forecast, truth, n_samples, seed):
        out[sl] = _energy_from_samples(samples, y)
    return out


def energy_score(
    forecast: Forecast, truth: np.ndarray, n_samples: int = ENERGY_SAMPLES, seed: int = SAMPLE_SEED
) -> np.ndarray:
    """Energy score (the multivariate CRPS) averaged over steps, shape ``(n,)``, metres.

    See :func:`energy_score_per_step`; computed in the one pass over the
    samples that serves every sample-view metric
    (:func:`toolkit.metrics.calibration.sample_statistics`), so it sees the
    same draws of a Gaussian forecast.
    """
    from toolkit.metrics.best_of_k import DEFAULT_K
    from toolkit.metrics.calibration import sample_statistics

    k = DEFAULT_K if n_samples >= DEFAULT_K else None
    return sample_statistics(forecast, truth, n_samples=n_samples, seed=seed, k=k)["energy"]
