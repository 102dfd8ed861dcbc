"""Calibration curves and summaries (toolkit.metrics.calibration).

Golden values on the three-window fixture of ``test_metrics_core`` (horizon 2):

squared Mahalanobis distances d^2 = [[13, 6.25], [9, 0.16], [0, 6.857]], so the
ellipse level at which each truth sits, 1 - exp(-d^2/2), is
    w1: 0.99850, 0.95606    w2: 0.98889, 0.07688    w3: 0, 0.96758.
A step is covered at level p when that value is <= p:
    p = 0.05:        w1 0, w2 0, w3 1/2
    p = 0.10..0.95:  w1 0, w2 1/2, w3 1/2
    p = 0.99:        w1 1/2 (0.956), w2 1 (0.9889), w3 1.

Per axis, erf(|y - mu| / (sigma sqrt 2)) of (x, y) at steps 1, 2:
    w1: |z| = (3, 2), (0, 2.5) -> 0.99730, 0.95450, 0, 0.98758
    w2: |z| = (0, 3), (0, 0.4) -> 0, 0.99730, 0, 0.31084
    w3: |z| = (0, 0), (1, 1)   -> 0, 0, 0.68269, 0.68269
so the pooled share of the four values <= p is
    w1: 1/4 for p <= 0.95, 3/4 at 0.99
    w2: 1/2 for p <= 0.30, 3/4 from 0.35 on
    w3: 1/2 for p <= 0.65, 1 from 0.70 on.

The known-truth test runs the exact predictive distribution of the synthetic
generator (a Kalman filter given the generator's own noise) on thousands of
windows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.toolkit.three_windows import COV, MEAN, TRUTH
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.forecast import Forecast
from toolkit.metrics.calibration import (
    NOMINAL_LEVELS,
    axis_pit,
    ellipse_coverage_per_step,
    ellipse_pit,
    expected_coverage_curve,
    gaussian_axis_coverage,
    gaussian_ellipse_coverage,
    mean_absolute_calibration_error,
    miscalibration_area,
    rms_calibration_error,
    sample_axis_coverage,
    sample_region_coverage,
    signed_calibration_error,
)
from toolkit.metrics.table import METRICS, metric_spec
from toolkit.predictors.base import BasePredictor
from toolkit.windows import Windows

LEVELS = NOMINAL_LEVELS


@pytest.fixture
def gaussian() -> Forecast:
    return Forecast(mean=MEAN, cov=COV)


def test_nominal_levels():
    np.testing.assert_allclose(LEVELS, [0.05 * k for k in range(1, 20)] + [0.99])


def test_pit_golden(gaussian):
    np.testing.assert_allclose(
        ellipse_pit(gaussian, TRUTH),
        [[0.9984970, 0.9560631], [0.9888910, 0.0768837], [0.0, 0.9675674]], atol=1e-6,
    )
    np.testing.assert_allclose(
        axis_pit(gaussian, TRUTH),
        [[[0.9973002, 0.9544997], [0.0, 0.9875807]],
         [[0.0, 0.9973002], [0.0, 0.3108435]],
         [[0.0, 0.0], [0.6826895, 0.6826895]]], atol=1e-6,
    )


def test_ellipse_coverage_golden(gaussian):
    curve = gaussian_ellipse_coverage(gaussian, TRUTH)
    assert curve.shape == (3, LEVELS.size)
    expected = np.empty((3, LEVELS.size))
    expected[:, 0] = [0.0, 0.0, 0.5]
    expected[:, 1:19] = np.array([0.0, 0.5, 0.5])[:, None]
    expected[:, 19] = [0.5, 1.0, 1.0]
    np.testing.assert_allclose(curve, expected)
    np.testing.assert_allclose(ellipse_coverage_per_step(gaussian, TRUTH, 0.95), [[0, 0], [0, 1], [1, 0]])


def test_axis_coverage_golden(gaussian):
    curve = gaussian_axis_coverage(gaussian, TRUTH)
    expected = np.empty((3, LEVELS.size))
    expected[0] = np.where(LEVELS <= 0.95, 0.25, 0.75)
    expected[1] = np.where(LEVELS <= 0.30 + 1e-9, 0.5, 0.75)
    expected[2] = np.where(LEVELS <= 0.65 + 1e-9, 0.5, 1.0)
    np.testing.assert_allclose(curve, expected)
    # single axis: x of w3 is covered at step 1 always and at step 2 from 0.70 on
    np.testing.assert_allclose(gaussian_axis_coverage(gaussian, TRUTH, axis=0)[2], np.where(LEVELS < 0.68, 0.5, 1.0))


def test_summaries_golden():
    levels = np.array([0.25, 0.5, 0.75])
    curve = np.array([0.5, 0.5, 0.5])
    assert mean_absolute_calibration_error(curve, levels) == pytest.approx(1 / 6)
    assert rms_calibration_error(curve, levels) == pytest.approx(math.sqrt(0.125 / 3))
    assert signed_calibration_error(curve, levels) == pytest.approx(0.0)
    # |gap| at 0, .25, .5, .75, 1 is 0, .25, 0, .25, 0: four triangles of area .25 * .25 / 2
    assert miscalibration_area(curve, levels) == pytest.approx(0.125)
    # a perfect curve has no error; over-coverage is positive, under-coverage negative
    assert mean_absolute_calibration_error(LEVELS, LEVELS) == 0.0
    assert signed_calibration_error(np.minimum(LEVELS + 0.1, 1), LEVELS) > 0
    assert signed_calibration_error(LEVELS - 0.04, LEVELS) == pytest.approx(-0.04)
    # vectorised over leading axes (the bootstrap passes (R, n_levels))
    many = np.stack([curve, levels])
    np.testing.assert_allclose(mean_absolute_calibration_error(many, levels), [1 / 6, 0.0])


def test_summaries_against_a_loop():
    rng = np.random.default_rng(3)
    curve = np.clip(LEVELS + rng.normal(0, 0.1, LEVELS.size), 0, 1)
    gaps = [c - p for c, p in zip(curve, LEVELS)]
    assert mean_absolute_calibration_error(curve) == pytest.approx(sum(abs(g) for g in gaps) / len(gaps))
    assert rms_calibration_error(curve) == pytest.approx(math.sqrt(sum(g * g for g in gaps) / len(gaps)))
    xs = [0.0] + list(LEVELS) + [1.0]
    gs = [0.0] + gaps + [0.0]
    area = 0.0
    for i in range(len(xs) - 1):
        if gs[i] * gs[i + 1] < 0:  # split at the crossing of the diagonal
            cross = xs[i] + (xs[i + 1] - xs[i]) * abs(gs[i]) / (abs(gs[i]) + abs(gs[i + 1]))
            area += (cross - xs[i]) * abs(gs[i]) / 2 + (xs[i + 1] - cross) * abs(gs[i + 1]) / 2
        else:
            area += (xs[i + 1] - xs[i]) * (abs(gs[i]) + abs(gs[i + 1])) / 2
    assert miscalibration_area(curve) == pytest.approx(area)


def test_area_splits_a_segment_that_crosses_the_diagonal():
    # gaps +0.3 at 0.2 and -0.1 at 0.6: the diagonal is crossed at 0.5, between the levels
    levels = np.array([0.2, 0.6])
    curve = np.array([0.5, 0.5])
    # triangles: 0.2 * 0.3 / 2 on [0, 0.2]; 0.3 * 0.3 / 2 and 0.1 * 0.1 / 2 on [0.2, 0.6]; 0.4 * 0.1 / 2 on [0.6, 1]
    assert miscalibration_area(curve, levels) == pytest.approx(0.03 + 0.045 + 0.005 + 0.02)
    # the trapezoid across the crossing would give 0.03 + 0.4 * (0.3 + 0.1) / 2 + 0.02 = 0.13
    # a curve that touches the diagonal at a level is not a crossing
    assert miscalibration_area(np.array([0.5, 0.6]), levels) == pytest.approx(0.03 + 0.4 * 0.3 / 2)
    np.testing.assert_allclose(miscalibration_area(np.stack([curve, levels]), levels), [0.1, 0.0])


def test_table_calibration_specs_golden(gaussian):
    # the mean ellipse curve: 1/6 at 0.05, 1/3 from 0.10 to 0.95, 5/6 at 0.99
    spec = metric_spec("mace_2d")
    values = spec.fn(gaussian, TRUTH)
    mean_curve = np.concatenate([[1 / 6], np.full(18, 1 / 3), [5 / 6]])
    expected = np.mean(np.abs(mean_curve - LEVELS))
    assert spec.aggregate(values) == pytest.approx(expected)
    assert metric_spec("signed_2d").aggregate(values) == pytest.approx(np.mean(mean_curve - LEVELS))
    keys = [m.key for m in METRICS]
    for curve in ("axis", "2d", "sample_axis", "sample_2d"):
        for summary in ("mace", "rmsce", "area", "signed"):
            assert f"{summary}_{curve}" in keys


# ---------------------------------------------------------------- sample view
def test_sample_axis_slots_hand_example():
    # one window, one step; x samples 0, 1, 2, 3, truth 1.5 -> 2 below, slot [2/5, 3/5];
    # y samples 0..3, truth 10 -> 4 below, slot [4/5, 1]
    samples = np.zeros((1, 4, 1, 2))
    samples[0, :, 0, 0] = [0.0, 1.0, 2.0, 3.0]
    samples[0, :, 0, 1] = [0.0, 1.0, 2.0, 3.0]
    f = Forecast(mean=np.array([[[1.5, 1.5]]]), samples=samples)
    truth = np.array([[[1.5, 10.0]]])
    levels = np.array([0.1, 0.5, 0.9])
    x = sample_axis_coverage(f, truth, levels, axis=0)[0]
    y = sample_axis_coverage(f, truth, levels, axis=1)[0]
    # x: interval [0.45, 0.55] holds half the slot, [0.25, 0.75] and [0.05, 0.95] all of it
    np.testing.assert_allclose(x, [0.5, 1.0, 1.0])
    # y: [0.05, 0.95] holds [0.8, 0.95] of the slot [0.8, 1]: 0.75; narrower intervals nothing
    np.testing.assert_allclose(y, [0.0, 0.0, 0.75])
    np.testing.assert_allclose(sample_axis_coverage(f, truth, levels)[0], [0.25, 0.5, 0.875])


def _region_reference(samples: np.ndarray, truth: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Loop version with scipy's gaussian_kde: fit on even samples, rank truth among odd ones."""
    from scipy.stats import gaussian_kde

    n, m, horizon, _ = samples.shape
    out = np.zeros((n, levels.size))
    for i in range(n):
        for t in range(horizon):
            kde = gaussian_kde(samples[i, 0::2, t].T)
            rank_points = samples[i, 1::2, t]
            dens = kde.logpdf(rank_points.T)
            at_truth = kde.logpdf(truth[i, t][:, None])[0]
            k = len(rank_points)
            denser = int(np.sum(dens > at_truth))
            lo, hi = denser / (k + 1), (denser + 1) / (k + 1)
            out[i] += np.clip((levels - lo) / (hi - lo), 0, 1) / horizon
    return out


def test_sample_region_coverage_against_scipy_loop():
    rng = np.random.default_rng(0)
    samples = rng.standard_normal((5, 12, 3, 2)) * [1.0, 0.4] + rng.normal(size=(5, 1, 3, 2))
    truth = rng.standard_normal((5, 3, 2))
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    ours = sample_region_coverage(f, truth, LEVELS)
    np.testing.assert_allclose(ours, _region_reference(samples, truth, LEVELS), atol=1e-9)


def test_sample_axis_coverage_against_a_loop():
    rng = np.random.default_rng(1)
    samples = rng.standard_normal((4, 9, 3, 2))
    truth = rng.standard_normal((4, 3, 2))
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    ref = np.zeros((4, LEVELS.size))
    for i in range(4):
        for t in range(3):
            for a in range(2):
                below = int(np.sum(samples[i, :, t, a] < truth[i, t, a]))
                lo_slot, hi_slot = below / 10, (below + 1) / 10
                for j, p in enumerate(LEVELS):
                    lo, hi = (1 - p) / 2, (1 + p) / 2
                    ref[i, j] += max(0.0, min(hi, hi_slot) - max(lo, lo_slot)) / 0.1 / 6
    np.testing.assert_allclose(sample_axis_coverage(f, truth, LEVELS), ref, atol=1e-12)


def test_non_gaussian_samples_are_judged_on_their_own_terms():
    # calibrated bimodal forecasts: truth and samples from the same two-bump mixture
    rng = np.random.default_rng(4)
    n, m, horizon = 3000, 32, 2

    def draw(size):
        side = rng.choice([-1.0, 1.0], size=size)
        pts = rng.normal(0.0, 0.3, size=size + (2,))
        pts[..., 0] += 2.0 * side
        return pts

    samples = draw((n, m, horizon))
    truth = draw((n, horizon))
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    mace = lambda curve: float(mean_absolute_calibration_error(curve.mean(axis=0)))  # noqa: E731
    assert mace(sample_region_coverage(f, truth)) < 0.02
    assert mace(sample_axis_coverage(f, truth)) < 0.02
    # the moment-matched Gaussian ellipse puts its small regions between the bumps
    assert mace(gaussian_ellipse_coverage(f, truth)) > 0.05


def test_bad_levels_raise(gaussian):
    for levels in ([0.0, 0.5], [1.0], []):
        with pytest.raises(ValueError, match="levels"):
            gaussian_ellipse_coverage(gaussian, TRUTH, np.array(levels))


def test_expected_coverage_curve_formula():
    np.testing.assert_allclose(expected_coverage_curve(1.0), LEVELS)
    np.testing.assert_allclose(expected_coverage_curve(4.0), 1 - (1 - LEVELS) ** 4)
    np.testing.assert_allclose(expected_coverage_curve(1.0, kind="axis"), LEVELS)


# ------------------------------------------------------------ known truth
ACCEL_STD = 0.3
MEAS_STD = 0.05


class OracleKalman(BasePredictor):
    """Exact predictive distribution of :func:`toolkit.data.synthetic.synthetic_recording` (a numpy Kalman filter).

    Per axis, state (position, velocity) with ``F = [[1, dt], [0, 1]]``,
    process noise ``accel_std^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`` and a
    position measurement of variance ``meas_std^2``; the filter starts at the
    first observation with a wide velocity prior and forecasts the future
    *measurement* (state variance plus ``meas_std^2``). Given values, no learning.
    """

    def __init__(self, accel_std: float = ACCEL_STD, meas_std: float = MEAS_STD, cov_scale: float = 1.0):
        self.accel_std = accel_std
        self.meas_std = meas_std
        self.cov_scale = cov_scale

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        dt = obs.dt
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.accel_std**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        R = self.meas_std**2
        z = obs.obs  # (n, obs_len, 2)
        x = np.stack([z[:, 0], np.zeros_like(z[:, 0])], axis=-1)  # (n, 2 axes, 2 state)
        P = np.diag([R, 100.0])
        for t in range(1, z.shape[1]):
            x = x @ F.T
            P = F @ P @ F.T + Q
            gain = P[:, 0] / (P[0, 0] + R)
            x = x + (z[:, t] - x[..., 0])[..., None] * gain
            P = P - np.outer(gain, P[0])
        mean = np.empty((len(obs), horizon, 2))
        var = np.empty(horizon)
        for k in range(horizon):
            x = x @ F.T
            P = F @ P @ F.T + Q
            mean[:, k] = x[..., 0]
            var[k] = P[0, 0] + R
        cov = np.zeros((len(obs), horizon, 2, 2))
        cov[..., 0, 0] = cov[..., 1, 1] = self.cov_scale * var
        return Forecast(mean=mean, cov=cov)


def known_truth_windows() -> Windows:
    """Non-overlapping windows of many walkers from several seeds (about 9000 windows)."""
    parts = []
    for seed in range(10):
        rec = synthetic_recording(
            n_agents=300, n_steps=60, process_std=ACCEL_STD, measurement_std=MEAS_STD, seed=100 + seed,
            name=f"synthetic{seed}",
        )
        parts.append(track_windows(rec, 8, 12, stride=20))
    return Windows.concat(parts)


def exact_predictor() -> BasePredictor:
    """The generator's exact predictive distribution: ``KalmanCV`` with the true noise when it imports."""
    try:
        from baselines.kalman import KalmanCV
    except ImportError:
        return OracleKalman()
    return KalmanCV(accel_std=ACCEL_STD, meas_std=MEAS_STD)


@pytest.fixture(scope="module")
def known_truth():
    windows = known_truth_windows()
    predictor = exact_predictor()
    predictor.fit(windows, None)
    forecast = predictor.predict(windows.observed(), 12, seed=0)
    return forecast, windows.future


@pytest.mark.slow
def test_oracle_matches_kalman_cv_when_available():
    windows = known_truth_windows().subset(np.arange(200))
    oracle = OracleKalman().fit(windows).predict(windows.observed(), 12)
    try:
        from baselines.kalman import KalmanCV
    except ImportError:
        pytest.skip("baselines.kalman is not importable")
    kf = KalmanCV(accel_std=ACCEL_STD, meas_std=MEAS_STD).fit(windows).predict(windows.observed(), 12)
    np.testing.assert_allclose(kf.mean, oracle.mean, atol=2e-3)
    np.testing.assert_allclose(kf.cov, oracle.cov, rtol=2e-2)


@pytest.mark.slow
def test_exact_predictive_is_calibrated(known_truth):
    forecast, truth = known_truth
    assert forecast.n > 8000
    for curve_fn in (gaussian_ellipse_coverage, gaussian_axis_coverage, sample_axis_coverage, sample_region_coverage):
        curve = curve_fn(forecast, truth).mean(axis=0)
        assert mean_absolute_calibration_error(curve) < 0.02, curve_fn.__name__
        assert np.max(np.abs(curve - LEVELS)) < 0.03, curve_fn.__name__


@pytest.mark.slow
@pytest.mark.parametrize("scale", [0.25, 4.0])
def test_scaled_covariance_matches_the_chi_square_formula(known_truth, scale):
    forecast, truth = known_truth
    scaled = forecast.with_cov(forecast.cov * scale)
    ellipse = gaussian_ellipse_coverage(scaled, truth).mean(axis=0)
    np.testing.assert_allclose(ellipse, expected_coverage_curve(scale, kind="ellipse"), atol=0.02)
    axis = gaussian_axis_coverage(scaled, truth).mean(axis=0)
    np.testing.assert_allclose(axis, expected_coverage_curve(scale, kind="axis"), atol=0.02)
    # the sample curves (32 draws) see the same direction; sample quantiles are themselves noisy,
    # which pulls a miscalibrated curve somewhat towards the diagonal
    signed = signed_calibration_error(ellipse)
    axis_signed = signed_calibration_error(sample_axis_coverage(scaled, truth).mean(axis=0))
    region_signed = signed_calibration_error(sample_region_coverage(scaled, truth).mean(axis=0))
    if scale < 1:  # over-confident: too little coverage
        assert signed < -0.2 and axis_signed < -0.15 and region_signed < -0.15
    else:
        assert signed > 0.15 and axis_signed > 0.1 and region_signed > 0.1


@pytest.mark.slow
def test_fallback_oracle_is_calibrated_too(known_truth):
    _, truth = known_truth
    windows = known_truth_windows()
    forecast = OracleKalman().fit(windows).predict(windows.observed(), 12)
    curve = gaussian_ellipse_coverage(forecast, truth).mean(axis=0)
    assert mean_absolute_calibration_error(curve) < 0.02
