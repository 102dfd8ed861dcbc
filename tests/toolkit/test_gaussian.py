"""2x2 Gaussian algebra (toolkit.gaussian) against numpy's linear algebra and scipy's densities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from tests.toolkit.three_windows import COV, MEAN, TRUTH
from toolkit import gaussian


def _spd(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, 2, 2))
    return a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)


def test_det_and_inverse_against_numpy():
    m = np.random.default_rng(0).normal(size=(7, 3, 2, 2))
    det, inv = gaussian.det_and_inverse_2x2(m)
    np.testing.assert_allclose(gaussian.det_2x2(m), np.linalg.det(m), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(det, np.linalg.det(m), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(inv, np.linalg.inv(m), rtol=1e-9, atol=1e-12)


def test_symmetrise_and_eigenvalues():
    m = np.random.default_rng(1).normal(size=(5, 2, 2))
    sym = gaussian.symmetrise(m)
    np.testing.assert_array_equal(sym, np.swapaxes(sym, -1, -2))
    np.testing.assert_allclose(gaussian.symmetric_eigenvalues(m), np.linalg.eigvalsh(sym))


def test_clean_covariance_makes_psd():
    bad = np.array([[[1.0, 2.0], [2.0 + 1e-9, 1.0]]])  # eigenvalues 3 and -1, slightly asymmetric
    out = gaussian.clean_covariance(bad, floor=1e-6)
    np.testing.assert_allclose(out, np.swapaxes(out, -1, -2))
    assert np.linalg.eigvalsh(out).min() >= 1e-6 - 1e-15


def test_clean_covariance_keeps_a_positive_definite_matrix():
    cov = _spd(6, 2)
    np.testing.assert_allclose(gaussian.clean_covariance(cov), cov, rtol=1e-12, atol=1e-14)


def test_diagonal_covariance():
    out = gaussian.diagonal_covariance(np.array([1.0, 0.0]), np.array([4.0, 2.0]))
    np.testing.assert_allclose(out, [np.diag([1.0, 4.0]), np.diag([gaussian.VARIANCE_FLOOR, 2.0])], atol=1e-15)
    assert np.linalg.eigvalsh(out).min() > 0


def test_add_to_diagonal_copies():
    cov = _spd(3, 3)
    out = gaussian.add_to_diagonal(cov, 0.5)
    np.testing.assert_allclose(out - cov, np.broadcast_to(0.5 * np.eye(2), cov.shape))
    assert out is not cov and not np.shares_memory(out, cov)


def test_sample_covariance_is_unbiased_like_numpy():
    samples = np.random.default_rng(4).normal(size=(3, 9, 2))
    ref = np.stack([np.cov(s.T) for s in samples])
    np.testing.assert_allclose(gaussian.sample_covariance(samples), ref, rtol=1e-12)
    np.testing.assert_array_equal(gaussian.sample_covariance(samples[:, :1]), np.zeros((3, 2, 2)))


def test_marginal_std_clips_and_floored_std_floors():
    cov = np.array([[[4.0, 0.0], [0.0, -1e-20]], [[0.0, 0.0], [0.0, 9.0]]])
    np.testing.assert_array_equal(gaussian.marginal_std(cov, 0), [2.0, 0.0])
    np.testing.assert_array_equal(gaussian.marginal_std(cov, 1), [0.0, 3.0])
    np.testing.assert_allclose(gaussian.floored_marginal_std(cov), [[2.0, 1e-6], [1e-6, 3.0]])


def test_psd_cholesky_against_numpy_and_on_singular_matrices():
    cov = _spd(8, 5)
    np.testing.assert_allclose(gaussian.psd_cholesky(cov), np.linalg.cholesky(cov), rtol=1e-12, atol=1e-14)
    singular = np.array([[[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 4.0]], [[-1e-18, 0.0], [0.0, 0.0]]])
    chol = gaussian.psd_cholesky(singular)
    assert np.all(np.isfinite(chol))
    np.testing.assert_allclose(chol @ np.swapaxes(chol, -1, -2), np.clip(singular, 0.0, None), atol=1e-15)


def test_floored_cholesky_and_whiten():
    cov = _spd(8, 6)
    l11, l21, l22 = gaussian.floored_cholesky(cov)
    ref = np.linalg.cholesky(cov)
    np.testing.assert_allclose(np.stack([l11, l21, l22], -1),
                               np.stack([ref[:, 0, 0], ref[:, 1, 0], ref[:, 1, 1]], -1), rtol=1e-12)
    diff = np.random.default_rng(7).normal(size=(8, 2))
    u = np.stack(gaussian.whiten(diff, l11, l21, l22), -1)
    np.testing.assert_allclose(u, np.linalg.solve(ref, diff[..., None])[..., 0], rtol=1e-10, atol=1e-12)
    # a zero covariance still gives an invertible factor
    z11, z21, z22 = gaussian.floored_cholesky(np.zeros((1, 2, 2)))
    assert z11[0] > 0 and z22[0] > 0 and z21[0] == 0


def test_mahalanobis_and_densities_on_the_three_windows():
    diff = TRUTH - MEAN
    np.testing.assert_allclose(gaussian.mahalanobis_sq(diff, COV), [[13, 6.25], [9, 0.16], [0, 6.857142857]],
                               rtol=1e-9)
    ref = np.array([[-multivariate_normal(MEAN[i, t], COV[i, t]).logpdf(TRUTH[i, t]) for t in range(2)]
                    for i in range(3)])
    np.testing.assert_allclose(gaussian.neg_log_density(diff, COV), ref, rtol=1e-9)
    np.testing.assert_allclose(gaussian.neg_log_density_pd(diff, COV), ref, rtol=1e-12)


def test_regularisation_keeps_singular_covariances_finite():
    zero = np.zeros((2, 2, 2))
    diff = np.array([[0.0, 0.0], [1e-3, 0.0]])
    a, b, c, det = gaussian.regularised_terms(zero)
    np.testing.assert_array_equal(a, [1e-12, 1e-12])
    assert np.all(det > 0)
    assert np.all(np.isfinite(gaussian.neg_log_density(diff, zero)))
    d2 = gaussian.mahalanobis_sq(diff, zero)
    assert d2[0] == 0 and d2[1] == pytest.approx(1e-6 / 1e-12)


def test_neg_log_density_pd_broadcasts_a_shared_covariance():
    cov = _spd(3, 8)  # (horizon, 2, 2) shared by every window
    diff = np.random.default_rng(9).normal(size=(4, 3, 2))
    shared = gaussian.neg_log_density_pd(diff, cov)
    full = gaussian.neg_log_density_pd(diff, np.broadcast_to(cov, (4, 3, 2, 2)))
    assert shared.shape == (4, 3)
    np.testing.assert_array_equal(shared, full)


@pytest.mark.parametrize("shape, moved", [((1, 2), False), ((7, 2), False), ((4, 3, 32, 2), False),
                                          ((2000, 2), False), ((3, 40, 5, 2), True), ((6, 12, 16, 2), True)])
def test_sample_covariance_is_the_einsum_scatter_bit_for_bit(shape, moved):
    """The mean and the products summed sample after sample, as np.mean and np.einsum sum them (views too)."""
    from toolkit.gaussian import sample_covariance

    rng = np.random.default_rng(len(shape))
    samples = rng.standard_normal(shape) * 50.0 + 3.0
    if moved:
        samples = np.moveaxis(samples, 1, 2)  # (3, 5, 40, 2), not contiguous
    m = samples.shape[-2]
    centred = samples - samples.mean(axis=-2, keepdims=True)
    want = np.einsum("...si,...sj->...ij", centred, centred) / max(m - 1, 1)
    got = sample_covariance(samples)
    np.testing.assert_array_equal(got, want)
    assert got.shape == samples.shape[:-2] + (2, 2) and np.array_equal(got, np.swapaxes(got, -1, -2))
    mean, cov = gaussian.sample_moments(samples)
    assert mean.shape == samples.shape[:-2] + (1, 2)
    assert mean.tobytes() == samples.mean(axis=-2, keepdims=True).tobytes() and cov.tobytes() == want.tobytes()
