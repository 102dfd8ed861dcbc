"""Online (``+aci``) and Mondrian (``+conformal-speed``) recalibration: coverage under shift, no peeking, references."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from toolkit.data.protocols import Split
from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.metrics.coverage import mahalanobis_sq
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.conformance import check_predictor
from toolkit.predictors.online import (
    DEFAULT_GAMMA,
    aci_update,
    conformal_quantile,
    delayed_aci_thresholds,
    stream_schedule,
)
from toolkit.predictors.recalibration import (
    AdaptiveConformalRegions,
    ConformalRegions,
    SpeedConformalRegions,
    mean_observed_speed,
)
from toolkit.predictors.registry import create_predictor, get_predictor
from toolkit.scoring.evaluate import evaluate
from toolkit.windows import Windows

OBS, PRED = 8, 12
CHI2_95 = -2.0 * math.log(0.05)


class FixedNoiseCV(BasePredictor):
    """Constant velocity with an isotropic covariance that grows linearly with the step: ``(sigma * h)^2 I``."""

    def __init__(self, sigma: float = 0.1):
        self.sigma = sigma

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        velocity = obs.obs[:, -1] - obs.obs[:, -2]
        steps = np.arange(1, horizon + 1)
        mean = obs.obs[:, -1, None, :] + steps[None, :, None] * velocity[:, None, :]
        var = (self.sigma * steps) ** 2
        cov = np.broadcast_to(var[None, :, None, None] * np.eye(2), (len(obs), horizon, 2, 2)).copy()
        return Forecast(mean=mean, cov=cov)


class SpeedBlindCV(FixedNoiseCV):
    """The same forecast, whose truth (see :func:`speed_windows`) errs in proportion to the walker's speed."""


def stream_windows(n: int, noise: np.ndarray, *, seed: int, source: str = "stream", start: int = 0) -> Windows:
    """One walker per frame (window ``k`` starts at frame ``start + k``), truths off its line by ``noise[k] * h``.

    Parameters
    ----------
    noise : ndarray, shape (n,)
        Standard deviation per window of the step-1 error.
    """
    rng = np.random.default_rng(seed)
    velocity = rng.normal(0.0, 0.5, size=(n, 2))
    origin = rng.normal(0.0, 3.0, size=(n, 2))
    steps = np.arange(OBS + PRED)
    path = origin[:, None, :] + steps[None, :, None] * velocity[:, None, :]
    h = np.arange(1, PRED + 1)
    future = path[:, OBS:] + noise[:, None, None] * h[None, :, None] * rng.standard_normal((n, PRED, 2))
    return Windows(
        obs=path[:, :OBS], future=future, agent=np.array([f"{source}:{k}" for k in range(n)]),
        start_frame=np.arange(start, start + n, dtype=np.float64), source=np.full(n, source), dt=0.4,
    )


def covered(forecast: Forecast, truth: np.ndarray) -> np.ndarray:
    """Inside the 95 % ellipse, per window and step ``(n, horizon)``."""
    return mahalanobis_sq(forecast, truth) <= CHI2_95 * (1 + 1e-12)


@pytest.fixture(scope="module")
def shifted_stream():
    """Calibration windows of noise 0.1, then a test stream of 1600 windows whose noise doubles halfway."""
    val = stream_windows(400, np.full(400, 0.1), seed=1, source="val")
    train = stream_windows(50, np.full(50, 0.1), seed=2, source="train")
    noise = np.where(np.arange(1600) < 800, 0.1, 0.2)
    return train, val, stream_windows(1600, noise, seed=3)


# ------------------------------------------------------------------ ACI update and the 1-D reference
def test_aci_update_follows_gibbs_candes_and_clips():
    assert aci_update(0.05, 1, 0.05, 0.01) == pytest.approx(0.05 + 0.01 * (0.05 - 1))
    assert aci_update(0.05, 0, 0.05, 0.01) == pytest.approx(0.0505)
    assert aci_update(0.001, 1, 0.05, 0.5) == 0.0
    np.testing.assert_allclose(aci_update(np.array([0.1, 0.2]), np.array([0, 1]), 0.1, 0.1),
                               [0.11, 0.11], rtol=0, atol=1e-15)


def test_conformal_quantile_is_the_split_conformal_order_statistic():
    scores = np.arange(1.0, 20.0)  # 19 scores: rank ceil(20 * 0.95) = 19
    assert conformal_quantile(scores, 0.05) == 19.0
    assert conformal_quantile(scores, 0.5) == 10.0
    assert math.isinf(conformal_quantile(scores, 0.04))  # rank 20 > 19


def _plain_loop_aci(residuals, calibration, alpha, gamma):
    """ACI written out independently: interval |y - yhat| <= q_t, q_t the ceil((n+1)(1-a))-th smallest score."""
    a, alphas, widths = alpha, [], []
    cal = sorted(calibration)
    n = len(cal)
    for r in residuals:
        rank = math.ceil((n + 1) * (1 - a))
        q = math.inf if rank > n else cal[max(rank, 1) - 1]
        widths.append(q)
        a = min(1.0, max(0.0, a + gamma * (alpha - (r > q))))
        alphas.append(a)
    return np.array(alphas), np.array(widths)


def _mapie_aci(x_cal, y_cal, x_test, y_test, alpha, gamma):
    """MAPIE's ACI on a 1-D stream: alpha_t and the interval half-width after each point."""
    from mapie.conformity_scores import AbsoluteConformityScore
    from mapie.regression import TimeSeriesRegressor
    from sklearn.linear_model import LinearRegression

    model = LinearRegression().fit(x_cal, y_cal)
    # symmetric absolute residuals: the interval yhat +- q_t, q_t the conformal quantile of |y - yhat|
    mapie = TimeSeriesRegressor(model, method="aci", cv="prefit", conformity_score=AbsoluteConformityScore(sym=True))
    mapie.fit(x_cal, y_cal)
    alphas, widths = [], []
    for k in range(len(y_test)):
        _, bounds = mapie.predict(x_test[k:k + 1], confidence_level=1 - alpha, allow_infinite_bounds=True)
        widths.append(float(bounds[0, 1, 0] - model.predict(x_test[k:k + 1])[0]))
        mapie.adapt_conformal_inference(x_test[k:k + 1], y_test[k:k + 1], gamma=gamma,
                                        confidence_level=1 - alpha)
        alphas.append(float(mapie.current_alpha[alpha]))
    return model, np.array(alphas), np.array(widths)


def _ours_on_1d(calibration_scores, test_scores, alpha, gamma):
    """Our ACI pieces on the same 1-D stream, feedback immediate (each point known before the next)."""
    a, alphas, widths = alpha, [], []
    for s in test_scores:
        q = conformal_quantile(calibration_scores, a)
        widths.append(q)
        a = float(aci_update(a, s > q, alpha, gamma))
        alphas.append(a)
    return np.array(alphas), np.array(widths)


@pytest.mark.slow  # importing MAPIE takes seconds
def test_aci_matches_mapie_on_a_one_dimensional_stream():
    pytest.importorskip("mapie")
    rng = np.random.default_rng(0)
    x_cal = rng.normal(size=(200, 1))
    y_cal = 2 * x_cal[:, 0] + rng.normal(scale=1.0, size=200)
    x_test = rng.normal(size=(160, 1))
    y_test = 2 * x_test[:, 0] + rng.normal(scale=np.where(np.arange(160) < 60, 1.0, 1.6))
    alpha, gamma = 0.1, 0.02  # MAPIE keys its alphas rounded to two decimals
    model, mapie_alphas, mapie_widths = _mapie_aci(x_cal, y_cal, x_test, y_test, alpha, gamma)
    cal_scores = np.abs(y_cal - model.predict(x_cal))
    test_scores = np.abs(y_test - model.predict(x_test))
    ours_alphas, ours_widths = _ours_on_1d(cal_scores, test_scores, alpha, gamma)
    np.testing.assert_allclose(ours_alphas, mapie_alphas, rtol=0, atol=1e-12)
    finite = np.isfinite(mapie_widths)
    np.testing.assert_array_equal(np.isfinite(ours_widths), finite)
    np.testing.assert_allclose(ours_widths[finite], mapie_widths[finite], rtol=1e-12, atol=1e-12)
    assert len(set(np.round(ours_alphas, 9))) > 10  # the stream moved alpha_t, both ways
    loop_alphas, loop_widths = _plain_loop_aci(test_scores, cal_scores, alpha, gamma)
    np.testing.assert_allclose(ours_alphas, loop_alphas, rtol=0, atol=1e-12)


def _stream(start_frame: np.ndarray) -> Windows:
    """Windows of two observed steps and a one-step future (their positions unused), at ``start_frame``: a
    window's truth is known two frames after it starts, one after it is forecast."""
    n = len(start_frame)
    return Windows(obs=np.zeros((n, 2, 2)), future=np.zeros((n, 1, 2)), agent=np.full(n, "a"),
                   start_frame=np.asarray(start_frame, dtype=float), source=np.full(n, "s"))


def test_delayed_stream_with_immediate_feedback_is_plain_aci():
    """One window per frame and a one-step future: each truth is known right before the next forecast."""
    rng = np.random.default_rng(4)
    scores = rng.exponential(2.0, size=(200, 1)) * np.where(np.arange(200) < 100, 1.0, 3.0)[:, None]
    calibration = rng.exponential(2.0, size=(40, 1))
    windows = _stream(np.arange(200))
    # last observed frame k + 1, last future frame k + 2: window k is known when window k + 1 is forecast
    thresholds, alphas = delayed_aci_thresholds(scores, calibration, stream_schedule(windows), coverage=0.9,
                                                gamma=0.05)
    # re-done by hand: the 40 most recent known scores (calibration first), one ACI step per window
    a, known = 1 - 0.9, list(calibration[:, 0])
    for k in range(200):
        q = conformal_quantile(np.sort(known), a)
        q = q if math.isfinite(q) else max(known)
        assert thresholds[k, 0] == q and alphas[k, 0] == a
        a = float(aci_update(a, scores[k, 0] > q, 1 - 0.9, 0.05))
        known = known[1:] + [scores[k, 0]]
    assert thresholds[150:, 0].mean() > 2 * thresholds[:50, 0].mean()  # it followed the tripled scores


def test_batched_feedback_breaks_the_clipped_update_and_the_unbounded_one_keeps_the_bound():
    """Forty windows per frame share one difficulty (a crowd moment) and their truths arrive together two
    frames later, as on a busy scene. A frame of misses drives the clipped alpha_t to 0, where the largest
    known score still misses and nothing makes up for it: coverage falls short (as +aci's does on UNIV). The
    unclipped update (the whole plane below the finest level) keeps the long-run miss rate within Gibbs &
    Candes' bound, at the price of infinite regions on many steps."""
    rng = np.random.default_rng(7)
    n, alpha, gamma, per_frame = 4000, 0.05, 0.01, 40
    frame = np.arange(n) // per_frame
    difficulty = rng.lognormal(0.0, 1.0, size=frame.max() + 1)
    scores = rng.exponential(2.0, size=(n, 1)) * difficulty[frame][:, None]
    calibration = rng.exponential(2.0, size=(200, 1))
    windows = _stream(frame)
    schedule = stream_schedule(windows)
    clipped, clipped_alphas = delayed_aci_thresholds(scores, calibration, schedule, coverage=1 - alpha,
                                                     gamma=gamma, window=100)
    unbounded, alphas = delayed_aci_thresholds(scores, calibration, schedule, coverage=1 - alpha, gamma=gamma,
                                               window=100, unbounded=True)
    assert np.isfinite(clipped).all() and clipped_alphas.min() == 0.0
    assert np.isinf(unbounded).mean() > 0.1 and alphas.min() < 0.0  # the whole plane, at levels below zero
    # Gibbs & Candes: |miss rate - alpha| <= (max(alpha_1, 1 - alpha_1) + gamma) / (gamma T), plus the
    # misses of the windows still pending (two frames' worth) when alpha_t was last updated
    bound = (1 - alpha + gamma) / (gamma * n) + 2 * per_frame / n
    miss = float(np.mean(scores > unbounded))
    assert abs(miss - alpha) <= bound
    assert abs(miss - alpha) < 0.01  # in fact within a point (the clipped form is 3.5 points off)
    assert float(np.mean(scores > clipped)) > alpha + 0.02  # the clipped form under-covers this stream
    # one step per arrival frame, by the frame's share of misses: finite regions, and closer to nominal (the
    # 100 frames of this stream are too few for ACI's bound; the long streams of UNIV and ZARA2 give 94-95 %)
    per_frame, frame_alphas = delayed_aci_thresholds(scores, calibration, schedule, coverage=1 - alpha,
                                                     gamma=gamma, window=100, update="frame")
    assert np.isfinite(per_frame).all()
    assert float(np.mean(scores > per_frame)) < float(np.mean(scores > clipped)) - 0.01
    assert np.mean(frame_alphas == 0.0) < np.mean(clipped_alphas == 0.0) / 4  # it rarely reaches the clip


def test_one_window_per_frame_steps_alike_per_window_and_per_frame():
    rng = np.random.default_rng(5)
    scores = rng.exponential(2.0, size=(300, 3)) * np.where(np.arange(300) < 150, 1.0, 3.0)[:, None]
    calibration = rng.exponential(2.0, size=(60, 3))
    windows = _stream(np.arange(300))
    schedule = stream_schedule(windows)
    a = delayed_aci_thresholds(scores, calibration, schedule, coverage=0.9, gamma=0.05, window=40)
    b = delayed_aci_thresholds(scores, calibration, schedule, coverage=0.9, gamma=0.05, window=40, update="frame")
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    with pytest.raises(ConfigError, match="update"):
        delayed_aci_thresholds(scores, calibration, schedule, coverage=0.9, gamma=0.05, update="step")


# -------------------------------------------------------------------------- coverage under shift
def test_aci_keeps_coverage_when_the_noise_doubles(shifted_stream):
    train, val, test = shifted_stream
    offline = ConformalRegions(FixedNoiseCV(0.1)).fit(train, val)
    online = AdaptiveConformalRegions(FixedNoiseCV(0.1)).fit(train, val)
    assert online.gamma == DEFAULT_GAMMA
    offline_hits = covered(offline.predict(test.observed(), PRED), test.future)
    online_hits = covered(online.predict_online(test, PRED), test.future)
    first, second = slice(0, 800), slice(1000, 1600)  # 200 windows of burn-in after the change
    assert offline_hits[first].mean() == pytest.approx(0.95, abs=0.02)
    assert offline_hits[second].mean() < 0.70  # 4x the squared distances: ~53 % expected
    assert online_hits[second].mean() == pytest.approx(0.95, abs=0.02)
    assert online_hits[first].mean() == pytest.approx(0.95, abs=0.02)
    info = online.describe_fit()["stream"]
    assert info["n_stream"] == 1600 and len(info["final_threshold"]) == PRED
    assert min(info["final_threshold"]) > online.describe_fit()["threshold"][0]  # it widened


def test_offline_predict_of_the_online_wrapper_is_split_conformal(shifted_stream):
    train, val, test = shifted_stream
    offline = ConformalRegions(FixedNoiseCV(0.1)).fit(train, val).predict(test.observed(), PRED)
    online = AdaptiveConformalRegions(FixedNoiseCV(0.1)).fit(train, val).predict(test.observed(), PRED)
    np.testing.assert_array_equal(online.cov, offline.cov)


# ------------------------------------------------------------------------------------ no peeking
@pytest.mark.parametrize("t", [30.0, 400.0, 1200.0])
def test_no_forecast_depends_on_a_truth_after_its_time(shifted_stream, t):
    """Change every truth of the windows whose futures end after frame t: forecasts made by t stay bit-identical."""
    train, val, test = shifted_stream
    wrapper = AdaptiveConformalRegions(FixedNoiseCV(0.1), gamma=0.1).fit(train, val)
    last_observed = test.start_frame + OBS - 1
    last_future = test.start_frame + OBS + PRED - 1
    later = last_future > t
    future = test.future.copy()
    future[later] = future[later] * -3.0 + 7.0  # wildly off: scores change, misses change
    changed = Windows(obs=test.obs, future=future, agent=test.agent, start_frame=test.start_frame,
                      source=test.source, dt=test.dt)
    before = wrapper.predict_online(test, PRED)
    after = wrapper.predict_online(changed, PRED)
    made_by_t = last_observed <= t
    assert made_by_t.any() and (~made_by_t).any()
    np.testing.assert_array_equal(after.cov[made_by_t], before.cov[made_by_t])
    np.testing.assert_array_equal(after.mean, before.mean)
    assert not np.array_equal(after.cov[~made_by_t], before.cov[~made_by_t])  # the change is felt later


def test_the_evaluator_hands_futures_only_to_online_predictors(shifted_stream):
    train, val, test = shifted_stream
    seen = {}

    class Spy(FixedNoiseCV):
        def _predict(self, obs, horizon, seed):
            seen.setdefault("future", obs.future)
            return super()._predict(obs, horizon, seed)

    split = Split("synthetic", "stream", train, val, test.subset(np.arange(300)))
    online = evaluate(AdaptiveConformalRegions(Spy(0.1)), split)
    assert online.status == "ok" and online.online
    assert seen["future"] is None  # the inner predictor only sees observed steps
    offline = evaluate(ConformalRegions(FixedNoiseCV(0.1)), split)
    assert offline.status == "ok" and not offline.online


# ------------------------------------------------------------------------------------- bad input
def test_bad_inputs_give_one_clear_line(shifted_stream):
    train, val, test = shifted_stream
    with pytest.raises(ConfigError, match="deterministic"):
        get_predictor("cv+aci")
    for gamma in (0.0, 1.0, -0.1, 2.0):
        with pytest.raises(ConfigError, match=r"gamma .* \(0, 1\)"):
            AdaptiveConformalRegions(FixedNoiseCV(0.1), gamma=gamma).fit(train, val)
    short = test.subset(np.arange(PRED))  # 12 windows one frame apart: no truth arrives before the last forecast
    wrapper = AdaptiveConformalRegions(FixedNoiseCV(0.1)).fit(train, val)
    with pytest.raises(ConfigError, match="ACI could never update"):
        wrapper.predict_online(short, PRED)
    split = Split("synthetic", "stream", train, val, short)
    result = evaluate(AdaptiveConformalRegions(FixedNoiseCV(0.1)), split)
    assert result.status == "failed" and "ACI could never update" in result.error
    assert "\n" not in result.error and math.isnan(result.fit_seconds)  # refused before fitting
    bad = evaluate(AdaptiveConformalRegions(FixedNoiseCV(0.1), gamma=1.5), Split("s", "p", train, val, test))
    assert bad.status == "failed" and "gamma" in bad.error and math.isnan(bad.fit_seconds)
    with pytest.raises(ConfigError, match=r"update \(when ACI steps\) must be one of window, frame, got 'step'"):
        AdaptiveConformalRegions(FixedNoiseCV(0.1), update="step").fit(train, val)


def test_the_wrapper_steps_per_frame_when_asked(shifted_stream):
    train, val, test = shifted_stream
    per_window = AdaptiveConformalRegions(FixedNoiseCV(0.1)).fit(train, val)
    per_frame = AdaptiveConformalRegions(FixedNoiseCV(0.1), update="frame").fit(train, val)
    assert per_frame.get_params()["update"] == "frame" and per_frame.describe_fit()["update"] == "frame"
    a, b = per_window.predict_online(test, PRED), per_frame.predict_online(test, PRED)
    assert np.unique(test.start_frame).size == len(test)  # one window per frame: the same steps
    np.testing.assert_array_equal(a.cov, b.cov)
    crowded = dataclasses.replace(test, start_frame=np.asarray(test.start_frame) // 4 * 4)  # four windows a frame
    a, b = per_window.predict_online(crowded, PRED), per_frame.predict_online(crowded, PRED)
    assert not np.array_equal(a.cov, b.cov)


# ------------------------------------------------------------------------------ registry and sweep
def test_names_resolve_and_the_wrappers_pass_the_conformance_suite():
    for name, cls in (("kalman-cv+aci", AdaptiveConformalRegions),
                      ("kalman-cv+conformal-speed", SpeedConformalRegions)):
        predictor = create_predictor(name, tiny=True, overrides={"coverage": 0.9})
        assert isinstance(predictor, cls) and predictor.name == name and predictor.coverage == 0.9
        check_predictor(lambda name=name: create_predictor(name, tiny=True)).raise_if_failed()
    assert create_predictor("kalman-cv+aci", overrides={"gamma": 0.01}).gamma == 0.01
    assert get_predictor("kalman-cv+aci").factory.online


def test_sweep_finds_the_learning_rate():
    from toolkit.experiments.compare import CompareConfig
    from toolkit.experiments.sweep import sweep_configs

    base = CompareConfig(datasets=["eth"], protocol="loo", predictors=["kalman-cv+aci"])
    configs = sweep_configs(base, "gamma", [0.005, 0.01, 0.05])
    assert [c.overrides["gamma"] for c in configs] == [0.005, 0.01, 0.05]


def test_save_load_keeps_the_calibration_scores(tmp_path, shifted_stream):
    train, val, test = shifted_stream
    wrapper = AdaptiveConformalRegions(FixedNoiseCV(0.1)).fit(train, val)
    wrapper.save(tmp_path / "aci")
    loaded = AdaptiveConformalRegions.load(tmp_path / "aci")
    small = test.subset(np.arange(200))
    np.testing.assert_array_equal(loaded.predict_online(small, PRED).cov, wrapper.predict_online(small, PRED).cov)


# ------------------------------------------------------------------------------------- Mondrian
def speed_windows(n: int, *, seed: int, source: str) -> Windows:
    """Walkers of speeds 0.2 to 2 m/s whose step-1 error is 0.1 m per m/s of speed."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0.2, 2.0, size=n)
    heading = rng.uniform(0, 2 * np.pi, size=n)
    velocity = 0.4 * speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)  # metres per step
    steps = np.arange(OBS + PRED)
    path = rng.normal(0, 3, size=(n, 1, 2)) + steps[None, :, None] * velocity[:, None, :]
    h = np.arange(1, PRED + 1)
    future = path[:, OBS:] + (0.1 * speed)[:, None, None] * h[None, :, None] * rng.standard_normal((n, PRED, 2))
    return Windows(obs=path[:, :OBS], future=future, agent=np.array([f"{source}:{k}" for k in range(n)]),
                   start_frame=np.arange(n, dtype=np.float64), source=np.full(n, source), dt=0.4)


def test_mondrian_covers_every_speed_bin():
    train, val, test = (speed_windows(50, seed=5, source="t"), speed_windows(1500, seed=6, source="v"),
                        speed_windows(3000, seed=7, source="x"))
    pooled = ConformalRegions(SpeedBlindCV(0.1)).fit(train, val)
    mondrian = SpeedConformalRegions(SpeedBlindCV(0.1)).fit(train, val)
    assert mondrian.n_bins == 3 and len(mondrian.speed_edges_) == 2
    bins = np.searchsorted(mondrian.speed_edges_, mean_observed_speed(test), side="right")
    pooled_hits = covered(pooled.predict(test.observed(), PRED), test.future)
    mondrian_hits = covered(mondrian.predict(test.observed(), PRED), test.future)
    for b in range(3):
        assert mondrian_hits[bins == b].mean() == pytest.approx(0.95, abs=0.02)
    assert pooled_hits[bins == 2].mean() < 0.92  # the fast bin under-covered
    assert pooled_hits[bins == 0].mean() > 0.98  # the slow bin over-covered


def test_mondrian_falls_back_to_the_pooled_threshold_in_a_thin_bin():
    train, val = speed_windows(50, seed=5, source="t"), speed_windows(40, seed=6, source="v")
    mondrian = SpeedConformalRegions(SpeedBlindCV(0.1), n_bins=3).fit(train, val)
    info = mondrian.describe_fit()
    assert info["pooled_bins"] == [0, 1, 2]  # 13 or 14 windows a bin, fewer than 19
    np.testing.assert_array_equal(mondrian.bin_factors_, np.tile(mondrian.factors_, (3, 1)))
    with pytest.raises(ConfigError, match="n_bins"):
        SpeedConformalRegions(SpeedBlindCV(0.1), n_bins=0).fit(train, val)


# ------------------------------------------------------------------ the window of known scores
def test_a_window_of_known_scores_starts_at_the_split_conformal_threshold():
    from toolkit.predictors.online import initial_known_scores

    calibration = np.random.default_rng(8).exponential(size=(997, 3))
    known, leaving = initial_known_scores(calibration, 100, 0.95)
    assert [len(k) for k in known] == [100] * 3 and [len(q) for q in leaving] == [100] * 3
    for h in range(3):
        assert conformal_quantile(np.array(known[h]), 1 - 0.95) == conformal_quantile(calibration[:, h], 1 - 0.95)
        assert sorted(leaving[h]) == known[h]
        assert known[h][0] >= calibration[:, h].min() and known[h][-1] <= calibration[:, h].max()
    everything, _ = initial_known_scores(calibration, None, 0.95)
    assert everything[0] == sorted(calibration[:, 0].tolist())


def test_a_window_too_small_for_the_level_is_refused(shifted_stream):
    train, val, _ = shifted_stream
    with pytest.raises(ConfigError, match=r"window .* >= 19"):
        AdaptiveConformalRegions(FixedNoiseCV(0.1), window=10).fit(train, val)


# --------------------------------------------------------------------- the online column and mark
def test_online_rows_are_a_column_of_the_leaderboard_and_marked_in_the_views(tmp_path):
    from toolkit.reporting.view import ONLINE_NOTE, ViewOptions, render_leaderboard
    from toolkit.results.leaderboard import (
        RowValues,
        leaderboard_columns,
        leaderboard_row,
        read_leaderboard,
        write_csv,
    )

    assert "online" in leaderboard_columns()
    labels = {"dataset": "eth", "protocol": "loo"}
    rows = [leaderboard_row(RowValues({**labels, "predictor": name}, facts={"n_windows": 5, "online": online}))
            for name, online in (("kalman-cv+aci", True), ("kalman-cv+conformal", False))]
    path = tmp_path / "lb.csv"
    write_csv(rows, path)
    read = read_leaderboard(path)
    assert [r["online"] for r in read] == [True, False]
    text = render_leaderboard(read)
    assert "kalman-cv+aci [online]" in text and "kalman-cv+conformal [online]" not in text
    assert ONLINE_NOTE.split(":")[0] in text
    assert "[online]" in render_leaderboard(read, ViewOptions(fmt="markdown"))
    assert [r["online"] for r in json.loads(render_leaderboard(read, ViewOptions(fmt="json")))] == [True, False]
    offline_only = render_leaderboard(read[1:])
    assert "[online]" not in offline_only


def test_a_sweep_of_gamma_refuses_a_learning_rate_outside_the_unit_interval_before_any_work():
    from toolkit.experiments.sweep import parse_values

    assert parse_values("gamma", "0.005,0.01,0.05") == [0.005, 0.01, 0.05]
    with pytest.raises(ConfigError, match=r"--values for gamma: .* \(0, 1\), got 1.5"):
        parse_values("gamma", "0.01,1.5")


def test_recalibrate_aci_adds_online_copies_of_the_probabilistic_predictors():
    from toolkit.experiments.compare import with_recalibrated

    assert with_recalibrated(["kalman-cv", "cv"], "aci") == ["kalman-cv", "cv", "kalman-cv+aci"]
    assert with_recalibrated(["kalman-cv"], "conformal-speed") == ["kalman-cv", "kalman-cv+conformal-speed"]
    info = get_predictor("kalman-imm+aci")  # any probabilistic predictor (the networks too: lstm-het-mc+aci)
    assert info.factory.online and "online ACI on the test stream" in info.description
