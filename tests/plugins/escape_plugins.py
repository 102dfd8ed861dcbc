"""Predictors whose code escapes the job: it exits, interrupts, kills its process, or leaves a new session.

Each forecasts like constant velocity when it does not escape. Behaviour is read from the environment:

``TRAJ_TEST_EXIT_CODE``
    The code ``exiter`` and ``hard-exiter`` exit with (default 0).
``TRAJ_TEST_CHILD_PID_FILE``
    Where ``session-leaver`` and ``group-leaving-exiter`` write the process ids of the processes they leave
    running.
``TRAJ_TEST_SLEEP``
    Seconds ``napper`` sleeps in fit (default 3600).
``TRAJ_TEST_NAP_FILE``
    A file ``napper`` creates as it starts to sleep (none by default).
``TRAJ_TEST_LEAVER_SLEEP``
    Seconds ``session-leaver`` sleeps after starting its children (default 0).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from toolkit import BasePredictor, Forecast, register_predictor


def _constant_velocity(obs, horizon: int) -> Forecast:
    v = obs.obs[:, -1] - obs.obs[:, -2]
    steps = np.arange(1, horizon + 1)[None, :, None]
    return Forecast(mean=obs.obs[:, -1][:, None] + v[:, None] * steps)


def _note(pid: int) -> None:
    """Add a process left running to ``TRAJ_TEST_CHILD_PID_FILE`` at once (so that a failing test can end it)."""
    pid_file = os.environ.get("TRAJ_TEST_CHILD_PID_FILE")
    if pid_file:
        with open(pid_file, "a") as fh:
            fh.write(f"{pid} ")


def _code() -> int:
    return int(os.environ.get("TRAJ_TEST_EXIT_CODE", "0") or 0)


@register_predictor("exiter", description="Calls sys.exit() in predict")
class Exiter(BasePredictor):
    """``sys.exit(TRAJ_TEST_EXIT_CODE)`` when asked to forecast."""

    probabilistic = False

    def _predict(self, obs, horizon, seed):
        sys.exit(_code())


@register_predictor("interrupter", description="Raises KeyboardInterrupt itself in fit")
class Interrupter(BasePredictor):
    """Raises ``KeyboardInterrupt`` without any SIGINT."""

    probabilistic = False

    def _fit(self, train, val):
        raise KeyboardInterrupt

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)


@register_predictor("hard-exiter", description="Ends its process with os._exit() in fit")
class HardExiter(BasePredictor):
    """``os._exit(TRAJ_TEST_EXIT_CODE)``: the process ends at once, nothing is cleaned up."""

    probabilistic = False

    def _fit(self, train, val):
        os._exit(_code())

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)


@register_predictor("napper", description="Sleeps in fit (TRAJ_TEST_SLEEP seconds)")
class Napper(BasePredictor):
    """Constant velocity after a long sleep in fit."""

    probabilistic = False

    def _fit(self, train, val):
        if os.environ.get("TRAJ_TEST_NAP_FILE"):
            open(os.environ["TRAJ_TEST_NAP_FILE"], "w").close()
        time.sleep(float(os.environ.get("TRAJ_TEST_SLEEP", "3600")))

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)


@register_predictor("session-leaver", description="Leaves children in a new session and a new process group")
class SessionLeaver(BasePredictor):
    """Starts sleeping processes that leave the worker's process group (two children, an orphaned grandchild in a
    session of its own), then forecasts constant velocity."""

    probabilistic = False

    def _fit(self, train, val):
        sleep = [sys.executable, "-c", "import time; time.sleep(300)"]
        _note(subprocess.Popen(sleep, start_new_session=True).pid)
        _note(subprocess.Popen(sleep, process_group=0).pid)
        # a daemon: a child that starts a grandchild in a new session and exits at once, orphaning it
        daemonize = ("import subprocess, sys; print(subprocess.Popen(sys.argv[1:], start_new_session=True,"
                     " stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).pid)")
        _note(int(subprocess.run([sys.executable, "-c", daemonize, *sleep], capture_output=True, text=True,
                                 check=True).stdout))
        time.sleep(float(os.environ.get("TRAJ_TEST_LEAVER_SLEEP", "0") or 0))

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)


@register_predictor("group-leaving-exiter", description="Leaves a child in a process group of its own, then os._exit()")
class GroupLeavingExiter(BasePredictor):
    """Starts a sleeping child in a new process group (its worker's session) and ends its process at once: the
    child is never seen by a poll of the worker's tree, and is handed to init."""

    probabilistic = False

    def _fit(self, train, val):
        _note(subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], process_group=0).pid)
        os._exit(1)

    def _predict(self, obs, horizon, seed):
        return _constant_velocity(obs, horizon)
