"""The :class:`Forecast` type: a batch of probabilistic trajectory forecasts.

All arrays are in world coordinates (metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolkit.gaussian import (
    PSD_TOLERANCE,
    block_diagonal_joint,
    joint_step_blocks,
    psd_cholesky,
    psd_defect,
    psd_factor,
)
from toolkit.mixture import GaussianMixture

__all__ = ["Forecast", "moments_from_samples", "SAMPLE_KINDS", "MIN_SAMPLES"]

#: How a forecast's sample paths come about: its own samples, whole paths drawn from its joint
#: Gaussian over the horizon, or independent draws per step from its per-step Gaussians.
SAMPLE_KINDS = ("native", "joint", "per-step")


#: Fewest samples per window a sample forecast may hold (checked by :meth:`Forecast.check`, hence for
#: every predictor's output and every prediction file). Two points always lie on a line, so the
#: covariance of two samples is singular and every Gaussian score of it is the regularisation floor's
#: (an NLL of the order of 1e12); a full-rank 2-D covariance needs three. Three is also the least
#: the highest-density-region rank works with: it fits its KDE (bandwidth from a covariance) on the
#: even-numbered samples (two) and ranks the truth among the odd-numbered ones (one).
MIN_SAMPLES = 3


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
    joint_cov : ndarray, shape (n, 2 horizon, 2 horizon) or (n, horizon, 2, horizon, 2), optional
        Covariance of the whole future path of each window, step-major: row
        and column ``2 t + a`` is step ``t`` (0-based), axis ``a`` (0 for x,
        1 for y), i.e. the order ``[x_1, y_1, x_2, y_2, ...]``; the 5-D form
        is indexed ``[window, t, a, s, b]`` and is stored reshaped to the 3-D
        one. Its diagonal 2x2 blocks are the per-step covariances: when
        ``cov`` is not given it is taken from them, and when both are given
        they must agree.
    mixture : GaussianMixture, optional
        The components of a mixture forecast (:mod:`toolkit.mixture`: ``K``
        Gaussians over the path per window, with weights), of the same ``n``
        and ``horizon``: what ``mean``, ``cov`` and ``samples`` were computed
        from (:meth:`from_mixture`), kept for what only the mixture itself
        gives: its exact log-density (the ``mixture_nll`` metric) and its
        modes (``modes``, ``mode_entropy``). It changes nothing else: the
        moments and the samples are the fields above.

    Notes
    -----
    A deterministic forecast has ``cov is None and samples is None``; the
    evaluator then leaves every probabilistic metric empty. Shapes are
    checked here; finiteness, positive semi-definiteness (per matrix,
    relative to the matrix's own scale) and at least :data:`MIN_SAMPLES`
    samples by :meth:`check`.
    """

    mean: np.ndarray
    cov: np.ndarray | None = None
    samples: np.ndarray | None = None
    joint_cov: np.ndarray | None = None
    mixture: GaussianMixture | None = None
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
        joint = self.joint_cov
        if joint is not None:
            joint = np.asarray(joint, dtype=np.float64)
            if joint.shape == (n, horizon, 2, horizon, 2):
                joint = joint.reshape(n, 2 * horizon, 2 * horizon)
            if joint.shape != (n, 2 * horizon, 2 * horizon):
                raise ValueError(
                    "Forecast.joint_cov must have shape (n, 2 horizon, 2 horizon) = "
                    f"({n}, {2 * horizon}, {2 * horizon}) or (n, horizon, 2, horizon, 2), got {joint.shape}"
                )
            object.__setattr__(self, "joint_cov", joint)
        cov = self.cov
        if cov is None and joint is not None:
            cov = joint_step_blocks(joint)
        elif cov is None and samples is not None:
            _, cov = moments_from_samples(samples)
            object.__setattr__(self, "_derived", True)
        if cov is not None:
            cov = np.asarray(cov, dtype=np.float64)
            if cov.shape != (n, horizon, 2, 2):
                raise ValueError(
                    f"Forecast.cov must have shape (n, horizon, 2, 2) = ({n}, {horizon}, 2, 2), "
                    f"got {cov.shape}"
                )
            if joint is not None and self.cov is not None:
                _check_blocks_agree(cov, joint_step_blocks(joint))
        object.__setattr__(self, "cov", cov)
        mix = self.mixture
        if mix is not None:
            if not isinstance(mix, GaussianMixture):
                raise ValueError(f"Forecast.mixture must be a GaussianMixture, got {type(mix).__name__}")
            if mix.means.shape[0] != n or mix.means.shape[2] != horizon:
                raise ValueError(
                    "Forecast.mixture must have components (n, K, horizon, 2) = "
                    f"({n}, K, {horizon}, 2), got {mix.means.shape}"
                )

    @classmethod
    def from_mixture(cls, mixture: GaussianMixture, n_samples: int, seed: int) -> Forecast:
        """The forecast of a Gaussian mixture: its moments, ``n_samples`` paths drawn from it, and itself.

        Parameters
        ----------
        mixture : GaussianMixture
            Components ``(n, K, horizon, 2)``, covariances ``(n, K, horizon, 2, 2)``, weights ``(n, K)``.
        n_samples : int
            Paths drawn per window (:meth:`GaussianMixture.sample`, with ``seed``).
        seed : int
        """
        mean, cov = mixture.moments()
        return cls(mean=mean, cov=cov, samples=mixture.sample(n_samples, seed), mixture=mixture)

    @classmethod
    def from_samples(cls, samples: np.ndarray) -> Forecast:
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

    @property
    def sample_kind(self) -> str | None:
        """How sample-view metrics get this forecast's paths (one of :data:`SAMPLE_KINDS`).

        ``"native"``: its own samples; ``"joint"``: whole paths drawn from
        ``N(mean, joint_cov)``; ``"per-step"``: independent draws per step from
        ``N(mean, cov)``; ``None`` for a deterministic forecast.
        """
        if self.samples is not None:
            return "native"
        if self.joint_cov is not None:
            return "joint"
        if self.cov is not None:
            return "per-step"
        return None

    def path_cov(self) -> np.ndarray:
        """Covariance of the whole path, ``(n, 2 horizon, 2 horizon)``, step-major.

        ``joint_cov`` when present, else the block-diagonal matrix of the
        per-step covariances (the joint that independent per-step draws imply).

        Raises
        ------
        ValueError
            For a deterministic forecast.
        """
        if self.joint_cov is not None:
            return self.joint_cov
        if self.cov is None:
            raise ValueError("a deterministic forecast has no covariance")
        return block_diagonal_joint(self.cov)

    # ------------------------------------------------------------- validation
    def check(self, *, psd_tol: float = PSD_TOLERANCE) -> None:
        """Raise ``ValueError`` when values are not finite, a covariance is not PSD or samples are too few.

        Symmetry and positive semi-definiteness are judged per matrix (each
        step's 2x2 covariance, each window's joint covariance), relative to
        that matrix's own scale (:func:`toolkit.gaussian.psd_defect`), so
        neither a large variance elsewhere nor a tiny scale can excuse a
        negative eigenvalue. A sample forecast needs at least
        :data:`MIN_SAMPLES` samples per window.

        Parameters
        ----------
        psd_tol : float
            Tolerance, relative to each matrix's scale, on negative
            eigenvalues and on asymmetry.
        """
        if self.samples is not None and self.samples.shape[1] < MIN_SAMPLES:
            raise ValueError(
                f"Forecast.samples holds {self.samples.shape[1]} sample(s) per window, fewer than the "
                f"{MIN_SAMPLES} a sample forecast needs (a full-rank 2-D covariance needs 3 points)"
            )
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
            defect = psd_defect(cov, psd_tol)
            if defect is not None:
                (w, step), what, detail = defect
                raise ValueError(f"Forecast.cov is {what} (first in window {w}, step {step}; {detail})")
        if self.joint_cov is not None:
            _check_joint_psd(self.joint_cov, psd_tol)
        if self.mixture is not None:
            self.mixture.check()
            defect = psd_defect(self.mixture.covs, psd_tol)
            if defect is not None:
                (w, k, step), what, detail = defect
                raise ValueError(f"Forecast.mixture.covs is {what} (first in window {w}, component {k}, "
                                 f"step {step}; {detail})")

    # ---------------------------------------------------------------- samples
    def draw_samples(self, n_samples: int, seed: int) -> np.ndarray:
        """Sampled paths, shape ``(n, n_samples, horizon, 2)``.

        Sample forecasts return their own first ``n_samples`` samples (all of
        them when they hold fewer). Gaussian forecasts with a joint covariance
        draw ``n_samples`` whole paths from ``N(mean, joint_cov)`` with the
        given seed (``mean + A z``, ``A A^T = joint_cov`` from its
        eigendecomposition, ``z`` of shape ``(n, n_samples, 2 horizon)``);
        those with per-step covariances only draw independently at each step
        from ``N(mean, cov)`` (see :attr:`sample_kind`).

        Raises
        ------
        ValueError
            For a deterministic forecast.
        """
        if self.samples is not None:
            return self.samples[:, :n_samples]
        if self.cov is None:
            raise ValueError("a deterministic forecast has no distribution to sample from")
        if self.joint_cov is not None:
            return self.draw_paths(psd_factor(self.joint_cov), n_samples, seed)
        rng = np.random.default_rng(seed)
        chol = psd_cholesky(self.cov)[:, None]  # (n, 1, horizon, 2, 2)
        z = rng.standard_normal((self.n, n_samples, self.horizon, 2))
        # L z at each step, written out: the sums np.einsum("nhij,nshj->nshi", ...) forms, in its order
        steps = np.empty_like(z)
        for i in range(2):
            np.multiply(chol[..., i, 0], z[..., 0], out=steps[..., i])
            steps[..., i] += chol[..., i, 1] * z[..., 1]
        return self.mean[:, None] + steps

    def draw_paths(self, factor: np.ndarray, n_samples: int, seed: int) -> np.ndarray:
        """Whole paths ``mean + A z``, shape ``(n, n_samples, horizon, 2)``, for a factor ``A`` of the joint covariance.

        What :meth:`draw_samples` draws from a joint covariance, given the
        factor it would compute (:func:`toolkit.gaussian.psd_factor` of
        :attr:`joint_cov`, ``(n, 2 horizon, 2 horizon)``); the same seed
        gives the same paths.
        """
        rng = np.random.default_rng(seed)
        z = rng.standard_normal((self.n, n_samples, 2 * self.horizon))
        paths = np.einsum("nij,nsj->nsi", factor, z).reshape(self.n, n_samples, self.horizon, 2)
        return self.mean[:, None] + paths

    def subset(self, index: np.ndarray) -> Forecast:
        """The forecasts of the windows selected by ``index`` (array of ints or bools)."""
        return Forecast(
            mean=self.mean[index],
            cov=None if self.cov is None else self.cov[index],
            samples=None if self.samples is None else self.samples[index],
            joint_cov=None if self.joint_cov is None else self.joint_cov[index],
            mixture=None if self.mixture is None else self.mixture.subset(index),
        )

    def first_steps(self, horizon: int) -> Forecast:
        """The forecasts of the first ``horizon`` steps: mean, covariance, samples and joint covariance cut.

        Every forecast of the toolkit is causal in the horizon (step ``t``
        does not depend on how many steps were asked for), so this is the
        forecast of ``horizon`` steps; futures cut short are scored on it.
        """
        h = int(horizon)
        joint = self.joint_cov
        return Forecast(
            mean=self.mean[:, :h],
            cov=None if self.cov is None else self.cov[:, :h],
            samples=None if self.samples is None else self.samples[:, :, :h],
            joint_cov=None if joint is None else joint[:, : 2 * h, : 2 * h],
            mixture=None if self.mixture is None else self.mixture.first_steps(h),
        )

    def with_cov(self, cov: np.ndarray) -> Forecast:
        """A Gaussian forecast with the same mean and the given per-step covariance (no joint one)."""
        return Forecast(mean=self.mean, cov=cov)

    def with_joint_cov(self, joint_cov: np.ndarray) -> Forecast:
        """A Gaussian forecast with the same mean and the given joint covariance (per-step ``cov`` from it).

        Parameters
        ----------
        joint_cov : ndarray, shape (n, 2 horizon, 2 horizon) or (n, horizon, 2, horizon, 2)
        """
        return Forecast(mean=self.mean, joint_cov=joint_cov)

    def per_step(self) -> Forecast:
        """The same per-step Gaussians without the joint covariance (sampled independently per step)."""
        return Forecast(mean=self.mean, cov=self.cov)


#: Relative tolerance of the agreement of ``cov`` with the diagonal blocks of ``joint_cov``.
BLOCK_AGREEMENT_TOL = 1e-8


def _window_scale(matrices: np.ndarray) -> np.ndarray:
    """Largest absolute entry of each window's matrices, ``(n,)`` (at least 1e-300)."""
    n = matrices.shape[0]
    return np.maximum(np.abs(matrices.reshape(n, -1)).max(axis=1, initial=0.0), 1e-300)


def _check_blocks_agree(cov: np.ndarray, blocks: np.ndarray) -> None:
    """Raise ``ValueError`` when ``cov`` differs from the joint's diagonal blocks (both ``(n, h, 2, 2)``)."""
    if cov.shape[0] == 0:
        return
    gap = np.abs(cov - blocks).reshape(cov.shape[0], -1).max(axis=1)
    bad = np.flatnonzero(gap > BLOCK_AGREEMENT_TOL * _window_scale(blocks) + 1e-15)
    if bad.size:
        raise ValueError(
            f"Forecast.cov {cov.shape} disagrees with the diagonal blocks of Forecast.joint_cov "
            f"(first in window {bad[0]}, largest difference {gap[bad[0]]:.3g})"
        )


def _check_joint_psd(joint: np.ndarray, psd_tol: float) -> None:
    """Raise ``ValueError`` unless every window's joint covariance ``(n, d, d)`` is finite, symmetric and PSD.

    Tolerances are relative to each window's joint scale (:func:`toolkit.gaussian.psd_defect`).
    """
    if joint.shape[0] == 0:
        return
    if not np.all(np.isfinite(joint)):
        bad = int(np.argwhere(~np.isfinite(joint))[0][0])
        raise ValueError(f"Forecast.joint_cov {joint.shape} has non-finite values (first in window {bad})")
    defect = psd_defect(joint, psd_tol)
    if defect is not None:
        (w,), what, detail = defect
        raise ValueError(f"Forecast.joint_cov {joint.shape} is {what} (first in window {w}; {detail})")
