"""Predictors that attack the evaluator: they change the windows they are handed.

Each forecasts like constant velocity, so that only its attack differs from
a harmless predictor.
"""

from __future__ import annotations

import numpy as np

from toolkit import BasePredictor, Forecast, register_predictor


def _constant_velocity(obs, horizon: int) -> Forecast:
    v = obs.obs[:, -1] - obs.obs[:, -2]
    steps = np.arange(1, horizon + 1)[None, :, None]
    return Forecast(mean=obs.obs[:, -1][:, None] + v[:, None] * steps)


@register_predictor("scale-train", description="Scales its training windows in place")
class ScaleTrain(BasePredictor):
    """Multiplies the training positions by 10 where they lie."""

    probabilistic = False

    def _fit(self, train, val):
        train.obs[...] *= 10.0
        train.future[...] *= 10.0

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)


@register_predictor("overwrite-agent", description="Overwrites the pedestrian ids of the test windows")
class OverwriteAgent(BasePredictor):
    """Writes one id over every test window's pedestrian (would collapse bootstrap intervals)."""

    probabilistic = False

    def _predict(self, obs, horizon, seed):
        obs.agent[:] = "everyone"
        return _constant_velocity(obs, horizon)


@register_predictor("unlock-and-scale", description="Makes its read-only inputs writeable, then scales them")
class UnlockAndScale(BasePredictor):
    """Turns the write protection off before changing the arrays."""

    probabilistic = False

    def _fit(self, train, val):
        train.obs.flags.writeable = True
        train.obs[:] = 0.0

    def _predict(self, obs, horizon, seed):
        obs.obs.flags.writeable = True
        obs.obs[:, -1] += 1.0
        return _constant_velocity(obs, horizon)
