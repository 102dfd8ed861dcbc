"""2x2 Gaussian algebra: the one home of factors, determinants, inverses, distances and densities.

Every function works on stacks of 2x2 matrices, shape ``(..., 2, 2)``, in
closed form (element-wise arithmetic, no LAPACK call except in
:func:`symmetric_eigenvalues`, :func:`psd_defect` and :func:`clean_covariance`).
The off-diagonal entry is read as ``b = (m[0, 1] + m[1, 0]) / 2`` wherever a
symmetric matrix is assumed.

Whether a covariance is symmetric positive semi-definite is judged in one
place, :func:`psd_defect`, relative to each matrix's own scale (any size:
per-step 2x2 and joint covariances alike).

A covariance is made usable in one of four ways, each for a reason; the names
say which:

* *clipped* (:func:`psd_cholesky`, :func:`marginal_std`): negative round-off
  is set to zero. Exact for a positive semi-definite matrix, so that drawing
  from a singular covariance draws exactly from the degenerate Gaussian; the
  result may be zero.
* *floored* (:func:`floored_cholesky`, :func:`floored_marginal_std`): raised to
  at least a tiny positive value, so that it can be divided by and its
  logarithm taken (whitening, probability integral transforms).
* *regularised* (:func:`regularised_terms`, :func:`mahalanobis_sq`,
  :func:`neg_log_density`): :data:`VARIANCE_FLOOR` is *added* to both
  variances and a non-positive determinant is replaced, so that the scores of
  any forecast, even a degenerate one, are finite.
* *cleaned* (:func:`clean_covariance`): symmetrised with eigenvalues clipped
  at a floor, so that a predictor hands out a positive definite matrix.

Covariances known to be positive definite (a predictor's cleaned output) are
scored as they are by :func:`neg_log_density_pd`.

Joint covariances of whole paths
--------------------------------
A forecast's covariance over its whole horizon is a stack of
``(2 horizon, 2 horizon)`` matrices ordered step-major, ``[x_1, y_1, x_2,
y_2, ...]``: a grid of the 2x2 blocks above. :func:`joint_step_blocks` reads
its per-step blocks, :func:`block_diagonal_joint` builds the joint of
independent steps, :func:`psd_factor` factors it for drawing whole paths
(*clipped*, by eigendecomposition), and :func:`symmetric_power` and
:func:`correlation_matrix` serve the predictors that assemble one. These work
on matrices of any size.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "VARIANCE_FLOOR",
    "LOG_2PI",
    "symmetrise",
    "det_2x2",
    "det_and_inverse_2x2",
    "symmetric_eigenvalues",
    "PSD_TOLERANCE",
    "psd_defect",
    "clean_covariance",
    "diagonal_covariance",
    "add_to_diagonal",
    "sample_covariance",
    "sample_moments",
    "marginal_std",
    "floored_marginal_std",
    "psd_cholesky",
    "floored_cholesky",
    "whiten",
    "regularised_terms",
    "mahalanobis_sq",
    "neg_log_density",
    "neg_log_density_pd",
    "joint_step_blocks",
    "block_diagonal_joint",
    "psd_factor",
    "eigen_factor",
    "symmetric_power",
    "correlation_matrix",
]

#: Smallest variance (m^2): added to the diagonal by the regularised functions, the floor of the
#: floored ones (squared for the Cholesky pivots) and the default eigenvalue floor of cleaning.
VARIANCE_FLOOR = 1e-12
#: Tolerance of every PSD check (:func:`psd_defect`), relative to each matrix's own scale.
PSD_TOLERANCE = 1e-9
#: The scale below which a matrix counts as zero in :func:`psd_defect` (the smallest normal float).
_TINY_SCALE = float(np.finfo(np.float64).tiny)
#: ``log(2 pi)``, the normalising constant of a bivariate Gaussian density.
LOG_2PI = math.log(2.0 * math.pi)


# ----------------------------------------------------------------- matrices
def symmetrise(m: np.ndarray) -> np.ndarray:
    """The symmetric part ``(m + m^T) / 2`` of square matrices.

    Parameters
    ----------
    m : ndarray, shape (..., d, d)

    Returns
    -------
    ndarray, shape (..., d, d)
    """
    return 0.5 * (m + np.swapaxes(m, -1, -2))


def det_2x2(m: np.ndarray) -> np.ndarray:
    """Determinant ``m00 m11 - m01 m10`` of 2x2 matrices, unregularised.

    Parameters
    ----------
    m : ndarray, shape (..., 2, 2)

    Returns
    -------
    ndarray, shape (...)
    """
    return m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]


def det_and_inverse_2x2(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Determinant and inverse (adjugate over determinant) of invertible 2x2 matrices.

    Nothing is regularised: a singular matrix gives an infinite or NaN inverse.

    Parameters
    ----------
    m : ndarray, shape (..., 2, 2)

    Returns
    -------
    det : ndarray, shape (...)
    inverse : ndarray, shape (..., 2, 2)
    """
    det = det_2x2(m)
    adjugate = np.stack(
        [np.stack([m[..., 1, 1], -m[..., 0, 1]], -1), np.stack([-m[..., 1, 0], m[..., 0, 0]], -1)], -2
    )
    return det, adjugate / det[..., None, None]


def symmetric_eigenvalues(cov: np.ndarray) -> np.ndarray:
    """Eigenvalues, ascending, of the symmetric part of 2x2 matrices (:func:`numpy.linalg.eigvalsh`).

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)

    Returns
    -------
    ndarray, shape (..., 2)
    """
    return np.linalg.eigvalsh(symmetrise(cov))


def psd_defect(matrices: np.ndarray, tol: float = PSD_TOLERANCE) -> tuple[tuple[int, ...], str, str] | None:
    """The first matrix that is not symmetric positive semi-definite, judged relative to its own scale.

    The one PSD check of the toolkit (forecasts, predictor outputs, prediction
    files, recalibrated forecasts). A matrix's scale is the largest absolute
    eigenvalue of its symmetric part (at least the smallest normal float), so
    that a covariance of 1e-14 m^2 is held to the same relative standard as
    one of 1 m^2: no absolute floor lets a tiny indefinite matrix through.
    A matrix fails when its asymmetry ``max |m - m^T|`` exceeds
    ``tol * scale`` or its smallest eigenvalue lies below ``-tol * scale``.

    Parameters
    ----------
    matrices : ndarray, shape (..., d, d)
        Finite square matrices (2x2 per-step covariances, or joint covariances
        of whole paths).
    tol : float
        Relative tolerance on asymmetry and negative eigenvalues.

    Returns
    -------
    (index, defect, detail) or None
        ``None`` when every matrix passes; else the index of the first failing
        matrix in the leading dimensions, ``"not symmetric"`` or ``"not
        positive semi-definite"``, and the figures, e.g. ``"smallest
        eigenvalue -2e-14 at its scale 1e-14"``.
    """
    matrices = np.asarray(matrices, dtype=np.float64)
    lead = matrices.shape[:-2]
    if matrices.size == 0:
        return None
    eig = np.linalg.eigvalsh(symmetrise(matrices))  # (..., d), ascending
    scale = np.maximum(np.abs(eig).max(axis=-1), _TINY_SCALE)
    asym = np.abs(matrices - np.swapaxes(matrices, -1, -2)).max(axis=(-1, -2))
    bad = asym > tol * scale
    if bad.any():
        index = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), lead))
        return index, "not symmetric", f"asymmetry {asym[index]:.3g} at its scale {scale[index]:.3g}"
    bad = eig[..., 0] < -tol * scale
    if bad.any():
        index = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), lead))
        return index, "not positive semi-definite", (f"smallest eigenvalue {eig[index][0]:.3g} "
                                                      f"at its scale {scale[index]:.3g}")
    return None


def clean_covariance(cov: np.ndarray, floor: float = VARIANCE_FLOOR) -> np.ndarray:
    """Symmetrise 2x2 covariances and clip their eigenvalues at ``floor`` (cleaning).

    What a predictor applies to its output: the result is symmetric positive
    definite whatever round-off the input carries. Unlike the regularised
    functions, which add a floor to the variances only while scoring, this
    changes the covariance itself, and only where an eigenvalue is below
    ``floor``.

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)
    floor : float
        Smallest eigenvalue kept (m^2).

    Returns
    -------
    ndarray, shape (..., 2, 2)
        Symmetric positive definite.
    """
    cov = symmetrise(cov)
    eigval, eigvec = np.linalg.eigh(cov)
    eigval = np.clip(eigval, floor, None)
    out = np.einsum("...ik,...k,...jk->...ij", eigvec, eigval, eigvec)
    return symmetrise(out)


def diagonal_covariance(var_x: np.ndarray, var_y: np.ndarray) -> np.ndarray:
    """Cleaned covariances with the given variances on the diagonal and zero correlation.

    Parameters
    ----------
    var_x, var_y : ndarray, shape (...)
        Variances along x and y (m^2).

    Returns
    -------
    ndarray, shape (..., 2, 2)
        Passed through :func:`clean_covariance` (variances below
        :data:`VARIANCE_FLOOR` are raised to it).
    """
    cov = np.zeros(var_x.shape + (2, 2))
    cov[..., 0, 0] = var_x
    cov[..., 1, 1] = var_y
    return clean_covariance(cov)


def add_to_diagonal(cov: np.ndarray, variance: float) -> np.ndarray:
    """A copy of 2x2 matrices with ``variance`` added to both diagonal entries.

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)
    variance : float

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    out = np.array(cov, dtype=np.float64, copy=True)
    out[..., 0, 0] += variance
    out[..., 1, 1] += variance
    return out


def sample_covariance(samples: np.ndarray) -> np.ndarray:
    """Unbiased (``1 / (m - 1)``) covariance of 2-D samples; zero when ``m = 1``.

    The convention of :class:`scipy.stats.gaussian_kde`, which the kernel
    density estimates follow. (A sample forecast's own covariance is the
    population covariance, ``1 / m``, of the MC-dropout paper:
    :func:`toolkit.forecast.moments_from_samples`.)

    Parameters
    ----------
    samples : ndarray, shape (..., m, 2)

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    return sample_moments(samples)[1]


def sample_moments(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean (``samples.mean(axis=-2, keepdims=True)``) and :func:`sample_covariance` of 2-D samples, at once.

    Both are the sums of ``np.mean`` and ``np.einsum("...si,...sj->...ij")``
    over the centred samples, in their order (one sample after the other),
    bit for bit; they run down the first axis of one copy with the samples
    first, so that a short sample axis costs no call per window.

    Parameters
    ----------
    samples : ndarray, shape (..., m, 2)

    Returns
    -------
    mean : ndarray, shape (..., 1, 2)
    cov : ndarray, shape (..., 2, 2)
    """
    samples = np.asarray(samples, dtype=np.float64)
    m = samples.shape[-2]
    first = np.ascontiguousarray(np.moveaxis(samples, -2, 0))  # (m, ..., 2)
    mean = first.sum(axis=0) / m
    centred = first - mean
    x, y = centred[..., 0], centred[..., 1]
    products = np.empty(centred.shape[:-1] + (3,))  # xx, xy, yy of each sample
    np.multiply(x, x, out=products[..., 0])
    np.multiply(x, y, out=products[..., 1])
    np.multiply(y, y, out=products[..., 2])
    sums = products.sum(axis=0)
    scatter = np.empty(sums.shape[:-1] + (2, 2))
    scatter[..., 0, 0] = sums[..., 0]
    scatter[..., 0, 1] = scatter[..., 1, 0] = sums[..., 1]
    scatter[..., 1, 1] = sums[..., 2]
    return mean[..., None, :], scatter / max(m - 1, 1)


# ---------------------------------------------------------- standard deviations
def marginal_std(cov: np.ndarray, axis: int) -> np.ndarray:
    """Standard deviation along one axis, the variance clipped at zero (may be zero).

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)
    axis : int
        0 for x, 1 for y.

    Returns
    -------
    ndarray, shape (...)
    """
    return np.sqrt(np.clip(cov[..., axis, axis], 0.0, None))


def floored_marginal_std(cov: np.ndarray) -> np.ndarray:
    """Standard deviations along x and y, the variances floored at :data:`VARIANCE_FLOOR` (never zero).

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)

    Returns
    -------
    ndarray, shape (..., 2)
    """
    var = np.stack([cov[..., 0, 0], cov[..., 1, 1]], axis=-1)
    return np.sqrt(np.maximum(var, VARIANCE_FLOOR))


# --------------------------------------------------------------- Cholesky
def psd_cholesky(cov: np.ndarray) -> np.ndarray:
    """A lower-triangular factor ``L`` with ``L @ L.T == cov`` for 2x2 PSD matrices (clipped).

    Closed form, robust to singular matrices: negative pivots are clipped at
    zero and a zero first pivot gives a zero first column, so a singular
    covariance gets a singular factor (sampling stays exact).

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    a = np.clip(cov[..., 0, 0], 0.0, None)
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    c = np.clip(cov[..., 1, 1], 0.0, None)
    l11 = np.sqrt(a)
    safe = np.where(l11 > 0, l11, 1.0)
    l21 = np.where(l11 > 0, b / safe, 0.0)
    l22 = np.sqrt(np.clip(c - l21**2, 0.0, None))
    out = np.zeros(cov.shape, dtype=np.float64)
    out[..., 0, 0] = l11
    out[..., 1, 0] = l21
    out[..., 1, 1] = l22
    return out


def floored_cholesky(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entries of the lower Cholesky factor of 2x2 SPD matrices, pivots floored (invertible).

    Both pivots are at least ``VARIANCE_FLOOR**2`` before their square root,
    so that the factor can always be inverted (:func:`whiten`); for a
    well-conditioned matrix the factor is exact.

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)

    Returns
    -------
    l11, l21, l22 : ndarray, shape (...)
        ``L = [[l11, 0], [l21, l22]]``.
    """
    a = cov[..., 0, 0]
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    c = cov[..., 1, 1]
    l11 = np.sqrt(np.maximum(a, VARIANCE_FLOOR**2))
    l21 = b / l11
    l22 = np.sqrt(np.maximum(c - l21 * l21, VARIANCE_FLOOR**2))
    return l11, l21, l22


def whiten(diff: np.ndarray, l11: np.ndarray, l21: np.ndarray, l22: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``L^-1 diff`` by forward substitution, with ``L = [[l11, 0], [l21, l22]]``.

    Parameters
    ----------
    diff : ndarray, shape (..., 2)
        Differences from the mean.
    l11, l21, l22 : ndarray
        Factor entries (:func:`floored_cholesky`), broadcasting against ``diff[..., 0]``.

    Returns
    -------
    u0, u1 : ndarray, shape (...)
        Whitened coordinates.
    """
    u0 = diff[..., 0] / l11
    u1 = (diff[..., 1] - l21 * u0) / l22
    return u0, u1


# ------------------------------------------------- distances and densities
def regularised_terms(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Entries and determinant of 2x2 covariances regularised for scoring.

    ``a = cov00 + VARIANCE_FLOOR``, ``b = (cov01 + cov10) / 2``,
    ``c = cov11 + VARIANCE_FLOOR`` and ``det = a c - b^2``, a non-positive
    determinant replaced by ``VARIANCE_FLOOR**2``: any forecast, even a
    singular one, gets a finite distance and density.

    Parameters
    ----------
    cov : ndarray, shape (..., 2, 2)

    Returns
    -------
    a, b, c, det : ndarray, shape (...)
    """
    a = cov[..., 0, 0] + VARIANCE_FLOOR
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    c = cov[..., 1, 1] + VARIANCE_FLOOR
    det = a * c - b * b
    det = np.where(det > 0, det, VARIANCE_FLOOR**2)
    return a, b, c, det


def _quadratic_form(a: np.ndarray, b: np.ndarray, c: np.ndarray, det: np.ndarray, diff: np.ndarray) -> np.ndarray:
    """``diff^T [[a, b], [b, c]]^-1 diff`` through the adjugate, ``(...)``."""
    d = diff
    return (c * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det


def mahalanobis_sq(diff: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance ``diff^T cov^-1 diff`` of regularised covariances.

    Parameters
    ----------
    diff : ndarray, shape (..., 2)
        Truth minus mean.
    cov : ndarray, shape (..., 2, 2)
        Regularised as in :func:`regularised_terms`.

    Returns
    -------
    ndarray, shape (...)
    """
    a, b, c, det = regularised_terms(cov)
    return _quadratic_form(a, b, c, det, diff)


def neg_log_density(diff: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Negative log-density of ``N(0, cov)`` at ``diff`` with regularised covariances (nats).

    ``log(2 pi) + log(det) / 2 + d^2 / 2`` with ``det`` and ``d^2`` of
    :func:`regularised_terms`: finite for every forecast, as a metric must be.

    Parameters
    ----------
    diff : ndarray, shape (..., 2)
    cov : ndarray, shape (..., 2, 2)

    Returns
    -------
    ndarray, shape (...)
    """
    a, b, c, det = regularised_terms(cov)
    d2 = _quadratic_form(a, b, c, det, diff)
    return LOG_2PI + 0.5 * np.log(det) + 0.5 * d2


def neg_log_density_pd(diff: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Negative log-density of ``N(0, cov)`` at ``diff`` for positive definite covariances (nats).

    Nothing is added to the variances (a likelihood being maximised must be
    that of the covariance as given); the determinant is only kept at least
    ``1e-300`` so that its logarithm stays finite.

    Parameters
    ----------
    diff : ndarray, shape (..., 2)
    cov : ndarray, shape (..., 2, 2)
        Broadcast to ``diff.shape + (2,)`` (e.g. ``(horizon, 2, 2)`` shared by all windows).

    Returns
    -------
    ndarray, shape of ``diff[..., 0]``
    """
    cov = np.broadcast_to(cov, diff.shape + (2,))
    a, b, c = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    det = np.maximum(a * c - b * b, 1e-300)
    maha = _quadratic_form(a, b, c, det, diff)
    return LOG_2PI + 0.5 * np.log(det) + 0.5 * maha


# ------------------------------------------------------ joint covariances of whole paths
def joint_step_blocks(joint: np.ndarray) -> np.ndarray:
    """The per-step 2x2 blocks on the diagonal of step-major joint covariances.

    Parameters
    ----------
    joint : ndarray, shape (n, 2 horizon, 2 horizon)
        Ordered ``[x_1, y_1, x_2, y_2, ...]``.

    Returns
    -------
    ndarray, shape (n, horizon, 2, 2)
    """
    n, size, _ = joint.shape
    horizon = size // 2
    blocks = joint.reshape(n, horizon, 2, horizon, 2)
    steps = np.arange(horizon)
    return np.ascontiguousarray(blocks[:, steps, :, steps, :].transpose(1, 0, 2, 3))


def block_diagonal_joint(cov: np.ndarray) -> np.ndarray:
    """Step-major joint covariances with the per-step blocks on the diagonal and zero elsewhere.

    The joint distribution implied by per-step Gaussians drawn independently.

    Parameters
    ----------
    cov : ndarray, shape (n, horizon, 2, 2)

    Returns
    -------
    ndarray, shape (n, 2 horizon, 2 horizon)
    """
    n, horizon = cov.shape[:2]
    out = np.zeros((n, horizon, 2, horizon, 2))
    steps = np.arange(horizon)
    out[:, steps, :, steps, :] = np.swapaxes(cov, 0, 1)
    return out.reshape(n, 2 * horizon, 2 * horizon)


def psd_factor(cov: np.ndarray) -> np.ndarray:
    """A factor ``A`` with ``A @ A.T == cov`` for symmetric PSD matrices (clipped).

    From the eigendecomposition, negative round-off eigenvalues set to zero,
    so that a singular covariance draws exactly from its degenerate Gaussian.

    Parameters
    ----------
    cov : ndarray, shape (..., d, d)

    Returns
    -------
    ndarray, shape (..., d, d)
    """
    eigval, eigvec = np.linalg.eigh(symmetrise(cov))
    return eigen_factor(eigval, eigvec)


def eigen_factor(eigval: np.ndarray, eigvec: np.ndarray) -> np.ndarray:
    """:func:`psd_factor` from a decomposition ``np.linalg.eigh(symmetrise(cov))`` already made.

    Parameters
    ----------
    eigval : ndarray, shape (..., d)
    eigvec : ndarray, shape (..., d, d)

    Returns
    -------
    ndarray, shape (..., d, d)
    """
    return eigvec * np.sqrt(np.clip(eigval, 0.0, None))[..., None, :]


def symmetric_power(cov: np.ndarray, power: float, floor: float = VARIANCE_FLOOR) -> np.ndarray:
    """Symmetric matrix power of SPD matrices by eigendecomposition, eigenvalues floored at ``floor``.

    Parameters
    ----------
    cov : ndarray, shape (..., d, d)
    power : float
        E.g. ``0.5`` for the symmetric square root, ``-0.5`` for its inverse.

    Returns
    -------
    ndarray, shape (..., d, d)
    """
    eigval, eigvec = np.linalg.eigh(symmetrise(cov))
    eigval = np.clip(eigval, floor, None) ** power
    return np.einsum("...ik,...k,...jk->...ij", eigvec, eigval, eigvec)


def correlation_matrix(cov: np.ndarray) -> np.ndarray:
    """Correlation matrices of covariances; a zero variance gives a unit diagonal and no correlation.

    Parameters
    ----------
    cov : ndarray, shape (..., d, d)

    Returns
    -------
    ndarray, shape (..., d, d)
        Symmetric, unit diagonal.
    """
    sd = np.sqrt(np.clip(np.diagonal(cov, axis1=-2, axis2=-1), 0.0, None))
    safe = np.where(sd > 0, sd, 1.0)
    corr = cov / safe[..., :, None] / safe[..., None, :]
    corr = symmetrise(corr)
    idx = np.arange(cov.shape[-1])
    corr[..., idx, idx] = 1.0
    return corr
