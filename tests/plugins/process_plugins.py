"""Predictors whose processes misbehave: a slow import, a child process left behind.

Behaviour is read from the environment, so that a test chooses it:

``TRAJ_TEST_IMPORT_DELAY``
    Seconds this module sleeps while it is imported (a slow plug-in start-up).
``TRAJ_TEST_CHILD_PID_FILE``
    Where ``forker`` writes the process id of the child it leaves running.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from toolkit import BasePredictor, Forecast, register_predictor

time.sleep(float(os.environ.get("TRAJ_TEST_IMPORT_DELAY", "0") or 0))


def _constant_velocity(obs, horizon: int) -> Forecast:
    v = obs.obs[:, -1] - obs.obs[:, -2]
    steps = np.arange(1, horizon + 1)[None, :, None]
    return Forecast(mean=obs.obs[:, -1][:, None] + v[:, None] * steps)


@register_predictor("forker", description="Starts a child process that outlives fit")
class Forker(BasePredictor):
    """Constant velocity that leaves a sleeping child process behind in fit."""

    probabilistic = False

    def _fit(self, train, val):
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
        pid_file = os.environ.get("TRAJ_TEST_CHILD_PID_FILE")
        if pid_file:
            with open(pid_file, "w") as fh:
                fh.write(str(child.pid))

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)


@register_predictor("slow-start-cv", description="Constant velocity from a plug-in that is slow to import")
class SlowStartCV(BasePredictor):
    """Fast itself; its module sleeps at import when asked to."""

    probabilistic = False

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)
