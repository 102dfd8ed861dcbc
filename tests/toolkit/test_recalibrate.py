"""Recalibration wrappers (toolkit.predictors.recalibration) and their composite names (toolkit.predictors.registry)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.toolkit.test_metrics_calibration import OracleKalman, known_truth_windows
from toolkit.errors import ConfigError, NotFittedError, PredictorError, RegistryError
from toolkit.forecast import Forecast
from toolkit.metrics.calibration import (
    gaussian_ellipse_coverage,
    mean_absolute_calibration_error,
)
from toolkit.predictors.conformance import check_predictor, default_data
from toolkit.predictors.recalibration import (
    ConformalRegions,
    VarianceScaling,
    fit_conformal_scale,
    fit_variance_scale,
    holdout_by_agent,
    scale_forecast,
    wrap_predictor,
)
from toolkit.predictors.registry import (
    create_predictor,
    get_predictor,
    recalibrated_factory,
    register_predictor,
    register_recalibrated,
    split_recalibrated_name,
    unregister_predictor,
)
from toolkit.windows import Windows


class StepDistortedKalman(OracleKalman):
    """The exact forecast with its covariance distorted per step: 4x too wide at step 1, 20x too narrow at the end."""

    def _predict(self, obs, horizon, seed):
        f = super()._predict(obs, horizon, seed)
        distortion = np.geomspace(4.0, 0.05, horizon)
        return f.with_cov(f.cov * distortion[None, :, None, None])


class Deterministic(OracleKalman):
    probabilistic = False

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=super()._predict(obs, horizon, seed).mean)


@pytest.fixture(scope="module")
def calibration_and_test() -> tuple[Windows, Windows]:
    windows = known_truth_windows()  # ten scenes of independent walkers
    is_cal = np.isin(windows.source, ["synthetic0", "synthetic1", "synthetic2"])
    return windows.subset(is_cal), windows.subset(~is_cal)


def coverage_95(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Per-step 95 % ellipse coverage over windows, ``(horizon,)``."""
    q = -2 * math.log(0.05)
    from toolkit.metrics.coverage import mahalanobis_sq

    return (mahalanobis_sq(forecast, truth) <= q).mean(axis=0)


# ------------------------------------------------------------ pure functions
def test_holdout_by_agent():
    w = default_data().train
    fit, held = holdout_by_agent(w, 0.2)
    assert len(fit) + len(held) == len(w)
    assert len(held) >= 0.2 * len(w)
    assert not set(fit.agent) & set(held.agent)
    # the held-out pedestrians are the last ones to appear
    order = list(dict.fromkeys(w.agent))
    assert set(held.agent) == set(order[-len(set(held.agent)):])
    one = w.subset(w.agent == w.agent[0])
    fit1, held1 = holdout_by_agent(one, 0.2)
    assert len(held1) == math.ceil(0.2 * len(one)) and len(fit1) == len(one) - len(held1)
    with pytest.raises(ConfigError, match="holdout_fraction"):
        holdout_by_agent(w, 1.5)


def test_conformal_threshold_golden():
    # nine windows, one step, squared distances 1..9 (truth sqrt(k) along x, identity covariance)
    d2 = np.arange(1.0, 10.0)
    truth = np.zeros((9, 1, 2))
    truth[:, 0, 0] = np.sqrt(d2)
    f = Forecast(mean=np.zeros((9, 1, 2)), cov=np.broadcast_to(np.eye(2), (9, 1, 2, 2)).copy())
    factors, info = fit_conformal_scale(f, truth, coverage=0.8)
    # rank ceil(10 * 0.8) = 8 -> threshold 8; factor 8 / (-2 ln 0.2)
    assert info["rank"] == 8 and info["threshold"] == [pytest.approx(8.0)] and info["guarantee"]
    np.testing.assert_allclose(factors, [8.0 / (-2 * math.log(0.2))])
    # 95 % needs ceil(10 * 0.95) = 10 > 9 scores: the largest, without the guarantee
    factors, info = fit_conformal_scale(f, truth, coverage=0.95)
    assert info["threshold"] == [pytest.approx(9.0)] and not info["guarantee"]


def test_conformal_trajectory_scope_uses_the_largest_step():
    truth = np.zeros((4, 2, 2))
    truth[:, 0, 0] = [1.0, 2.0, 3.0, 4.0]  # d^2 1, 4, 9, 16 at step 1
    truth[:, 1, 0] = [3.0, 1.0, 1.0, 1.0]  # d^2 9, 1, 1, 1 at step 2
    f = Forecast(mean=np.zeros((4, 2, 2)), cov=np.broadcast_to(np.eye(2), (4, 2, 2, 2)).copy())
    # per window the largest: 9, 4, 9, 16; coverage 0.6 -> rank ceil(5 * 0.6) = 3 -> 9
    factors, info = fit_conformal_scale(f, truth, coverage=0.6, scope="trajectory")
    np.testing.assert_allclose(info["threshold"], [9.0, 9.0])
    np.testing.assert_allclose(factors, 9.0 / (-2 * math.log(0.4)))
    factors_step, info_step = fit_conformal_scale(f, truth, coverage=0.6, scope="step")
    np.testing.assert_allclose(info_step["threshold"], [9.0, 1.0])


def test_variance_scale_recovers_a_known_factor():
    rng = np.random.default_rng(0)
    n = 4000
    cov = np.broadcast_to(np.array([[0.5, 0.2], [0.2, 0.3]]), (n, 3, 2, 2)).copy()
    truth = np.einsum("ij,nhj->nhi", np.linalg.cholesky(cov[0, 0]), rng.standard_normal((n, 3, 2)))
    shrink = np.array([0.25, 0.5, 2.0])
    f = Forecast(mean=np.zeros((n, 3, 2)), cov=cov * shrink[None, :, None, None])
    per_step = fit_variance_scale(f, truth, per_step=True)
    np.testing.assert_allclose(per_step, 1 / shrink, rtol=0.06)
    np.testing.assert_allclose(fit_variance_scale(f, truth, per_step=True, objective="likelihood"), 1 / shrink,
                               rtol=0.06)
    one = fit_variance_scale(f, truth)
    assert one.shape == (3,) and np.all(one == one[0])
    with pytest.raises(ConfigError, match="objective"):
        fit_variance_scale(f, truth, objective="magic")


def test_scale_forecast_of_gaussian_and_samples():
    rng = np.random.default_rng(1)
    g = Forecast(mean=np.zeros((2, 3, 2)), cov=np.broadcast_to(np.eye(2), (2, 3, 2, 2)).copy())
    out = scale_forecast(g, np.array([1.0, 2.0, 4.0]))
    np.testing.assert_allclose(out.cov[0, :, 0, 0], [1.0, 2.0, 4.0])
    np.testing.assert_array_equal(out.mean, g.mean)
    s = Forecast(mean=np.zeros((2, 3, 2)), samples=rng.normal(size=(2, 10, 3, 2)))
    out = scale_forecast(s, 9.0)
    np.testing.assert_allclose(out.cov, 9.0 * s.cov)
    np.testing.assert_allclose(out.samples.mean(axis=1), s.samples.mean(axis=1))
    with pytest.raises(ValueError, match="positive"):
        scale_forecast(g, 0.0)
    with pytest.raises(PredictorError, match="covariance"):
        scale_forecast(Forecast(mean=np.zeros((2, 3, 2))), 2.0)


def _two_mode_mixture(n=4, horizon=3, seed=0):
    from toolkit.mixture import GaussianMixture

    rng = np.random.default_rng(seed)
    means = rng.normal(size=(n, 2, horizon, 2)) + np.array([[[0.0, 0.0]], [[5.0, -3.0]]])[None]
    a = rng.normal(scale=0.4, size=(n, 2, horizon, 2, 2))
    return GaussianMixture(means, a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(2), rng.dirichlet([1, 1], size=n))


@pytest.mark.parametrize("per_window", [False, True])
def test_scale_forecast_of_a_mixture_keeps_a_mixture_whose_moment_covariance_is_scaled_exactly(per_window):
    from toolkit.metrics.scores import mixture_nll
    from toolkit.mixture import mixture_moments

    mix = _two_mode_mixture()
    forecast = Forecast.from_mixture(mix, n_samples=50, seed=3)
    factors = np.array([[1.0, 2.0, 4.0]]).repeat(4, 0) * np.arange(1, 5)[:, None] if per_window \
        else np.array([1.0, 2.0, 4.0])
    out = scale_forecast(forecast, factors)
    f = np.broadcast_to(factors, (4, 3))
    assert out.mixture is not None and out.mixture.means.shape == mix.means.shape
    np.testing.assert_array_equal(out.mixture.weights, mix.weights)
    np.testing.assert_array_equal(out.mean, forecast.mean)
    np.testing.assert_allclose(out.cov, forecast.cov * f[:, :, None, None])
    mean, cov = mixture_moments(out.mixture.means, out.mixture.covs, out.mixture.weights)
    np.testing.assert_allclose(mean, forecast.mean, atol=1e-12)  # the mixture's own moments: mean kept,
    np.testing.assert_allclose(cov, forecast.cov * f[:, :, None, None], rtol=1e-10)  # covariance scaled
    np.testing.assert_allclose(out.mixture.covs, mix.covs * f[:, None, :, None, None])
    # the modes stay apart, pushed from the mixture's mean by sqrt(factor): not merged into one cloud
    offset = np.linalg.norm(out.mixture.means - mean[:, None], axis=-1)
    np.testing.assert_allclose(offset, np.sqrt(f)[:, None, :] * np.linalg.norm(mix.means - mean[:, None], axis=-1))
    # paths drawn from the mixture become the paths the scaled mixture draws with the same seed
    np.testing.assert_allclose(out.samples, out.mixture.sample(50, 3), atol=1e-9)
    truth = mix.means[:, 0]
    assert np.all(np.isfinite(mixture_nll(out, truth))) and not np.allclose(mixture_nll(out, truth),
                                                                          mixture_nll(forecast, truth))
    # a factor of one changes nothing
    same = scale_forecast(forecast, 1.0)
    np.testing.assert_allclose(same.mixture.means, mix.means, atol=1e-12)
    np.testing.assert_allclose(same.samples, forecast.samples, atol=1e-12)


class MixtureOracle(OracleKalman):
    """The exact forecast, written as a two-component mixture 0.4 m either side of the truth's mean across the
    heading, each component's covariance 0.1 of what it should be: far too narrow regions."""

    def _predict(self, obs, horizon, seed):
        from toolkit.mixture import GaussianMixture

        f = super()._predict(obs, horizon, seed)
        side = np.array([0.0, 0.4])
        means = np.stack([f.mean + side, f.mean - side], axis=1)
        covs = np.repeat((0.1 * f.cov)[:, None], 2, axis=1)
        return Forecast.from_mixture(GaussianMixture(means, covs, np.full((len(f.mean), 2), 0.5)), 30, seed)


@pytest.mark.slow
def test_a_conformal_mixture_is_still_a_mixture_and_reaches_nominal_coverage(calibration_and_test):
    from toolkit.metrics.scores import mixture_nll

    cal, test = calibration_and_test
    before = MixtureOracle().fit(cal).predict(test.observed(), 12)
    wrapper = ConformalRegions(inner=MixtureOracle(), coverage=0.95).fit(cal, cal)
    after = wrapper.predict(test.observed(), 12)
    assert coverage_95(before, test.future).max() < 0.9
    assert coverage_95(after, test.future).min() >= 0.93 and coverage_95(after, test.future).mean() >= 0.945
    assert after.mixture is not None and after.mixture.means.shape[1] == 2
    assert mixture_nll(after, test.future).mean() < mixture_nll(before, test.future).mean()


# ------------------------------------------------------------------ wrappers
@pytest.mark.slow
def test_conformal_wrapper_reaches_nominal_coverage_on_held_out_windows(calibration_and_test):
    cal, test = calibration_and_test
    inner = OracleKalman(cov_scale=0.1)  # ellipses far too small: about 26 % coverage at 95 %
    before = coverage_95(inner.fit(cal).predict(test.observed(), 12), test.future)
    assert before.max() < 0.35
    for scope in ("step", "trajectory"):
        wrapper = ConformalRegions(inner=OracleKalman(cov_scale=0.1), coverage=0.95, scope=scope).fit(cal, cal)
        after = coverage_95(wrapper.predict(test.observed(), 12), test.future)
        if scope == "step":
            assert after.min() >= 0.94 and after.mean() >= 0.95 - 0.003
        else:
            # the whole future inside the ellipses at once in at least 95 % of windows
            q = -2 * math.log(0.05)
            from toolkit.metrics.coverage import mahalanobis_sq

            d2 = mahalanobis_sq(wrapper.predict(test.observed(), 12), test.future)
            assert (d2 <= q).all(axis=1).mean() >= 0.95 - 0.003
            assert after.min() >= 0.95
        info = wrapper.describe_fit()
        assert info["method"] == "conformal" and info["source"] == "val" and info["guarantee"]
        assert info["n_calibration"] == len(cal)


@pytest.mark.slow
def test_conformal_per_step_fixes_a_horizon_dependent_miscalibration(calibration_and_test):
    cal, test = calibration_and_test
    raw = StepDistortedKalman().fit(cal).predict(test.observed(), 12)
    assert coverage_95(raw, test.future)[0] > 0.99 and coverage_95(raw, test.future)[-1] < 0.3
    wrapper = ConformalRegions(inner=StepDistortedKalman()).fit(cal, cal)
    np.testing.assert_allclose(coverage_95(wrapper.predict(test.observed(), 12), test.future), 0.95, atol=0.015)


@pytest.mark.slow
def test_variance_scaling_wrapper_calibrates(calibration_and_test):
    cal, test = calibration_and_test
    wrapper = VarianceScaling(inner=OracleKalman(cov_scale=0.1)).fit(cal, cal)
    assert wrapper.describe_fit()["factor"] == pytest.approx(10.0, rel=0.1)
    curve = gaussian_ellipse_coverage(wrapper.predict(test.observed(), 12), test.future).mean(axis=0)
    assert mean_absolute_calibration_error(curve) < 0.02
    # one factor cannot fix a horizon-dependent distortion; one per step can
    single = VarianceScaling(inner=StepDistortedKalman()).fit(cal, cal)
    per_step = VarianceScaling(inner=StepDistortedKalman(), per_step=True).fit(cal, cal)
    err = lambda p: float(mean_absolute_calibration_error(  # noqa: E731
        gaussian_ellipse_coverage(p.predict(test.observed(), 12), test.future).mean(axis=0)))
    assert err(per_step) < 0.02 < err(single)
    assert len(per_step.describe_fit()["factor"]) == 12


def test_without_validation_windows_the_last_pedestrians_calibrate():
    data = default_data()
    wrapper = ConformalRegions(inner=OracleKalman(cov_scale=0.1)).fit(data.train, None)
    info = wrapper.describe_fit()
    _, held = holdout_by_agent(data.train)
    assert info["source"] == "train-holdout" and info["n_calibration"] == len(held)


def test_horizon_longer_than_calibrated_reuses_the_last_factor():
    data = default_data()
    wrapper = VarianceScaling(inner=OracleKalman(), per_step=True).fit(data.train, data.val)
    f = wrapper.factors_for(15)
    assert f.shape == (15,) and np.all(f[12:] == f[11])
    assert wrapper.predict(data.test.observed(), 15).mean.shape == (len(data.test), 15, 2)


@pytest.mark.parametrize("make", [
    lambda: ConformalRegions(inner=OracleKalman(cov_scale=0.1)),
    lambda: ConformalRegions(inner=OracleKalman(cov_scale=0.1), scope="trajectory"),
    lambda: VarianceScaling(inner=OracleKalman(cov_scale=3.0), per_step=True),
])
def test_wrappers_pass_the_conformance_suite(make):
    check_predictor(make).raise_if_failed()


def test_save_load_round_trip(tmp_path):
    data = default_data()
    wrapper = wrap_predictor(OracleKalman(cov_scale=0.2), "scale", per_step=True)
    assert wrapper.name == "unnamed+scale"
    wrapper.fit(data.train, data.val)
    wrapper.save(tmp_path / "m")
    loaded = VarianceScaling.load(tmp_path / "m")
    np.testing.assert_allclose(loaded.factors_, wrapper.factors_)
    assert loaded.per_step is True and loaded.name == wrapper.name
    assert loaded.describe_fit() == wrapper.describe_fit()
    a = wrapper.predict(data.test.observed(), 12, seed=2)
    b = loaded.predict(data.test.observed(), 12, seed=2)
    np.testing.assert_allclose(a.cov, b.cov)
    with pytest.raises(NotFittedError):
        VarianceScaling(inner=OracleKalman()).predict(data.test.observed(), 12)


def test_params_and_describe_fit():
    w = ConformalRegions(inner=OracleKalman(cov_scale=0.5), coverage=0.9)
    params = w.get_params()
    assert params["inner_params"] == {"accel_std": 0.3, "meas_std": 0.05, "cov_scale": 0.5}
    assert params["coverage"] == 0.9 and params["scope"] == "step"
    w.set_params(coverage=0.8, cov_scale=0.25)
    assert w.coverage == 0.8 and w.inner.cov_scale == 0.25
    assert w.describe_fit() == {}


def test_deterministic_inner_is_refused():
    data = default_data()
    with pytest.raises(PredictorError, match="covariance"):
        VarianceScaling(inner=Deterministic()).fit(data.train, data.val)


# ------------------------------------------------------------------ names
def test_split_recalibrated_name():
    assert split_recalibrated_name("lstm-mc+conformal") == ("lstm-mc", "conformal")
    assert split_recalibrated_name("kalman-cv+scale") == ("kalman-cv", "scale")
    assert split_recalibrated_name("kalman-cv") == ("kalman-cv", "none")
    assert split_recalibrated_name("a+b") == ("a+b", "none")


@pytest.fixture
def registered_oracle():
    name = "test-oracle-kalman"
    register_predictor(name, description="oracle for the recalibration tests")(OracleKalman)
    OracleKalman.tiny_params = {"cov_scale": 0.1}
    yield name
    OracleKalman.tiny_params = {}
    for n in (name, f"{name}+scale", f"{name}+conformal"):
        unregister_predictor(n)


def test_recalibrated_factory(registered_oracle):
    factory = recalibrated_factory(registered_oracle, "conformal")
    w = factory()
    assert isinstance(w, ConformalRegions) and w.name == f"{registered_oracle}+conformal"
    assert w.inner.name == registered_oracle
    w2 = factory(coverage=0.9, cov_scale=0.5)  # own parameter and the inner's
    assert w2.coverage == 0.9 and w2.inner.cov_scale == 0.5
    assert factory.tiny_params == {"cov_scale": 0.1} and factory.probabilistic
    with pytest.raises(ConfigError, match="unknown recalibration"):
        recalibrated_factory(registered_oracle, "isotonic")
    with pytest.raises(ConfigError, match="deterministic"):
        recalibrated_factory("cv", "scale")


def test_register_recalibrated_goes_through_the_registry(registered_oracle):
    name = f"{registered_oracle}+scale"
    factory = register_recalibrated(name)
    assert register_recalibrated(name) is factory  # once
    p = create_predictor(name, tiny=True)
    assert isinstance(p, VarianceScaling) and p.name == name and p.inner.cov_scale == 0.1
    check_predictor(lambda: create_predictor(name, tiny=True)).raise_if_failed()
    with pytest.raises(ConfigError, match="not"):
        register_recalibrated(registered_oracle)


def test_composite_names_are_built_when_first_asked_for(registered_oracle):
    name = f"{registered_oracle}+conformal"
    p = create_predictor(name, tiny=True, overrides={"coverage": 0.9})
    assert isinstance(p, ConformalRegions) and p.coverage == 0.9 and p.inner.cov_scale == 0.1
    info = get_predictor(name)
    assert info.probabilistic and info.description == (
        "oracle for the recalibration tests -- recalibrated by split-conformal regions on validation windows"
    )
    with pytest.raises(ConfigError, match="deterministic"):
        create_predictor("cv+scale")
    with pytest.raises(RegistryError, match="no-such-model"):
        create_predictor("no-such-model+scale")


def test_saved_wrapper_holds_its_inner_predictor(tmp_path):
    import json

    data = default_data()
    wrapper = wrap_predictor(OracleKalman(cov_scale=0.2), "conformal").fit(data.train, data.val)
    wrapper.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "predictor.json").read_text())
    assert meta["fitted"] is True and meta["params"] == {"coverage": 0.95, "scope": "step", "holdout_fraction": 0.2}
    assert meta["class"] == "toolkit.predictors.recalibration:ConformalRegions"
    assert meta["inner_class"].endswith(":OracleKalman") and (tmp_path / "m" / "inner" / "predictor.json").is_file()
    loaded = ConformalRegions.load(tmp_path / "m")
    assert isinstance(loaded.inner, OracleKalman) and loaded.inner.cov_scale == 0.2


class TinyIndefiniteKalman(OracleKalman):
    """The exact forecast with every covariance replaced by an indefinite one at the scale 1e-14 m^2."""

    def _predict(self, obs, horizon, seed):
        f = super()._predict(obs, horizon, seed)
        bad = np.broadcast_to(1e-14 * np.array([[1.0, 2.0], [2.0, 1.0]]), f.cov.shape).copy()
        return Forecast(mean=f.mean, cov=bad)


def test_an_indefinite_inner_forecast_at_a_tiny_scale_is_refused_naming_the_inner_predictor(calibration_and_test):
    cal, test = calibration_and_test
    wrapper = VarianceScaling(TinyIndefiniteKalman())
    wrapper.name = "tiny+scale"
    with pytest.raises(PredictorError, match="tiny\\+scale's inner .*not positive semi-definite"):
        wrapper.fit(cal, None)
    good = VarianceScaling(OracleKalman()).fit(cal, None)
    good.inner = TinyIndefiniteKalman().fit(cal, None)  # a fitted wrapper whose inner goes bad
    with pytest.raises(PredictorError, match="inner .*not positive semi-definite"):
        good.predict(test.observed(), test.pred_len)
