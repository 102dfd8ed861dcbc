"""Equally weighted mixtures of Gaussian forecasts: their moments and whole-path samples.

The forecast of MC dropout over a heteroscedastic network (one component per
stochastic pass) and of a deep ensemble (one component per member) is the
mixture of its components' per-step Gaussians. Its mean is the mean of the
means; its covariance is the mean of the covariances (aleatoric) plus the
population covariance of the means (epistemic). A sampled path picks one
component with the seed and draws every step from that component's Gaussian.
"""

from __future__ import annotations

import numpy as np

from toolkit.gaussian import psd_cholesky

__all__ = ["mixture_moments", "sample_mixture"]


def _check(means: np.ndarray, covs: np.ndarray) -> None:
    if means.ndim != 4 or means.shape[-1] != 2 or covs.shape != means.shape + (2,):
        raise ValueError(
            "mixture components need means (n, n_components, horizon, 2) and covariances "
            f"(n, n_components, horizon, 2, 2), got {means.shape} and {covs.shape}"
        )


def mixture_moments(means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance per step of an equally weighted Gaussian mixture.

    Parameters
    ----------
    means : ndarray, shape (n, n_components, horizon, 2)
    covs : ndarray, shape (n, n_components, horizon, 2, 2)

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
        Mean of the component means.
    cov : ndarray, shape (n, horizon, 2, 2)
        Mean of the component covariances plus the population (1/K)
        covariance of the component means.
    """
    means = np.asarray(means, dtype=np.float64)
    covs = np.asarray(covs, dtype=np.float64)
    _check(means, covs)
    mean = means.mean(axis=1)
    centred = means - mean[:, None]
    spread = np.einsum("nkhi,nkhj->nhij", centred, centred) / means.shape[1]
    return mean, covs.mean(axis=1) + spread


def sample_mixture(means: np.ndarray, covs: np.ndarray, n_samples: int, seed: int) -> np.ndarray:
    """Whole paths from an equally weighted Gaussian mixture.

    Each path picks one component (uniformly, with the seed) and draws each
    step from that component's Gaussian, independently across steps.

    Parameters
    ----------
    means : ndarray, shape (n, n_components, horizon, 2)
    covs : ndarray, shape (n, n_components, horizon, 2, 2)
    n_samples : int
    seed : int

    Returns
    -------
    ndarray, shape (n, n_samples, horizon, 2)
    """
    means = np.asarray(means, dtype=np.float64)
    covs = np.asarray(covs, dtype=np.float64)
    _check(means, covs)
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    n, k, horizon, _ = means.shape
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, k, size=(n, n_samples))
    rows = np.arange(n)[:, None]
    # factor each component once, then pick: the same factors as factoring the picked copies
    # (psd_cholesky acts on each matrix alone), n_samples / n_components times less work
    chol = psd_cholesky(covs)[rows, pick]  # (n, n_samples, horizon, 2, 2)
    z = rng.standard_normal((n, n_samples, horizon, 2))
    return means[rows, pick] + np.einsum("nshij,nshj->nshi", chol, z)
