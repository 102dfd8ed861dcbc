"""Best-of-K errors (toolkit.metrics.best_of_k).

Golden fixture: three windows, three samples, two steps; each sample is the
truth shifted along x by these distances at steps 1, 2:

    w1: (0, 0), (5, 5), (1, 1)   ADE 0, 5, 1       FDE 0, 5, 1
    w2: (0, 2), (3, 0), (4, 4)   ADE 1, 1.5, 4     FDE 2, 0, 4
    w3: (1, 1), (2, 0), (5, 5)   ADE 1, 1, 5       FDE 1, 0, 5

joint rule (best sample by ADE gives both; ties to the lowest index):
    min ADE 0, 1, 1 and min FDE 0, 2, 1
independent rule: min ADE 0, 1, 1 and min FDE 0, 0, 0.
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.forecast import Forecast
from toolkit.metrics.best_of_k import best_of_k, min_ade_k, min_fde_k
from toolkit.metrics.displacement import ade
from toolkit.metrics.table import metric_spec

TRUTH = np.array([
    [[3.0, 4.0], [1.0, 5.0]],
    [[0.0, 3.0], [0.0, 0.2]],
    [[1.0, 1.0], [5.0, -2.0]],
])
SHIFTS = np.array([
    [[0.0, 0.0], [5.0, 5.0], [1.0, 1.0]],
    [[0.0, 2.0], [3.0, 0.0], [4.0, 4.0]],
    [[1.0, 1.0], [2.0, 0.0], [5.0, 5.0]],
])


def sample_forecast() -> Forecast:
    samples = np.repeat(TRUTH[:, None], 3, axis=1).copy()
    samples[..., 0] += SHIFTS
    return Forecast(mean=samples.mean(axis=1), samples=samples)


def test_joint_rule_golden():
    f = sample_forecast()
    np.testing.assert_allclose(min_ade_k(f, TRUTH, k=3), [0.0, 1.0, 1.0])
    np.testing.assert_allclose(min_fde_k(f, TRUTH, k=3), [0.0, 2.0, 1.0])


def test_independent_rule_golden():
    f = sample_forecast()
    a, b = best_of_k(f, TRUTH, k=3, selection="independent")
    np.testing.assert_allclose(a, [0.0, 1.0, 1.0])
    np.testing.assert_allclose(b, [0.0, 0.0, 0.0])


def test_k_takes_the_first_samples():
    f = sample_forecast()
    # with K = 1 only the first sample counts
    np.testing.assert_allclose(min_ade_k(f, TRUTH, k=1), [0.0, 1.0, 1.0])
    np.testing.assert_allclose(min_fde_k(f, TRUTH, k=1), [0.0, 2.0, 1.0])
    # K larger than the samples held: all of them
    np.testing.assert_allclose(min_fde_k(f, TRUTH, k=20, selection="independent"), [0.0, 0.0, 0.0])


def test_against_a_loop():
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(7, 25, 4, 2))
    truth = rng.normal(size=(7, 4, 2))
    f = Forecast(mean=samples.mean(axis=1), samples=samples)
    for k in (1, 5, 20):
        ref_ade, ref_fde, ind_fde = [], [], []
        for i in range(7):
            errors = [np.linalg.norm(samples[i, s] - truth[i], axis=-1) for s in range(k)]
            best = int(np.argmin([e.mean() for e in errors]))
            ref_ade.append(errors[best].mean())
            ref_fde.append(errors[best][-1])
            ind_fde.append(min(e[-1] for e in errors))
        a, b = best_of_k(f, truth, k=k)
        np.testing.assert_allclose(a, ref_ade)
        np.testing.assert_allclose(b, ref_fde)
        np.testing.assert_allclose(best_of_k(f, truth, k=k, selection="independent")[1], ind_fde)


def test_gaussian_forecasts_are_sampled_with_a_fixed_seed():
    rng = np.random.default_rng(1)
    n = 50
    mean = rng.normal(size=(n, 3, 2))
    cov = np.broadcast_to(np.eye(2) * 0.5, (n, 3, 2, 2)).copy()
    truth = mean + rng.normal(size=(n, 3, 2))
    f = Forecast(mean=mean, cov=cov)
    first = min_ade_k(f, truth)
    np.testing.assert_array_equal(first, min_ade_k(Forecast(mean=mean, cov=cov), truth))
    assert not np.array_equal(first, min_ade_k(f, truth, seed=5))
    # the best of 20 beats a single draw and the mean's ADE on average
    assert first.mean() < min_ade_k(f, truth, k=1).mean()
    assert first.mean() < ade(f, truth).mean()
    # zero covariance: every draw is the mean
    still = Forecast(mean=mean, cov=np.zeros_like(cov))
    np.testing.assert_allclose(min_ade_k(still, truth), ade(still, truth))


def test_table_columns():
    f = sample_forecast()
    np.testing.assert_allclose(metric_spec("min_ade_20").fn(f, TRUTH), [0.0, 1.0, 1.0])
    np.testing.assert_allclose(metric_spec("min_fde_20").fn(f, TRUTH), [0.0, 2.0, 1.0])
    # the independent rule's column (published numbers of Social-GAN's and the CVM paper's code)
    np.testing.assert_allclose(metric_spec("min_fde_ind_20").fn(f, TRUTH), [0.0, 0.0, 0.0])


def test_bad_arguments_raise():
    f = sample_forecast()
    with pytest.raises(ValueError, match="selection"):
        best_of_k(f, TRUTH, selection="scene")
    with pytest.raises(ValueError, match="k must"):
        best_of_k(f, TRUTH, k=0)
    with pytest.raises(ValueError, match="probabilistic"):
        min_ade_k(Forecast(mean=TRUTH), TRUTH)
