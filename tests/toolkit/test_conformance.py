"""The conformance suite itself: broken predictors fail the right check, checks run one by one.

Every registered predictor passes it: see ``tests/test_conformance.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.conformance import (
    CHECKS,
    PredictorCheck,
    check_predictor,
    default_data,
)


@pytest.fixture(scope="module")
def data():
    return default_data()


# ----------------------------------------------------------- broken predictors
class LastPosition(BasePredictor):
    """Stands still; a correct, deterministic reference for the broken variants."""

    name = "last-position"
    probabilistic = False

    def __init__(self, spread: float = 0.0):
        self.spread = spread

    def _fit(self, train, val):
        self.scale_ = float(np.std(train.future - train.obs[:, -1:]))

    def _mean(self, obs, horizon):
        return np.repeat(obs.obs[:, -1:], horizon, axis=1)

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=self._mean(obs, horizon))


class WrongShape(LastPosition):
    """Returns one step too many."""

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=self._mean(obs, horizon + 1))


class MutatesInput(LastPosition):
    """Overwrites the first observed position of its input (forecasts unaffected)."""

    def _predict(self, obs, horizon, seed):
        obs.obs[:, 0] = 0.0
        return super()._predict(obs, horizon, seed)


class Unseeded(LastPosition):
    """Adds noise from an unseeded generator."""

    probabilistic = True

    def _predict(self, obs, horizon, seed):
        rng = np.random.default_rng()
        mean = self._mean(obs, horizon) + rng.normal(scale=0.1, size=(len(obs), horizon, 2))
        cov = np.broadcast_to(np.eye(2) * 0.1, (len(obs), horizon, 2, 2)).copy()
        return Forecast(mean=mean, cov=cov)


class NoFitCheck(LastPosition):
    """Predicts before ``fit`` without complaint."""

    def predict(self, obs, horizon, *, seed=0):
        return self._predict(obs, int(horizon), int(seed))


class MutatesValidation(LastPosition):
    """Overwrites the validation windows and the agents of the training windows in ``fit``."""

    def _fit(self, train, val):
        super()._fit(train, val)
        if val is not None:
            val.obs[:, 0] = 0.0
        train.agent[:] = "someone"


class NotPSD(LastPosition):
    """Returns a covariance with a negative eigenvalue."""

    probabilistic = True

    def _predict(self, obs, horizon, seed):
        cov = np.broadcast_to(np.array([[1.0, 2.0], [2.0, 1.0]]), (len(obs), horizon, 2, 2)).copy()
        return Forecast(mean=self._mean(obs, horizon), cov=cov)


class ClaimsProbabilistic(LastPosition):
    """Flagged probabilistic, but returns a mean only."""

    probabilistic = True


class FitReturnsNone(LastPosition):
    """Forgets to return ``self`` from ``fit``."""

    def fit(self, train, val=None):
        super().fit(train, val)
        return None


class ForgetsStateOnLoad(LastPosition):
    """Its forecasts depend on state that ``save`` does not write."""

    def _fit(self, train, val):
        self._offset = 1.0  # private, not ending in "_": not saved

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=self._mean(obs, horizon) + getattr(self, "_offset", 0.0))


def _failed(cls, data) -> set[str]:
    report = check_predictor(cls, data)
    assert len(report.outcomes) == len(CHECKS)
    return {o.name for o in report.failures()}


def test_reference_predictor_passes(data):
    assert _failed(LastPosition, data) == set()


@pytest.mark.parametrize(
    "cls, expected",
    [
        (WrongShape, "check_shapes_and_horizon"),
        (MutatesInput, "check_input_not_mutated"),
        (Unseeded, "check_same_seed_same_forecast"),
        (NoFitCheck, "check_predict_before_fit_raises"),
        (NotPSD, "check_finite_and_psd"),
        (ClaimsProbabilistic, "check_probabilistic_flag"),
        (FitReturnsNone, "check_fit_returns_self"),
        (ForgetsStateOnLoad, "check_save_load_roundtrip"),
    ],
)
def test_broken_predictor_fails_the_right_check(cls, expected, data):
    failed = _failed(cls, data)
    assert expected in failed
    # checks that do not touch the fault still pass
    assert "check_has_name_and_params" not in failed


@pytest.mark.parametrize(
    "cls, exactly",
    [
        (MutatesInput, {"check_input_not_mutated"}),
        (NoFitCheck, {"check_predict_before_fit_raises"}),
        (ClaimsProbabilistic, {"check_probabilistic_flag"}),
        (ForgetsStateOnLoad, {"check_save_load_roundtrip"}),
    ],
)
def test_isolated_faults_fail_only_their_check(cls, exactly, data):
    assert _failed(cls, data) == exactly


def test_report_lists_failures_in_its_message(data):
    report = check_predictor(WrongShape, data)
    assert not report.passed
    with pytest.raises(AssertionError, match=r"check_shapes_and_horizon: PredictorError.*shape"):
        report.raise_if_failed()


def test_a_subset_of_checks_can_be_run(data):
    report = check_predictor(MutatesInput, data, checks=["input_not_mutated", "check_fit_returns_self"])
    assert [o.name for o in report.outcomes] == ["check_fit_returns_self", "check_input_not_mutated"]
    assert [o.passed for o in report.outcomes] == [True, False]
    with pytest.raises(ValueError, match="unknown checks"):
        check_predictor(MutatesInput, data, checks=["no_such_check"])


def test_mutating_validation_or_metadata_in_fit_is_caught():
    data = default_data()  # fresh: the predictor damages what it is given
    assert "check_input_not_mutated" in _failed(MutatesValidation, data)


# ----------------------------------------------------------- one check at a time
def test_generate_only_yields_one_named_check_each_and_runs_nothing(data):
    calls = []

    def factory():
        calls.append(1)
        return LastPosition()

    generated = list(check_predictor(factory, data, generate_only=True))
    assert len(calls) == 1  # the name only
    assert all(isinstance(c, PredictorCheck) for c in generated)
    assert [c.name for c in generated] == [c.__name__ for c in CHECKS]
    assert generated[0].id == "last-position-check_has_name_and_params"
    for check in generated:
        check()


def test_a_generated_check_raises_when_it_fails(data):
    checks = {c.name: c for c in check_predictor(WrongShape, data, generate_only=True)}
    with pytest.raises(Exception, match="shape"):
        checks["check_shapes_and_horizon"]()
    checks["check_predict_before_fit_raises"]()
    subset = check_predictor(MutatesInput, data, checks=["input_not_mutated"], generate_only=True)
    (only,) = list(subset)
    with pytest.raises(AssertionError, match="predict changed obs"):
        only()


def test_a_generated_check_without_data_uses_the_default_data_and_copies_it():
    (check,) = check_predictor(MutatesValidation, checks=["fit_returns_self"], generate_only=True)
    check()
    check()  # a fresh copy each time: the damage of the first run is not seen


def test_default_data_holds_out_whole_pedestrians(data):
    agents = sorted(set(data.train.agent) | set(data.val.agent) | set(data.test.agent))
    assert set(data.test.agent) == set(agents[-4:]) and set(data.val.agent) == set(agents[-8:-4])
    assert (len(data.train), len(data.val), len(data.test)) == (96, 24, 24)
