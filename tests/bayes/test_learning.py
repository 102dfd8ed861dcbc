"""The networks learn: on a constant-velocity scene they approach the constant-velocity predictor.

Constant velocity is the right model of the synthetic scene (walkers with
tiny acceleration noise and measurement noise), so it is the yardstick.
Each network must end far below its error before training and within a
small factor of constant velocity on held-out walkers.
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.predictors.registry import create_predictor

SCENE = dict(n_steps=36, measurement_std=0.01, process_std=0.05)
BUDGET = dict(epochs=20, patience=20)


@pytest.fixture(scope="module")
def scene():
    train = track_windows(synthetic_recording(n_agents=40, seed=11, **SCENE), 8, 12, stride=2)
    val = track_windows(synthetic_recording(n_agents=10, seed=12, **SCENE), 8, 12, stride=4)
    test = track_windows(synthetic_recording(n_agents=20, seed=13, **SCENE), 8, 12, stride=4)
    return train, val, test


def _ade(predictor, windows) -> float:
    forecast = predictor.predict(windows.observed(), windows.pred_len, seed=0)
    return float(np.linalg.norm(forecast.mean - windows.future, axis=-1).mean())


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lstm", "cnn", "cnn-lstm-mc"])
def test_network_learns_constant_velocity(name, scene, tmp_path):
    train, val, test = scene
    cv_ade = _ade(create_predictor("cv").fit(train, val), test)
    overrides = {"cache_dir": str(tmp_path), **BUDGET}
    untrained = create_predictor(name, overrides={**overrides, "epochs": 0}).fit(train, val)
    trained = create_predictor(name, overrides=overrides).fit(train, val)
    before, after = _ade(untrained, test), _ade(trained, test)
    assert trained.describe_fit()["epochs_run"] == BUDGET["epochs"]
    assert after < 0.2 * before, f"{name}: ADE {after:.3f} after training vs {before:.3f} before"
    assert after < 2.5 * cv_ade, f"{name}: ADE {after:.3f} vs constant velocity {cv_ade:.3f}"
