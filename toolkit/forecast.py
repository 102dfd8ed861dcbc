"""The :class:`Forecast` type: a batch of probabilistic trajectory forecasts.

All arrays are in world coordinates (metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolkit.gaussian import psd_cholesky, symmetric_eigenvalues

__all__ = ["Forecast", "moments_from_samples"]


def moments_from_samples(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance per step of sampled trajectories.

    Follows the MC-dropout paper: the mean over the N passes and the
    population covariance (normalised by 1/N, not 1/(N-1)).

    Parameters
    ----------
    samples : ndarray, shape (n, n_samples, horizon, 2)

    Returns
    -------
    mean : ndarray, shape (n, horizon, 2)
    cov : ndarray, shape (n, horizon, 2, 2)
    """
    samples = np.asarray(samples, dtype=np.float64)
    mean = samples.mean(axis=1)
    centred = samples - mean[:, None]
    cov = np.einsum("nshi,nshj->nhij", centred, centred) / samples.shape[1]
    return mean, cov


@dataclass(frozen=True)
class Forecast:
    """Forecasts for a batch of ``n`` windows over ``horizon`` future steps.

    Parameters
    ----------
    mean : ndarray, shape (n, horizon, 2)
        Mean future position per step.
    cov : ndarray, shape (n, horizon, 2, 2), optional
        Covariance of the position per step; symmetric positive semi-definite.
    samples : ndarray, shape (n, n_samples, horizon, 2), optional
        Sampled future paths. When given without ``cov``, ``cov`` is derived
        from them (population covariance, as in the paper).

    Notes
    -----
    A deterministic forecast has ``cov is None and samples is None``; the
    evaluator then leaves every probabilistic metric empty.
    """

    mean: np.ndarray
    cov: np.ndarray | None = None
    samples: np.ndarray | None = None
    _derived: bool = field(default=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, dtype=np.float64)
        if mean.ndim != 3 or mean.shape[2] != 2:
            raise ValueError(f"Forecast.mean must have shape (n, horizon, 2), got {mean.shape}")
        n, horizon, _ = mean.shape
        object.__setattr__(self, "mean", mean)
        samples = self.samples
        if samples is not None:
            samples = np.asarray(samples, dtype=np.float64)
            if samples.ndim != 4 or samples.shape[0] != n or samples.shape[2:] != (horizon, 2):
                raise ValueError(
                    "Forecast.samples must have shape (n, n_samples, horizon, 2) = "
                    f"({n}, S, {horizon}, 2), got {samples.shape}"
                )
            if samples.shape[1] < 1:
                raise ValueError("Forecast.samples must hold at least one sample")
            object.__setattr__(self, "samples", samples)
        cov = self.cov
        if cov is None and samples is not None:
            _, cov = moments_from_samples(samples)
            object.__setattr__(self, "_derived", True)
        if cov is not None:
            cov = np.asarray(cov, dtype=np.float64)
            if cov.shape != (n, horizon, 2, 2):
                raise ValueError(
                    f"Forecast.cov must have shape (n, horizon, 2, 2) = ({n}, {horizon}, 2, 2), "
                    f"got {cov.shape}"
                )
        object.__setattr__(self, "cov", cov)

    @classmethod
    def from_samples(cls, samples: np.ndarray) -> "Forecast":
        """A sample forecast whose mean and covariance follow from its samples (1/N, as in the paper).

        Parameters
        ----------
        samples : ndarray, shape (n, n_samples, horizon, 2)
        """
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 4 or samples.shape[-1] != 2:
            raise ValueError(f"Forecast samples must have shape (n, n_samples, horizon, 2), got {samples.shape}")
        mean, cov = moments_from_samples(samples)
        return cls(mean=mean, cov=cov, samples=samples)

    # ------------------------------------------------------------------ sizes
    @property
    def n(self) -> int:
        """Number of windows."""
        return self.mean.shape[0]

    @property
    def horizon(self) -> int:
        """Number of future steps."""
        return self.mean.shape[1]

    @property
    def is_probabilistic(self) -> bool:
        """Whether a covariance or samples are present."""
        return self.cov is not None

    # ------------------------------------------------------------- validation
    def check(self, *, psd_tol: float = 1e-9) -> None:
        """Raise ``ValueError`` when values are not finite or a covariance is not PSD.

        Symmetry and positive semi-definiteness are judged per window, relative
        to that window's own scale (its largest absolute covariance entry), so
        a window with a huge variance cannot excuse a negative eigenvalue in
        another one.

        Parameters
        ----------
        psd_tol : float
            Tolerance, relative to each window's covariance scale, on negative
            eigenvalues and on asymmetry.
        """
        if not np.all(np.isfinite(self.mean)):
            bad = int(np.argwhere(~np.isfinite(self.mean))[0][0])
            raise ValueError(f"Forecast.mean has non-finite values (first in window {bad})")
        if self.samples is not None and not np.all(np.isfinite(self.samples)):
            bad = int(np.argwhere(~np.isfinite(self.samples))[0][0])
            raise ValueError(f"Forecast.samples has non-finite values (first in window {bad})")
        if self.cov is not None:
            cov = self.cov
            if not np.all(np.isfinite(cov)):
                bad = int(np.argwhere(~np.isfinite(cov))[0][0])
                raise ValueError(f"Forecast.cov has non-finite values (first in window {bad})")
            if cov.shape[0] == 0:
                return
            # (n, 1) per-window scale, broadcast over the window's steps
            scale = np.maximum(np.abs(cov).reshape(cov.shape[0], -1).max(axis=1), 1e-12)[:, None]
            allowed = psd_tol * scale + 1e-12
            asym = np.abs(cov[..., 0, 1] - cov[..., 1, 0])
            if np.any(asym > allowed):
                bad = int(np.argwhere(asym > allowed)[0][0])
                raise ValueError(f"Forecast.cov is not symmetric (first in window {bad})")
            eig = symmetric_eigenvalues(cov)[..., 0]  # smallest, (n, horizon)
            if np.any(eig < -allowed):
                bad_w, bad_s = (int(i) for i in np.argwhere(eig < -allowed)[0])
                raise ValueError(
                    f"Forecast.cov is not positive semi-definite (first in window {bad_w}, step {bad_s}, "
                    f"eigenvalue {eig[bad_w, bad_s]:.3g} against the window's scale {scale[bad_w, 0]:.3g})"
                )

    # ---------------------------------------------------------------- samples
    def draw_samples(self, n_samples: int, seed: int) -> np.ndarray:
        """Sampled paths, shape ``(n, n_samples, horizon, 2)``.

        Sample forecasts return their own first ``n_samples`` samples (all of
        them when they hold fewer). Gaussian forecasts draw ``n_samples``
        independent draws per step from ``N(mean, cov)`` with the given seed.

        Raises
        ------
        ValueError
            For a deterministic forecast.
        """
        if self.samples is not None:
            return self.samples[:, :n_samples]
        if self.cov is None:
            raise ValueError("a deterministic forecast has no distribution to sample from")
        rng = np.random.default_rng(seed)
        chol = psd_cholesky(self.cov)
        z = rng.standard_normal((self.n, n_samples, self.horizon, 2))
        return self.mean[:, None] + np.einsum("nhij,nshj->nshi", chol, z)

    def subset(self, index: np.ndarray) -> "Forecast":
        """The forecasts of the windows selected by ``index`` (array of ints or bools)."""
        return Forecast(
            mean=self.mean[index],
            cov=None if self.cov is None else self.cov[index],
            samples=None if self.samples is None else self.samples[index],
        )

    def with_cov(self, cov: np.ndarray) -> "Forecast":
        """A Gaussian forecast with the same mean and the given covariance."""
        return Forecast(mean=self.mean, cov=cov)

