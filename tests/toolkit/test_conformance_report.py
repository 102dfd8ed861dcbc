"""The readable conformance report: one line per check, the cause of the first failure once."""

from __future__ import annotations

import numpy as np

from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.conformance import CHECKS, check_predictor


class StandStill(BasePredictor):
    name = "stand-still"
    probabilistic = True

    def __init__(self, sigma: float = 1.0):
        self.sigma = sigma

    def _predict(self, obs, horizon, seed):
        mean = np.repeat(obs.obs[:, -1:], horizon, axis=1)
        return Forecast(mean=mean, cov=np.broadcast_to(self.sigma**2 * np.eye(2), mean.shape[:2] + (2, 2)).copy())


class Raising(StandStill):
    name = "raising"

    def _predict(self, obs, horizon, seed):
        return self.where_to(obs)

    def where_to(self, obs):
        raise RuntimeError("no idea where to go")


def test_a_conforming_predictor_gets_one_ok_line_per_check() -> None:
    lines = check_predictor(StandStill).format().splitlines()
    assert lines[0] == f"stand-still: {len(CHECKS)} of {len(CHECKS)} checks passed"
    assert len(lines) == 1 + len(CHECKS) and all(line.startswith("  ok    ") for line in lines[1:])


def test_the_first_failures_cause_is_given_once_with_its_place() -> None:
    text = check_predictor(Raising).format()
    lines = text.splitlines()
    assert lines[0].startswith("raising: ") and lines[0].endswith(f"of {len(CHECKS)} checks passed")
    assert len(lines) == 2 + len(CHECKS)
    assert text.count("RuntimeError: no idea where to go") == 2  # its first FAIL line and the cause
    assert sum("same cause as" in line for line in lines) >= 5
    assert lines[-1].startswith("cause of the first failure (") and "test_conformance_report.py:" in lines[-1]
    assert "in where_to: RuntimeError: no idea where to go" in lines[-1]
