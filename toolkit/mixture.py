"""Gaussian mixtures of whole paths: the components a mixture forecast carries, their moments, samples and density.

A mixture forecast -- the members of a deep ensemble, the stochastic passes of
MC dropout over a heteroscedastic network, the modes of a mixture-density
network -- is a mixture of ``K`` components per window, each a Gaussian over
the whole horizon whose steps are independent given the component (its joint
covariance is block-diagonal, the per-step 2x2 covariances of a
heteroscedastic head), with a weight per component and window (equal weights
when ``weights`` is ``None``). The mixture is multimodal over whole paths: a
sampled path picks one component with the seed and draws every step from it.

Its mean is the weighted mean of the component means; its covariance per
step is the weighted mean of the component covariances (aleatoric) plus the
weighted covariance of the component means (epistemic). Its log-density per
step is that of the marginal mixture at the step, ``log sum_k w_k N(y_t;
mu_kt, S_kt)`` (by log-sum-exp), exact, not of a Gaussian fitted to it.

Equal weights (``weights=None``) keep the arithmetic of the equally weighted
mixtures of the ensembles and MC dropout as it always was: the plain mean over
components, and the component picked by ``rng.integers``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.gaussian import neg_log_density, psd_cholesky

__all__ = ["GaussianMixture", "mixture_moments", "sample_mixture", "MODE_WEIGHT_FLOOR"]

#: Smallest weight of a component that :meth:`GaussianMixture.mode_count` counts as a mode.
MODE_WEIGHT_FLOOR = 0.01
#: Windows per block of the log-density (bounds its temporary arrays for mixtures of many components).
DENSITY_CHUNK = 1024
#: Tolerance on the sum of a window's weights (they must sum to one).
WEIGHT_SUM_TOL = 1e-6


def _check(means: np.ndarray, covs: np.ndarray) -> None:
    if means.ndim != 4 or means.shape[-1] != 2 or covs.shape != means.shape + (2,):
        raise ValueError(
            "mixture components need means (n, n_components, horizon, 2) and covariances "
            f"(n, n_components, horizon, 2, 2), got {means.shape} and {covs.shape}"
        )


def _check_weights(weights: np.ndarray, n: int, k: int) -> None:
    if weights.shape != (n, k):
        raise ValueError(f"mixture weights must have shape (n, n_components) = ({n}, {k}), got {weights.shape}")


def mixture_moments(means: np.ndarray, covs: np.ndarray,
                    weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance per step of a Gaussian mixture.

    Parameters
    ----------
    means : ndarray, shape (n, n_components, horizon, 2)
    covs : ndarray, shape (n, n_components, horizon, 2, 2)
    weights : ndarray, shape (n, n_components), optional
        Component weights per window (each row sums to one); ``None``: equal.

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
        Weighted mean of the component means.
    cov : ndarray, shape (n, horizon, 2, 2)
        Weighted mean of the component covariances plus the weighted
        (population) covariance of the component means.
    """
    means = np.asarray(means, dtype=np.float64)
    covs = np.asarray(covs, dtype=np.float64)
    _check(means, covs)
    if weights is None:
        mean = means.mean(axis=1)
        centred = means - mean[:, None]
        spread = np.einsum("nkhi,nkhj->nhij", centred, centred) / means.shape[1]
        return mean, covs.mean(axis=1) + spread
    weights = np.asarray(weights, dtype=np.float64)
    _check_weights(weights, means.shape[0], means.shape[1])
    mean = np.einsum("nk,nkhi->nhi", weights, means)
    centred = means - mean[:, None]
    spread = np.einsum("nk,nkhi,nkhj->nhij", weights, centred, centred)
    return mean, np.einsum("nk,nkhij->nhij", weights, covs) + spread


def sample_mixture(means: np.ndarray, covs: np.ndarray, n_samples: int, seed: int,
                   weights: np.ndarray | None = None, *,
                   components: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Whole paths from a Gaussian mixture.

    Each path picks one component (uniformly with ``weights=None``, by
    ``rng.integers``; else by the weights, through the inverse of their
    cumulative sum at a uniform draw) and draws each step from that
    component's Gaussian, independently across steps.

    Parameters
    ----------
    means : ndarray, shape (n, n_components, horizon, 2)
    covs : ndarray, shape (n, n_components, horizon, 2, 2)
    n_samples : int
    seed : int
    weights : ndarray, shape (n, n_components), optional
    components : bool
        Also return the component each path was drawn from (the same paths
        as without it: the draws do not change).

    Returns
    -------
    ndarray, shape (n, n_samples, horizon, 2)
        The paths; with ``components``, the pair ``(paths, picks)``, ``picks``
        ``(n, n_samples)`` the index of each path's component.
    """
    means = np.asarray(means, dtype=np.float64)
    covs = np.asarray(covs, dtype=np.float64)
    _check(means, covs)
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    n, k, horizon, _ = means.shape
    rng = np.random.default_rng(seed)
    if weights is None:
        pick = rng.integers(0, k, size=(n, n_samples))
    else:
        weights = np.asarray(weights, dtype=np.float64)
        _check_weights(weights, n, k)
        cumulative = np.cumsum(weights, axis=1)
        u = rng.random((n, n_samples)) * cumulative[:, -1:]
        pick = np.minimum((u[:, :, None] >= cumulative[:, None, :]).sum(axis=2), k - 1)
    rows = np.arange(n)[:, None]
    # factor each component once, then pick: the same factors as factoring the picked copies
    # (psd_cholesky acts on each matrix alone), n_samples / n_components times less work
    chol = psd_cholesky(covs)[rows, pick]  # (n, n_samples, horizon, 2, 2)
    z = rng.standard_normal((n, n_samples, horizon, 2))
    paths = means[rows, pick] + np.einsum("nshij,nshj->nshi", chol, z)
    return (paths, pick) if components else paths


@dataclass(frozen=True)
class GaussianMixture:
    """The components of a mixture forecast of ``n`` windows: ``K`` Gaussians over the path each, with weights.

    Parameters
    ----------
    means : ndarray, shape (n, K, horizon, 2)
        Mean path of each component.
    covs : ndarray, shape (n, K, horizon, 2, 2)
        Covariance per step of each component (steps independent given the
        component: a block-diagonal joint covariance over the horizon).
    weights : ndarray, shape (n, K), optional
        Weight of each component per window, non-negative, summing to one;
        ``None``: equal weights.
    """

    means: np.ndarray
    covs: np.ndarray
    weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        means = np.asarray(self.means, dtype=np.float64)
        covs = np.asarray(self.covs, dtype=np.float64)
        _check(means, covs)
        if means.shape[1] < 1:
            raise ValueError("a mixture needs at least one component")
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "covs", covs)
        if self.weights is not None:
            weights = np.asarray(self.weights, dtype=np.float64)
            _check_weights(weights, means.shape[0], means.shape[1])
            object.__setattr__(self, "weights", weights)

    @property
    def n_components(self) -> int:
        """Components per window, ``K``."""
        return self.means.shape[1]

    def weight_array(self) -> np.ndarray:
        """The weights ``(n, K)`` (``1 / K`` each when equal)."""
        if self.weights is not None:
            return self.weights
        n, k = self.means.shape[:2]
        return np.full((n, k), 1.0 / k)

    def check(self) -> None:
        """Raise ``ValueError`` unless weights are finite, non-negative and sum to one, and components finite."""
        if not (np.all(np.isfinite(self.means)) and np.all(np.isfinite(self.covs))):
            raise ValueError("Forecast.mixture has non-finite component means or covariances")
        if self.weights is None:
            return
        w = self.weights
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("Forecast.mixture.weights must be finite and non-negative")
        gap = np.abs(w.sum(axis=1) - 1.0)
        if w.shape[0] and gap.max() > WEIGHT_SUM_TOL:
            bad = int(np.argmax(gap))
            raise ValueError(f"Forecast.mixture.weights of window {bad} sum to {w[bad].sum():.6g}, not 1")

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(n, horizon, 2)`` and covariance ``(n, horizon, 2, 2)`` per step (:func:`mixture_moments`)."""
        return mixture_moments(self.means, self.covs, self.weights)

    def sample(self, n_samples: int, seed: int, *,
               components: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """``n_samples`` whole paths per window, ``(n, n_samples, horizon, 2)`` (:func:`sample_mixture`).

        With ``components``, the pair ``(paths, picks)``: ``picks`` ``(n, n_samples)`` the component each
        path was drawn from.
        """
        return sample_mixture(self.means, self.covs, n_samples, seed, self.weights, components=components)

    def log_density_per_step(self, truth: np.ndarray) -> np.ndarray:
        """Log-density of ``truth`` ``(n, horizon, 2)`` under each step's marginal mixture, ``(n, horizon)``.

        ``log sum_k w_k N(y_t; mu_kt, S_kt)`` by log-sum-exp; each component's
        Gaussian regularised as in :func:`toolkit.gaussian.neg_log_density`
        (so a one-component mixture has exactly the Gaussian NLL's density).
        """
        return self._log_density(truth, whole_path=False)

    def log_density_path(self, truth: np.ndarray) -> np.ndarray:
        """Log-density of each whole true path ``(n, horizon, 2)`` under the mixture, ``(n,)``.

        ``log sum_k w_k prod_t N(y_t; mu_kt, S_kt)`` by log-sum-exp.
        """
        return self._log_density(truth, whole_path=True)

    def _log_density(self, truth: np.ndarray, whole_path: bool) -> np.ndarray:
        """Per step ``(n, horizon)`` or per path ``(n,)``, :data:`DENSITY_CHUNK` windows at a time."""
        truth = np.asarray(truth, dtype=np.float64)
        n, _, horizon, _ = self.means.shape
        out = np.empty((n,) if whole_path else (n, horizon))
        with np.errstate(divide="ignore"):
            log_w = np.log(self.weight_array())
        for start in range(0, n, DENSITY_CHUNK):
            sl = slice(start, min(start + DENSITY_CHUNK, n))
            log_terms = -neg_log_density(truth[sl, None] - self.means[sl], self.covs[sl])  # (c, K, horizon)
            if whole_path:
                out[sl] = _logsumexp(log_w[sl] + log_terms.sum(axis=2), axis=1)
            else:
                out[sl] = _logsumexp(log_w[sl, :, None] + log_terms, axis=1)
        return out

    def mode_count(self, floor: float = MODE_WEIGHT_FLOOR) -> np.ndarray:
        """Components per window whose weight is at least ``floor``, ``(n,)``."""
        return (self.weight_array() >= floor).sum(axis=1).astype(np.float64)

    def weight_entropy(self) -> np.ndarray:
        """Entropy of each window's weights, ``-sum_k w_k log w_k``, ``(n,)``, nats (0 for one mode, log K at most)."""
        w = self.weight_array()
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(w > 0, w * np.log(w), 0.0)
        return -terms.sum(axis=1)

    def subset(self, index: np.ndarray) -> GaussianMixture:
        """The components of the windows selected by ``index``."""
        return GaussianMixture(self.means[index], self.covs[index],
                               None if self.weights is None else self.weights[index])

    def first_steps(self, horizon: int) -> GaussianMixture:
        """The mixture of the first ``horizon`` steps (the same weights: a marginal of a path mixture)."""
        h = int(horizon)
        return GaussianMixture(self.means[:, :, :h], self.covs[:, :, :h], self.weights)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """``log sum exp a`` along ``axis``, stable (``-inf`` where every term is)."""
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.exp(a - top).sum(axis=axis)) + np.squeeze(top, axis=axis)
