"""Interaction-aware baselines (baselines.social_force): conformance, avoidance, fallback, learned spread."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.constant_velocity import ConstantVelocity
from baselines.social_force import CVAvoid, SocialForce, SocialForceGauss, _heading_frames, social_force_rollout
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.metrics.social import col_ii, segment_min_distance
from toolkit.predictors.conformance import ConformanceData, check_predictor, default_data
from toolkit.windows import Neighbours, Windows

OBS, PRED, DT = 8, 12, 0.4
#: Interaction strong enough to matter at walking speed (the fitted values on ETH/UCY are far weaker).
STRONG = {"tau": 1.0, "strength": 10.0, "repulsion_range": 1.0, "anisotropy": 0.35}
FACTORIES = {
    "social-force": lambda: SocialForce(max_fit_windows=100, max_iter=10),
    "social-force-gauss": lambda: SocialForceGauss(max_fit_windows=100, max_iter=10),
    "cv-avoid": lambda: CVAvoid(),
}


def neighbour_data() -> ConformanceData:
    """The conformance scene with neighbours, split by pedestrian like :func:`default_data`."""
    w = track_windows(synthetic_recording(n_agents=24, n_steps=30, seed=0, stagger=False), OBS, PRED, stride=2,
                      neighbours=True)
    agents = np.unique(w.agent)
    is_test, is_val = np.isin(w.agent, agents[-4:]), np.isin(w.agent, agents[-8:-4])
    return ConformanceData(w.subset(~is_test & ~is_val), w.subset(is_val), w.subset(is_test))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_conformance_with_neighbours(name):
    """The suite on windows with neighbours (tests/test_conformance.py runs it on windows without)."""
    check_predictor(FACTORIES[name], neighbour_data()).raise_if_failed()


def head_on() -> Windows:
    """Two walkers at 1.2 m/s straight at each other, 0.1 m apart sideways; they meet 5 steps into the future."""
    t = np.arange(OBS + PRED)
    me = np.stack([-6.0 + 1.2 * DT * t, np.zeros(t.size)], axis=1)
    other = np.stack([6.0 - 1.2 * DT * t, np.full(t.size, 0.1)], axis=1)
    nb = Neighbours(other[None, None, :OBS], other[None, None, OBS:], np.ones((1, 1, OBS + PRED), bool),
                    np.array([["f:2"]]))
    return Windows(me[None, :OBS], me[None, OBS:], np.array(["f:1"]), np.zeros(1), np.array(["f"]), DT, nb)


def test_social_force_avoids_the_head_on_collision_constant_velocity_makes():
    w = head_on()
    cv = ConstantVelocity().fit(w).predict(w.observed(), PRED)
    assert col_ii(cv, w).tolist() == [1.0]
    for predictor in (SocialForce(**STRONG), CVAvoid()):
        f = predictor.fit(w).predict(w.observed(), PRED)
        assert col_ii(f, w).tolist() == [0.0] and col_ii(f, w, inter_parts=None).tolist() == [0.0]
        gap = segment_min_distance(f.mean[0], w.neighbours.future[0, 0], inter_parts=None).min()
        assert gap > 0.3, type(predictor).__name__
        # it still walks on
        assert f.mean[0, -1, 0] > w.obs[0, -1, 0] + 2.0


def test_without_neighbours_there_is_no_interaction():
    w = head_on()
    lonely = Windows(w.obs, w.future, w.agent, w.start_frame, w.source, w.dt)
    sf = SocialForce(**STRONG).fit(lonely)
    np.testing.assert_allclose(sf.predict(lonely.observed(), PRED).mean,
                               social_force_rollout(lonely.observed(), PRED, **STRONG))
    # the walker was at constant velocity: with nobody around it keeps it
    np.testing.assert_allclose(sf.predict(lonely.observed(), PRED).mean, w.future, atol=1e-9)
    np.testing.assert_allclose(CVAvoid().fit(lonely).predict(lonely.observed(), PRED).mean,
                               ConstantVelocity().fit(lonely).predict(lonely.observed(), PRED).mean)
    assert sf.describe_fit()["fitted"] == ""


def test_fitting_without_neighbours_fits_the_relaxation_time_only():
    sf = SocialForce(max_fit_windows=100, max_iter=20).fit(default_data().train)
    fit = sf.describe_fit()
    assert fit["fitted"] == "tau" and fit["interaction_fitted"] is False
    assert fit["strength"] == 7.0 and fit["repulsion_range"] == 0.3
    sfn = SocialForce(max_fit_windows=100, max_iter=20).fit(neighbour_data().train)
    assert sfn.describe_fit()["fitted"] == "tau,strength,repulsion_range,anisotropy"


def test_gaussian_spread_is_the_mle_of_training_residuals_in_the_heading_frame():
    data = neighbour_data()
    p = SocialForceGauss(**STRONG, max_fit_windows=10_000).fit(data.train)
    obs = data.train.observed()
    resid = data.train.future - p.predict(obs, PRED).mean
    frames = _heading_frames(obs.obs, DT)
    local = np.einsum("nji,nkj->nki", frames, resid)
    expected = np.einsum("nki,nkj->kij", local, local) / len(data.train)
    np.testing.assert_allclose(p.spread_, expected + 1e-6 * np.eye(2), rtol=1e-10, atol=1e-14)
    f = p.predict(data.test.observed(), PRED)
    f.check()
    var = np.trace(f.cov, axis1=-2, axis2=-1).mean(axis=0)
    assert var[-1] > var[0]
    # rotating a window rotates its covariance
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    one = data.test.subset(np.array([0])).observed()
    turned = Windows(one.obs @ rot.T, None, one.agent, one.start_frame, one.source, one.dt)
    plain = Windows(one.obs, None, one.agent, one.start_frame, one.source, one.dt)
    np.testing.assert_allclose(p.predict(turned, PRED).cov[0], rot @ p.predict(plain, PRED).cov[0] @ rot.T,
                               atol=1e-12)
    # beyond the trained horizon the last step's spread grows quadratically
    longer = p.predict(plain, PRED + 3)
    assert isinstance(longer, Forecast) and longer.cov.shape == (1, PRED + 3, 2, 2)


def test_bad_parameters_name_themselves():
    with pytest.raises(ConfigError, match="anisotropy"):
        SocialForce(anisotropy=2.0).fit(default_data().train)
    with pytest.raises(ConfigError, match="safety_distance"):
        CVAvoid(safety_distance=-1.0).fit(default_data().train)


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_neighbours_are_not_mutated(name):
    import copy

    data = neighbour_data()
    obs = data.test.observed()
    before = copy.deepcopy(obs.neighbours)
    FACTORIES[name]().fit(data.train, data.val).predict(obs, PRED)
    np.testing.assert_array_equal(obs.neighbours.obs, before.obs)
    np.testing.assert_array_equal(obs.neighbours.mask, before.mask)
    np.testing.assert_array_equal(obs.neighbours.agent, before.agent)
