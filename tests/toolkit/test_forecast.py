"""The Forecast type: shape checks, moments of samples, sampling, validation."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import PredictorError
from toolkit.forecast import MIN_SAMPLES, Forecast, moments_from_samples
from toolkit.predictors.base import check_forecast


def _cov(n: int, horizon: int) -> np.ndarray:
    cov = np.zeros((n, horizon, 2, 2))
    cov[..., 0, 0] = 1.0
    cov[..., 1, 1] = 2.0
    cov[..., 0, 1] = cov[..., 1, 0] = 0.5
    return cov


# ------------------------------------------------------------------- shapes
@pytest.mark.parametrize(
    "kwargs, seen",
    [
        ({"mean": np.zeros((3, 12))}, r"\(3, 12\)"),
        ({"mean": np.zeros((3, 12, 3))}, r"\(3, 12, 3\)"),
        ({"mean": np.zeros((3, 12, 2)), "cov": np.zeros((3, 12, 2))}, r"\(3, 12, 2\)"),
        ({"mean": np.zeros((3, 12, 2)), "cov": np.zeros((3, 11, 2, 2))}, r"\(3, 11, 2, 2\)"),
        ({"mean": np.zeros((3, 12, 2)), "samples": np.zeros((3, 12, 2))}, r"\(3, 12, 2\)"),
        ({"mean": np.zeros((3, 12, 2)), "samples": np.zeros((2, 5, 12, 2))}, r"\(2, 5, 12, 2\)"),
        ({"mean": np.zeros((3, 12, 2)), "samples": np.zeros((3, 5, 10, 2))}, r"\(3, 5, 10, 2\)"),
        ({"mean": np.zeros((3, 12, 2)), "samples": np.zeros((3, 0, 12, 2))}, r"at least one sample"),
    ],
)
def test_shape_errors_name_the_shapes(kwargs, seen):
    with pytest.raises(ValueError, match=seen):
        Forecast(**kwargs)


def test_expected_shape_is_named_too():
    with pytest.raises(ValueError, match=r"\(3, 12, 2, 2\)"):
        Forecast(mean=np.zeros((3, 12, 2)), cov=np.zeros((3, 12, 3, 3)))


def test_sizes_and_flags():
    f = Forecast(mean=np.zeros((4, 6, 2)), cov=_cov(4, 6))
    assert (f.n, f.horizon, f.is_probabilistic) == (4, 6, True)
    d = Forecast(mean=np.zeros((4, 6, 2)))
    assert not d.is_probabilistic and d.cov is None and d.samples is None


# --------------------------------------------------------- moments of samples
def test_moments_use_one_over_n():
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(3, 7, 4, 2)) * np.array([1.0, 3.0]) + 5.0
    mean, cov = moments_from_samples(samples)
    np.testing.assert_allclose(mean, samples.mean(axis=1))
    for i in range(3):
        for h in range(4):
            expected = np.cov(samples[i, :, h].T, bias=True)
            np.testing.assert_allclose(cov[i, h], expected, atol=1e-12)
            assert not np.allclose(cov[i, h], np.cov(samples[i, :, h].T, bias=False))


def test_sample_forecast_derives_its_covariance():
    rng = np.random.default_rng(1)
    samples = rng.normal(size=(2, 10, 3, 2))
    mean, cov = moments_from_samples(samples)
    f = Forecast(mean=mean, samples=samples)
    assert f.is_probabilistic
    np.testing.assert_allclose(f.cov, cov)
    np.testing.assert_allclose(f.cov[1, 2], np.cov(samples[1, :, 2].T, bias=True))


def test_one_sample_gives_zero_covariance_and_fails_the_check():
    samples = np.ones((2, 1, 3, 2))
    f = Forecast(mean=np.ones((2, 3, 2)), samples=samples)
    np.testing.assert_array_equal(f.cov, np.zeros((2, 3, 2, 2)))
    with pytest.raises(ValueError, match=f"1 sample.*fewer than the {MIN_SAMPLES}"):
        f.check()


@pytest.mark.parametrize("n_samples", [1, 2])
def test_a_predictor_giving_fewer_samples_than_the_minimum_is_refused_by_name(n_samples):
    samples = np.random.default_rng(0).normal(size=(2, n_samples, 3, 2))
    with pytest.raises(PredictorError, match=f"'few'.*{n_samples} sample"):
        check_forecast(Forecast(mean=samples.mean(axis=1), samples=samples), 2, 3, "few")
    enough = np.random.default_rng(0).normal(size=(2, MIN_SAMPLES, 3, 2))
    check_forecast(Forecast(mean=enough.mean(axis=1), samples=enough), 2, 3, "few")


@pytest.mark.parametrize("scale", [1.0, 1e-14, 1e-200])
def test_an_indefinite_covariance_is_refused_at_any_scale(scale):
    indefinite = scale * np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 scale and -scale
    cov = np.broadcast_to(indefinite, (2, 3, 2, 2)).copy()
    with pytest.raises(ValueError, match="not positive semi-definite.*window 0, step 0"):
        Forecast(mean=np.zeros((2, 3, 2)), cov=cov).check()
    steps = np.array([[1.0, 0.9, 0.9], [0.9, 1.0, -0.9], [0.9, -0.9, 1.0]])  # PSD blocks, indefinite whole
    joint = np.broadcast_to(scale * np.kron(steps, np.eye(2)), (2, 6, 6)).copy()
    with pytest.raises(ValueError, match="joint_cov.*not positive semi-definite"):
        Forecast(mean=np.zeros((2, 3, 2)), joint_cov=joint).check()
    Forecast(mean=np.zeros((2, 3, 2)), cov=scale * _cov(2, 3)).check()


def test_a_tiny_step_covariance_is_judged_on_its_own_scale_not_its_window():
    cov = _cov(1, 2)
    cov[0, 1] = 1e-12 * np.array([[1.0, 2.0], [2.0, 1.0]])  # indefinite, 1e12 times smaller than step 0
    with pytest.raises(ValueError, match="window 0, step 1"):
        Forecast(mean=np.zeros((1, 2, 2)), cov=cov).check()


def test_explicit_covariance_wins_over_samples():
    samples = np.random.default_rng(2).normal(size=(2, 5, 3, 2))
    f = Forecast(mean=samples.mean(axis=1), cov=_cov(2, 3), samples=samples)
    np.testing.assert_array_equal(f.cov, _cov(2, 3))


# ---------------------------------------------------------------- sampling
def test_draw_samples_reproducible_per_seed():
    f = Forecast(mean=np.zeros((3, 4, 2)), cov=_cov(3, 4))
    a, b = f.draw_samples(50, seed=7), f.draw_samples(50, seed=7)
    assert a.shape == (3, 50, 4, 2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, f.draw_samples(50, seed=8))


def test_draw_samples_have_the_covariance_at_large_n():
    mean = np.array([[[1.0, -2.0], [3.0, 4.0]]])
    cov = np.array([[[[2.0, 1.2], [1.2, 1.0]], [[0.5, -0.3], [-0.3, 4.0]]]])
    draws = Forecast(mean=mean, cov=cov).draw_samples(40000, seed=0)
    emp_mean, emp_cov = moments_from_samples(draws)
    np.testing.assert_allclose(emp_mean, mean, atol=0.05)
    np.testing.assert_allclose(emp_cov, cov, atol=0.06)


def test_draw_samples_of_a_singular_covariance():
    cov = np.zeros((1, 1, 2, 2))
    cov[0, 0] = [[1.0, 1.0], [1.0, 1.0]]  # x == y exactly
    draws = Forecast(mean=np.zeros((1, 1, 2)), cov=cov).draw_samples(500, seed=3)
    assert np.all(np.isfinite(draws))
    np.testing.assert_allclose(draws[..., 0], draws[..., 1], atol=1e-12)


def test_sample_forecast_returns_its_own_samples():
    samples = np.random.default_rng(4).normal(size=(2, 6, 3, 2))
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    np.testing.assert_array_equal(f.draw_samples(4, seed=0), samples[:, :4])
    np.testing.assert_array_equal(f.draw_samples(100, seed=9), samples)


def test_deterministic_forecast_cannot_be_sampled():
    with pytest.raises(ValueError, match="deterministic"):
        Forecast(mean=np.zeros((1, 2, 2))).draw_samples(3, seed=0)


# -------------------------------------------------------------- validation
def test_check_accepts_a_valid_forecast():
    Forecast(mean=np.zeros((2, 3, 2)), cov=_cov(2, 3)).check()
    Forecast(mean=np.zeros((2, 3, 2))).check()


def test_check_catches_nan_mean():
    mean = np.zeros((3, 2, 2))
    mean[1, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"mean.*non-finite.*window 1"):
        Forecast(mean=mean).check()


def test_check_catches_infinite_covariance_and_samples():
    cov = _cov(2, 3)
    cov[1, 2, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"cov.*non-finite.*window 1"):
        Forecast(mean=np.zeros((2, 3, 2)), cov=cov).check()
    samples = np.zeros((2, 4, 3, 2))
    samples[0, 1, 1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        Forecast(mean=np.zeros((2, 3, 2)), cov=_cov(2, 3), samples=samples).check()


def test_check_catches_non_psd():
    cov = _cov(3, 2)
    cov[2, 1] = [[1.0, 2.0], [2.0, 1.0]]  # eigenvalues 3 and -1
    with pytest.raises(ValueError, match=r"positive semi-definite.*window 2"):
        Forecast(mean=np.zeros((3, 2, 2)), cov=cov).check()
    cov = _cov(3, 2)
    cov[0, 0, 1, 1] = -0.1
    with pytest.raises(ValueError, match="positive semi-definite"):
        Forecast(mean=np.zeros((3, 2, 2)), cov=cov).check()


def test_one_huge_window_does_not_excuse_a_negative_eigenvalue_elsewhere():
    """A variance of 1e12 in window 0 once widened the tolerance of every window to -1000."""
    cov = _cov(3, 2)
    cov[0] = 1e12 * np.eye(2)
    cov[2, 1] = [[1.0, 1001.0], [1001.0, 1.0]]  # smallest eigenvalue -1000
    with pytest.raises(ValueError, match=r"positive semi-definite.*window 2, step 1"):
        Forecast(mean=np.zeros((3, 2, 2)), cov=cov).check()
    cov[2, 1] = [[1.0, 0.0], [0.0, -1e-3]]
    with pytest.raises(ValueError, match=r"positive semi-definite.*window 2"):
        Forecast(mean=np.zeros((3, 2, 2)), cov=cov).check()
    # rounding noise at each window's own scale still passes, large and small alike
    cov[2, 1] = [[1e-6, 0.0], [0.0, -1e-16]]
    cov[0, 0] = [[1e12, 0.0], [0.0, -1.0]]
    Forecast(mean=np.zeros((3, 2, 2)), cov=cov).check()


def test_asymmetry_is_judged_per_window():
    cov = _cov(2, 2)
    cov[0] = 1e12 * np.eye(2)
    cov[1, 0, 0, 1] = 0.6  # 0.1 off in a window of scale 2
    with pytest.raises(ValueError, match=r"symmetric.*window 1"):
        Forecast(mean=np.zeros((2, 2, 2)), cov=cov).check()


def test_check_catches_asymmetric_covariance():
    cov = _cov(2, 2)
    cov[1, 0, 0, 1] = 0.9
    with pytest.raises(ValueError, match=r"symmetric.*window 1"):
        Forecast(mean=np.zeros((2, 2, 2)), cov=cov).check()


def test_subset_keeps_every_part():
    samples = np.random.default_rng(5).normal(size=(4, 3, 2, 2))
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    part = f.subset(np.array([3, 1]))
    np.testing.assert_array_equal(part.samples, samples[[3, 1]])
    np.testing.assert_allclose(part.cov, f.cov[[3, 1]])


def test_from_samples_uses_population_moments() -> None:
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(3, 7, 4, 2))
    f = Forecast.from_samples(samples)
    np.testing.assert_allclose(f.mean, samples.mean(axis=1))
    ref = np.cov(samples[1, :, 2].T, bias=True)
    np.testing.assert_allclose(f.cov[1, 2], ref)
    with pytest.raises(ValueError, match="shape"):
        Forecast.from_samples(samples[..., 0])
