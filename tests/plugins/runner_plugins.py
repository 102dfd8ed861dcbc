"""Predictors for runner tests: fast, stochastic, and deliberately misbehaving ones.

Each reads its behaviour from the environment only where a test needs to
provoke a failure at a chosen moment.
"""

from __future__ import annotations

import os
import signal
import sys
import time

import numpy as np

from toolkit import BasePredictor, Forecast, register_predictor
from toolkit.progress import report_phase


@register_predictor("jitter-cv", description="Constant velocity with seeded Gaussian noise (stochastic)")
class JitterCV(BasePredictor):
    """Constant velocity whose per-step variance and a small seeded offset make seeds differ."""

    def __init__(self, sigma: float = 0.3, seed: int = 0, delay: float = 0.0):
        self.sigma = sigma
        self.seed = seed
        self.delay = delay

    def _fit(self, train, val):
        time.sleep(self.delay)
        rng = np.random.default_rng(self.seed)
        self.offset_ = float(rng.normal(0.0, 0.05))

    def _predict(self, obs, horizon, seed):
        v = obs.obs[:, -1] - obs.obs[:, -2]
        steps = np.arange(1, horizon + 1)[None, :, None]
        mean = obs.obs[:, -1][:, None] + v[:, None] * steps + self.offset_
        var = (self.sigma * np.sqrt(steps[..., 0])) ** 2
        cov = var[..., None, None] * np.eye(2)
        return Forecast(mean=mean, cov=np.broadcast_to(cov, mean.shape[:2] + (2, 2)).copy())


@register_predictor("sleeper", description="Hangs in fit")
class Sleeper(BasePredictor):
    """Sleeps far longer than any test's job timeout."""

    def _fit(self, train, val):
        time.sleep(600)

    def _predict(self, obs, horizon, seed):  # pragma: no cover - never reached
        raise AssertionError


@register_predictor("killed", description="Its process is killed (as by the out-of-memory killer)")
class Killed(BasePredictor):
    """Sends SIGKILL to its own process during fit."""

    def _fit(self, train, val):
        os.kill(os.getpid(), signal.SIGKILL)

    def _predict(self, obs, horizon, seed):  # pragma: no cover - never reached
        raise AssertionError


@register_predictor("not-psd", description="Returns a covariance that is not positive semi-definite")
class NotPSD(BasePredictor):
    """Negative variances."""

    def _predict(self, obs, horizon, seed):
        mean = np.repeat(obs.obs[:, -1:], horizon, axis=1)
        cov = np.broadcast_to(-np.eye(2), mean.shape[:2] + (2, 2)).copy()
        return Forecast(mean=mean, cov=cov)


@register_predictor("inf-maker", description="Returns infinite positions")
class InfMaker(BasePredictor):
    """Infinite means."""

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=np.full((len(obs), horizon, 2), np.inf))


@register_predictor("jitter-cv-2", description="A second stochastic constant velocity (for grouping tests)")
class JitterCV2(JitterCV):
    """Same as jitter-cv under another name."""


@register_predictor("flaky", description="Constant velocity that raises in fit when TRAJ_TEST_FLAKY=1")
class Flaky(JitterCV):
    """Fails on demand, to check that a recomputed failure never shows an old result."""

    def _fit(self, train, val):
        if os.environ.get("TRAJ_TEST_FLAKY") == "1":
            raise RuntimeError("flaky failure on demand")
        super()._fit(train, val)


@register_predictor("scribbler", description="Damages its worker's progress file, then predicts constant velocity")
class Scribbler(BasePredictor):
    """Overwrites the worker's progress file with broken JSON (and then a JSON list), waiting each time.

    The parent polls the file meanwhile; the job itself must still succeed.
    """

    probabilistic = False
    stochastic = False

    def _fit(self, train, val):
        progress = next((a for a in sys.argv if a.endswith(".progress.json")), None)
        for damage in ('{"key": "x", "phase": "running", "events": [{"seq": ', "[1, 2, 3]", "\x00\xff"):
            if progress is not None:
                with open(progress, "w", encoding="utf-8", errors="replace") as fh:
                    fh.write(damage)
            report_phase("scribbling", step=None, loss=float("nan"))
            time.sleep(0.5)

    def _predict(self, obs, horizon, seed):
        v = obs.obs[:, -1] - obs.obs[:, -2]
        steps = np.arange(1, horizon + 1)[None, :, None]
        return Forecast(mean=obs.obs[:, -1][:, None] + v[:, None] * steps)
