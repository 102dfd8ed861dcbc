"""Tests of the joint covariance of :class:`toolkit.forecast.Forecast`: shapes, ordering, checks, sampling."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.forecast import Forecast
from toolkit.gaussian import block_diagonal_joint, joint_step_blocks


def _random_joint(n: int, horizon: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, 2 * horizon, 2 * horizon))
    return a @ np.swapaxes(a, -1, -2) / (2 * horizon)


def test_per_step_cov_is_the_diagonal_blocks_in_step_major_order():
    joint = _random_joint(3, 4)
    f = Forecast(mean=np.zeros((3, 4, 2)), joint_cov=joint)
    # step t, axis a is row 2 t + a
    assert f.cov[1, 2, 0, 1] == joint[1, 4, 5]
    assert f.cov[2, 3, 1, 1] == joint[2, 7, 7]
    np.testing.assert_array_equal(joint_step_blocks(joint), f.cov)
    assert f.sample_kind == "joint"


def test_five_dimensional_form_is_the_same_ordering():
    joint = _random_joint(2, 3)
    five = joint.reshape(2, 3, 2, 3, 2)
    f = Forecast(mean=np.zeros((2, 3, 2)), joint_cov=five)
    np.testing.assert_array_equal(f.joint_cov, joint)
    assert five[1, 2, 0, 1, 1] == f.joint_cov[1, 4, 3]


def test_wrong_shape_names_the_shapes():
    with pytest.raises(ValueError, match=r"\(2, 6, 6\).*got \(2, 6, 5\)"):
        Forecast(mean=np.zeros((2, 3, 2)), joint_cov=np.zeros((2, 6, 5)))
    with pytest.raises(ValueError, match=r"got \(3, 6, 6\)"):
        Forecast(mean=np.zeros((2, 3, 2)), joint_cov=np.zeros((3, 6, 6)))


def test_cov_must_agree_with_the_joint_blocks():
    joint = _random_joint(2, 3)
    blocks = joint_step_blocks(joint)
    Forecast(mean=np.zeros((2, 3, 2)), cov=blocks * (1 + 1e-12), joint_cov=joint)
    with pytest.raises(ValueError, match="disagrees .* window 1"):
        bad = blocks.copy()
        bad[1, 0, 0, 0] *= 1.01
        Forecast(mean=np.zeros((2, 3, 2)), cov=bad, joint_cov=joint)


def test_psd_is_checked_per_window_relative_to_its_scale():
    joint = _random_joint(3, 2)
    joint[2] *= 1e-6  # a small window: its own scale sets the tolerance
    Forecast(mean=np.zeros((3, 2, 2)), joint_cov=joint).check()
    # per-step blocks PSD, whole path not: x at step 1 and step 2 "correlated" beyond 1
    bad = block_diagonal_joint(np.broadcast_to(1e-6 * np.eye(2), (3, 2, 2, 2)).copy())
    bad[2, 0, 2] = bad[2, 2, 0] = 2e-6
    f = Forecast(mean=np.zeros((3, 2, 2)), joint_cov=bad)
    with pytest.raises(ValueError, match=r"joint_cov \(3, 4, 4\) is not positive semi-definite \(first in window 2"):
        f.check()
    asym = joint.copy()
    asym[0, 0, 1] += 1e-3
    with pytest.raises(ValueError, match="not symmetric .*window 0"):
        Forecast(mean=np.zeros((3, 2, 2)), joint_cov=asym).check()
    nan = joint.copy()
    nan[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match="joint_cov .* non-finite"):
        Forecast(mean=np.zeros((3, 2, 2)), joint_cov=nan).check()


def test_whole_paths_are_drawn_from_the_joint_with_the_seed():
    joint = _random_joint(2, 3, seed=4)
    mean = np.arange(12.0).reshape(2, 3, 2)
    f = Forecast(mean=mean, joint_cov=joint)
    s = f.draw_samples(40000, seed=7)
    np.testing.assert_array_equal(s, f.draw_samples(40000, seed=7))
    assert s.shape == (2, 40000, 3, 2)
    flat = s.reshape(2, 40000, 6)
    for i in range(2):
        emp = np.cov(flat[i].T)
        tol = 5 * np.sqrt((np.outer(np.diag(joint[i]), np.diag(joint[i])) + joint[i] ** 2) / 40000)
        assert np.all(np.abs(emp - joint[i]) < tol)
        np.testing.assert_allclose(flat[i].mean(axis=0), mean[i].reshape(-1), atol=0.05)


def test_per_step_view_and_sample_kinds():
    joint = _random_joint(2, 3)
    f = Forecast(mean=np.zeros((2, 3, 2)), joint_cov=joint)
    g = f.per_step()
    assert g.joint_cov is None and g.sample_kind == "per-step"
    np.testing.assert_array_equal(g.cov, f.cov)
    np.testing.assert_array_equal(g.path_cov(), block_diagonal_joint(f.cov))
    assert Forecast.from_samples(np.zeros((2, 5, 3, 2))).sample_kind == "native"
    assert Forecast(mean=np.zeros((2, 3, 2))).sample_kind is None


def test_subset_and_with_joint_cov_keep_the_joint():
    joint = _random_joint(4, 3)
    f = Forecast(mean=np.zeros((4, 3, 2)), joint_cov=joint)
    sub = f.subset(np.array([3, 1]))
    np.testing.assert_array_equal(sub.joint_cov, joint[[3, 1]])
    np.testing.assert_array_equal(sub.cov, f.cov[[3, 1]])
    assert f.with_cov(f.cov).joint_cov is None
    np.testing.assert_array_equal(f.with_joint_cov(2 * joint).cov, 2 * f.cov)


def test_variance_scaling_scales_the_joint_and_keeps_its_correlations():
    from toolkit.predictors.recalibration import scale_forecast

    joint = _random_joint(2, 3, seed=5)
    f = Forecast(mean=np.zeros((2, 3, 2)), joint_cov=joint)
    factors = np.array([1.0, 4.0, 9.0])
    g = scale_forecast(f, factors)
    np.testing.assert_allclose(g.cov, f.cov * factors[None, :, None, None], rtol=1e-12)
    sd_f, sd_g = np.sqrt(np.diagonal(joint, axis1=1, axis2=2)), np.sqrt(np.diagonal(g.joint_cov, axis1=1, axis2=2))
    np.testing.assert_allclose(g.joint_cov / (sd_g[:, :, None] * sd_g[:, None, :]),
                               joint / (sd_f[:, :, None] * sd_f[:, None, :]), rtol=1e-12)
    assert g.sample_kind == "joint"


def test_draw_paths_with_the_joint_factor_is_draw_samples():
    from toolkit.gaussian import eigen_factor, psd_factor, symmetrise

    joint = _random_joint(5, 3, seed=2)
    f = Forecast(mean=np.arange(30.0).reshape(5, 3, 2), joint_cov=joint)
    want = f.draw_samples(9, seed=3)
    np.testing.assert_array_equal(f.draw_paths(psd_factor(joint), 9, seed=3), want)
    np.testing.assert_array_equal(f.draw_paths(eigen_factor(*np.linalg.eigh(symmetrise(joint))), 9, seed=3), want)
    assert not np.array_equal(f.draw_paths(psd_factor(joint), 9, seed=4), want)


@pytest.mark.parametrize("n, n_samples, horizon", [(1, 1, 1), (7, 3, 12), (256, 32, 12), (3, 40, 5)])
def test_per_step_draws_are_the_cholesky_factors_times_the_seeded_normals(n, n_samples, horizon):
    """mean + L z at each step, summed as np.einsum sums it: the same bits, singular covariances too."""
    from toolkit.gaussian import psd_cholesky

    rng = np.random.default_rng(n + horizon)
    b = rng.standard_normal((n, horizon, 2, 3))
    cov = b @ np.swapaxes(b, -1, -2) * rng.choice([1e-6, 1.0, 1e4])
    cov[0, 0] = [[4.0, 2.0], [2.0, 1.0]]  # singular: a line
    mean = rng.standard_normal((n, horizon, 2)) * 10
    f = Forecast(mean=mean, cov=cov)
    z = np.random.default_rng(11).standard_normal((n, n_samples, horizon, 2))
    want = mean[:, None] + np.einsum("nhij,nshj->nshi", psd_cholesky(cov), z)
    got = f.draw_samples(n_samples, seed=11)
    assert got.shape == (n, n_samples, horizon, 2)
    np.testing.assert_array_equal(got, want)
