"""toolkit.compare: names on worker processes, objects and classes in this process, names checked."""

from __future__ import annotations

import numpy as np
import pytest

import toolkit
from toolkit import BasePredictor, Forecast
from toolkit.errors import ConfigError


class Drift(BasePredictor):
    """Moves the last observed position by a fixed offset per step (deterministic)."""

    probabilistic = False
    stochastic = False

    def __init__(self, step: float = 0.0):
        self.step = step

    def _predict(self, obs, horizon, seed):
        offsets = self.step * np.arange(1, horizon + 1)[None, :, None] * np.ones((len(obs), 1, 2))
        return Forecast(mean=obs.obs[:, -1:] + offsets)


def test_class_object_and_name(data_dir):
    obj = Drift(step=0.1)
    obj.name = "drift-0.1"
    board = toolkit.compare("eth", [Drift, obj, "cv"], data_dir=data_dir, bootstrap=0)
    eth = board[board["dataset"] == "eth"].set_index("predictor")
    assert set(eth.index) == {"drift", "drift-0.1", "cv"}
    assert eth.loc["drift", "ade"] != eth.loc["drift-0.1", "ade"]
    assert not hasattr(obj, "fitted_")  # each job fitted its own copy
    assert np.isnan(eth.loc["cv", "nll"])


@pytest.mark.slow
def test_names_only_run_on_workers_and_store_is_reused(data_dir, tmp_path):
    out = tmp_path / "nb.csv"
    first = toolkit.compare(["eth"], ["cv"], data_dir=data_dir, bootstrap=0, out=out, n_jobs=1)
    again = toolkit.compare(["eth"], ["cv"], data_dir=data_dir, bootstrap=0, out=out, backend="inline")
    assert out.is_file()
    assert first.loc[0, "ade"] == again.loc[0, "ade"]


def test_refusals(data_dir):
    with pytest.raises(ConfigError, match="already registered"):
        toolkit.compare(["eth"], [type("CV", (Drift,), {"name": "cv"})], data_dir=data_dir)
    with pytest.raises(ConfigError, match="cannot run predictors defined in this process"):
        toolkit.compare(["eth"], [Drift()], data_dir=data_dir, backend="local")


def test_prediction_files_beside_names(data_dir, tmp_path):
    from toolkit.experiments.compare import CompareConfig
    from toolkit.experiments.prediction_jobs import export_config_windows

    windows = tmp_path / "windows.npz"
    export_config_windows(CompareConfig(datasets=["eth"], data_dir=data_dir), windows)
    with np.load(windows) as w:
        mean = np.repeat(w["obs"][:, -1:], 12, axis=1)
        np.savez(tmp_path / "still.npz", window_id=w["window_id"], mean=mean, fingerprint=w["fingerprint"])
    board = toolkit.compare(["eth"], [Drift], predictions={"still": tmp_path / "still.npz"}, data_dir=data_dir,
                            bootstrap=0)
    eth = board[board["dataset"] == "eth"].set_index("predictor")
    assert eth.loc["still", "ade"] == pytest.approx(eth.loc["drift", "ade"], rel=1e-12)  # Drift(step=0) stands still
