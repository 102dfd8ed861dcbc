"""A predictor for the scheduling tests: deterministic, declared heavy, in a model group of its own."""

from __future__ import annotations

import time

import numpy as np

from toolkit import BasePredictor, Forecast, register_predictor


@register_predictor("slow-heavy", description="Constant velocity that takes its time to fit (declared heavy)")
class SlowHeavy(BasePredictor):
    """Constant velocity after a short wait in fit (deterministic: cheap to score); the runner should start it first."""

    probabilistic = False
    stochastic = False
    model_group = "slow-heavy"
    cost = "heavy"

    def __init__(self, delay: float = 0.5):
        self.delay = delay

    def _fit(self, train, val):
        time.sleep(self.delay)

    def _predict(self, obs, horizon, seed):
        v = obs.obs[:, -1] - obs.obs[:, -2]
        return Forecast(mean=obs.obs[:, -1][:, None] + v[:, None] * np.arange(1, horizon + 1)[None, :, None])
