"""Predictors that take their Dask worker down with them: one ends the worker's process, one sleeps in fit.

Each forecasts like constant velocity, so that only its misbehaviour differs
from a harmless predictor. How long ``sleep-in-fit`` sleeps is read from the
environment (``TRAJ_TEST_FIT_SLEEP``, seconds; default 300), which worker
processes inherit from the test that starts their cluster.
"""

from __future__ import annotations

import os
import time

import numpy as np

from toolkit import BasePredictor, Forecast, register_predictor


def _constant_velocity(obs, horizon: int) -> Forecast:
    v = obs.obs[:, -1] - obs.obs[:, -2]
    steps = np.arange(1, horizon + 1)[None, :, None]
    return Forecast(mean=obs.obs[:, -1][:, None] + v[:, None] * steps)


@register_predictor("exit-in-fit", description="Ends its process with os._exit(0) in fit")
class ExitInFit(BasePredictor):
    """Ends the process it runs in, without unwinding (no exception, no clean-up)."""

    probabilistic = False

    def _fit(self, train, val):
        os._exit(0)

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)


@register_predictor("sleep-in-fit", description="Sleeps in fit (TRAJ_TEST_FIT_SLEEP seconds)")
class SleepInFit(BasePredictor):
    """Holds its worker thread in ``time.sleep``, which no cancellation interrupts."""

    probabilistic = False

    def _fit(self, train, val):
        time.sleep(float(os.environ.get("TRAJ_TEST_FIT_SLEEP", "300") or 300))

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)
