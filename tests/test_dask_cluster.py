"""Scale-out: a leave-one-scene-out grid on a real Dask cluster of two worker processes equals the local run."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from dask.distributed import LocalCluster

from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.results.result import job_timings
from toolkit.runs.runner import RunOptions

pytestmark = pytest.mark.slow

#: Columns (and keys of fit_info) that are clocks: they differ between any two runs.
CLOCKS = ["created_at", "fit_seconds", "predict_seconds"]
FIT_INFO_CLOCKS = ("fit_seconds", "train_seconds")


def _without_clocks(info):
    """``fit_info`` without its clocks, at any depth (a mean row holds one per dataset)."""
    if isinstance(info, dict):
        return {k: _without_clocks(v) for k, v in info.items() if k not in FIT_INFO_CLOCKS}
    return info


def _board(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path).drop(columns=CLOCKS)
    df["fit_info"] = [json.dumps(_without_clocks(json.loads(x)), sort_keys=True) if isinstance(x, str) else x
                      for x in df["fit_info"]]
    return df


def test_a_loo_grid_on_two_dask_worker_processes_equals_the_local_run(tmp_path: Path, monkeypatch) -> None:
    data = write_synthetic_data(tmp_path / "data")
    # cv, a Kalman filter and a small network trained for one epoch, on two scenes held out in turn
    config = CompareConfig(datasets=["eth", "zara1"], predictors=["cv", "kalman-cv", "cnn"], protocol="loo",
                           data_dir=str(data), quick=True, overrides={"epochs": 1, "filters": [16, 8, 8]})
    # each run trains into a model cache of its own (the workers inherit the variable when they start)
    monkeypatch.setenv("TRAJ_CACHE_DIR", str(tmp_path / "dask-models"))
    with LocalCluster(n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        on_dask = run_compare(config, out=tmp_path / "dask" / "lb.csv",
                              run=RunOptions(backend="dask", scheduler=cluster.scheduler_address, progress=False))
        addresses = set(cluster.scheduler_info["workers"])
    assert on_dask.summary.failed == 0 and on_dask.summary.computed == 6
    # both worker processes ran jobs, and the records say which
    assert {job_timings(r)["worker"] for r in on_dask.summary.records} == addresses
    assert len({job_timings(r)["pid"] for r in on_dask.summary.records}) == 2
    assert {w.worker for w in on_dask.summary.worker_use()} == addresses
    monkeypatch.setenv("TRAJ_CACHE_DIR", str(tmp_path / "local-models"))
    local = run_compare(config, out=tmp_path / "local" / "lb.csv", run=RunOptions(n_jobs=2, progress=False))
    assert local.summary.failed == 0
    fits = [r.fact("fit_info") for r in local.summary.records if r.spec["predictor"] == "cnn"]
    assert all(f["cache"] == "trained" and f["epochs_run"] == 1 for f in fits)  # trained again, not reused
    dask_board, local_board = _board(on_dask.paths.leaderboard), _board(local.paths.leaderboard)
    assert len(dask_board) == 9  # 2 scenes x 3 predictors, and the means
    pd.testing.assert_frame_equal(dask_board, local_board)
