"""Golden values of the core metrics on a three-window fixture (toolkit.metrics).

Horizon 2. Every value below is worked out by hand from the fixture:

window 1: mean (0,0),(1,0); truth (3,4),(1,5); cov diag(1,4) at both steps.
    displacement 5, 5 -> ADE 5, FDE 5.
    x: |3| < 2*1 no, |0| < 2 yes -> CS_x 50;  y: |4| < 2*2 no, |5| < 4 no -> CS_y 0.
    Mahalanobis^2: 9/1 + 16/4 = 13, 0 + 25/4 = 6.25.
window 2: mean (0,0),(0,0); truth (0,3),(0,0.2); cov diag(1,1), diag(4,0.25).
    displacement 3, 0.2 -> ADE 1.6, FDE 0.2.
    x: 0 < 2, 0 < 4 -> CS_x 100;  y: 3 < 2 no, 0.2 < 1 yes -> CS_y 50.
    Mahalanobis^2: 9, 0.04/0.25 = 0.16.
window 3: mean (1,1),(2,2); truth (1,1),(5,-2); cov diag(1,1), [[9, 8.5], [8.5, 16]].
    displacement 0, 5 -> ADE 2.5, FDE 5.
    x: 0 < 2, 3 < 6 -> CS_x 100;  y: 0 < 2, 4 < 8 -> CS_y 100.
    Mahalanobis^2 of (3,-4): (16*9 + 2*8.5*12 + 9*16) / (144 - 72.25) = 492 / 71.75 = 6.857,
    outside the 95 % ellipse although inside both marginal 2-sigma bands.

95 % ellipse: q = -2 ln 0.05 = 5.991 -> inside: w1 none, w2 step 2, w3 step 1.
50 %: q = 1.386 -> the same steps.  99.9 %: q = 13.82 -> every step.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.toolkit.three_windows import COV, MEAN, TRUTH
from toolkit.forecast import Forecast
from toolkit.metrics import (
    ade,
    confidence_score,
    coverage_2d,
    cs_x,
    cs_y,
    displacement,
    fde,
)
from toolkit.metrics.coverage import mahalanobis_sq, within_2sigma
from toolkit.metrics.table import METRICS
from toolkit.scoring.evaluate import score_forecast


@pytest.fixture
def gaussian() -> Forecast:
    return Forecast(mean=MEAN, cov=COV)


def test_displacement_golden(gaussian):
    np.testing.assert_allclose(displacement(gaussian, TRUTH), [[5.0, 5.0], [3.0, 0.2], [0.0, 5.0]])


def test_ade_fde_golden(gaussian):
    np.testing.assert_allclose(ade(gaussian, TRUTH), [5.0, 1.6, 2.5])
    np.testing.assert_allclose(fde(gaussian, TRUTH), [5.0, 0.2, 5.0])


def test_confidence_scores_golden(gaussian):
    np.testing.assert_allclose(cs_x(gaussian, TRUTH), [50.0, 100.0, 100.0])
    np.testing.assert_allclose(cs_y(gaussian, TRUTH), [0.0, 50.0, 100.0])
    np.testing.assert_array_equal(confidence_score(gaussian, TRUTH, 0), cs_x(gaussian, TRUTH))
    np.testing.assert_array_equal(
        within_2sigma(gaussian, TRUTH, 1), [[False, False], [False, True], [True, True]]
    )


def test_mahalanobis_golden(gaussian):
    np.testing.assert_allclose(
        mahalanobis_sq(gaussian, TRUTH), [[13.0, 6.25], [9.0, 0.16], [0.0, 492.0 / 71.75]], rtol=1e-9
    )


@pytest.mark.parametrize(
    "level, expected",
    [(0.95, [0.0, 0.5, 0.5]), (0.5, [0.0, 0.5, 0.5]), (0.999, [1.0, 1.0, 1.0]), (0.9999999, [1.0, 1.0, 1.0])],
)
def test_coverage_2d_golden(gaussian, level, expected):
    np.testing.assert_allclose(coverage_2d(gaussian, TRUTH, level), expected)


def test_coverage_2d_uses_the_full_covariance(gaussian):
    # window 3 step 2 lies inside both 2-sigma bands but outside the 95 % ellipse
    assert within_2sigma(gaussian, TRUTH, 0)[2, 1] and within_2sigma(gaussian, TRUTH, 1)[2, 1]
    assert coverage_2d(gaussian, TRUTH, 0.95)[2] == 0.5
    uncorrelated = gaussian.with_cov(COV * np.array([[1.0, 0.0], [0.0, 1.0]]))
    # without the correlation the point is inside: 9/9 + 16/16 = 2 < 5.991
    assert coverage_2d(uncorrelated, TRUTH, 0.95)[2] == 1.0


def test_coverage_rejects_bad_levels(gaussian):
    for level in (0.0, 1.0, 1.5, -0.1):
        with pytest.raises(ValueError, match="level"):
            coverage_2d(gaussian, TRUTH, level)


def test_metrics_check_truth_shape(gaussian):
    with pytest.raises(ValueError, match=r"\(3, 2, 2\).*\(3, 3, 2\)"):
        ade(gaussian, np.zeros((3, 3, 2)))


def test_probabilistic_metrics_need_a_covariance():
    deterministic = Forecast(mean=MEAN)
    with pytest.raises(ValueError, match="probabilistic"):
        cs_x(deterministic, TRUTH)
    with pytest.raises(ValueError, match="probabilistic"):
        coverage_2d(deterministic, TRUTH)


def test_score_forecast_golden(gaussian):
    scores = score_forecast(gaussian, TRUTH)
    assert list(scores)[:5] == ["ade", "fde", "cs_x", "cs_y", "coverage_95"]
    np.testing.assert_allclose(scores["ade"], [5.0, 1.6, 2.5])
    np.testing.assert_allclose(scores["fde"], [5.0, 0.2, 5.0])
    np.testing.assert_allclose(scores["cs_x"], [50.0, 100.0, 100.0])
    np.testing.assert_allclose(scores["cs_y"], [0.0, 50.0, 100.0])
    np.testing.assert_allclose(scores["coverage_95"], [0.0, 50.0, 50.0])


def test_score_forecast_deterministic_gives_none_not_zero():
    scores = score_forecast(Forecast(mean=MEAN), TRUTH)
    np.testing.assert_allclose(scores["ade"], [5.0, 1.6, 2.5])
    np.testing.assert_allclose(scores["fde"], [5.0, 0.2, 5.0])
    assert scores["cs_x"] is None and scores["cs_y"] is None and scores["coverage_95"] is None
    for spec in METRICS:
        assert (scores[spec.key] is None) == spec.probabilistic, spec.key


def test_sample_forecast_metrics_use_population_covariance():
    # two samples at +-d around the mean: population variance d^2 (not 2 d^2)
    offsets = np.array([[1.0, 2.0], [-1.0, -2.0]])
    samples = MEAN[:, None] + np.stack([np.broadcast_to(o, MEAN.shape[1:]) for o in offsets])[None]
    f = Forecast(mean=MEAN, samples=samples)
    np.testing.assert_allclose(f.cov[0, 0], [[1.0, 2.0], [2.0, 4.0]])
    # window 2 step 1: truth offset (0, 3) against sigma_y = 2 -> 3 < 4 inside; sigma_x 1 -> 0 < 2
    assert within_2sigma(f, TRUTH, 1)[1, 0] and within_2sigma(f, TRUTH, 0)[1, 0]
    np.testing.assert_allclose(ade(f, TRUTH), [5.0, 1.6, 2.5])
