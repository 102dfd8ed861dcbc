"""Constant-velocity extrapolation of the last observed velocity."""

from __future__ import annotations

import numpy as np

from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor
from toolkit.windows import Windows


class ConstantVelocity(BasePredictor):
    """Constant velocity: extrapolates the mean velocity of the last ``n_velocity`` observed steps.

    Parameters
    ----------
    n_velocity : int
        Number of last backward differences averaged into the velocity
        (1: the last step only).
    """

    probabilistic = False
    stochastic = False
    cost = "light"

    def __init__(self, n_velocity: int = 1):
        self.n_velocity = n_velocity

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        xy = obs.obs
        k = int(min(max(self.n_velocity, 1), xy.shape[1] - 1))
        step = (xy[:, -1] - xy[:, -1 - k]) / k
        mean = xy[:, -1][:, None, :] + step[:, None, :] * np.arange(1, horizon + 1)[None, :, None]
        return Forecast(mean=mean)
