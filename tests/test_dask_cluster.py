"""Scale-out: a leave-one-scene-out grid on a real Dask cluster of two worker processes equals the local run."""

from __future__ import annotations

import json
import time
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


# ----------------------------------------------------------------- hostile jobs
DASK_PLUGINS = str(Path(__file__).resolve().parent / "plugins" / "dask_plugins.py")


def _cluster() -> LocalCluster:
    """Two worker processes of one thread each, under nannies (which restart a worker that dies)."""
    return LocalCluster(n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1", dashboard_address=":0")


def test_a_job_that_ends_its_worker_is_retried_once_elsewhere_and_fails_alone(tmp_path: Path) -> None:
    data = write_synthetic_data(tmp_path / "data")
    # cv shares its task with the hostile job: one group of classical predictors on one worker
    config = CompareConfig(datasets=["eth"], predictors=["exit-in-fit", "cv"], data_dir=str(data),
                           plugins=[DASK_PLUGINS])
    out = tmp_path / "lb.csv"
    with _cluster() as cluster:
        first = set(cluster.scheduler_info["workers"])
        res = run_compare(config, out=out, run=RunOptions(backend="dask", scheduler=cluster.scheduler_address,
                                                          progress=False))
    by_name = {r.spec["predictor"]: r for r in res.summary.records}
    assert by_name["cv"].status == "ok", by_name["cv"].error
    bad = by_name["exit-in-fit"]
    assert bad.status == "failed" and bad.error.startswith("the Dask worker running it died, on tcp://")
    # retried once, on the other worker (not on its own nanny's replacement)
    died_on = [w for w in bad.error.split() if w.startswith("tcp://")]
    assert len(died_on) == 2 and {w.rstrip(",") for w in died_on} == first
    rows = pd.read_csv(out).set_index(["dataset", "predictor"])
    assert rows.loc[("eth", "cv"), "status"] == "ok" and rows.loc[("eth", "exit-in-fit"), "error"] == bad.error


def test_a_timeout_fails_only_the_slow_job_and_restarts_its_worker_for_the_next_run(tmp_path: Path,
                                                                                  monkeypatch) -> None:
    data = write_synthetic_data(tmp_path / "data")
    monkeypatch.setenv("TRAJ_TEST_FIT_SLEEP", "300")  # the workers inherit it
    hostile = CompareConfig(datasets=["eth"], predictors=["sleep-in-fit", "cv"], data_dir=str(data),
                            plugins=[DASK_PLUGINS])
    with _cluster() as cluster:
        run = RunOptions(backend="dask", scheduler=cluster.scheduler_address, progress=False, timeout=8)
        res = run_compare(hostile, out=tmp_path / "hostile.csv", run=run)
        by_name = {r.spec["predictor"]: r for r in res.summary.records}
        assert by_name["cv"].status == "ok", by_name["cv"].error
        slow = by_name["sleep-in-fit"]
        assert slow.status == "failed" and slow.error.startswith("timed out after 8 s on the Dask cluster; its worker")
        assert slow.error.endswith("was restarted")
        # the next run on the same cluster finds both workers free: a cancelled task sleeps on no thread
        t0 = time.monotonic()
        again = run_compare(CompareConfig(datasets=["eth", "zara1"], predictors=["cv"], data_dir=str(data)),
                            out=tmp_path / "next.csv", run=run)
        assert [r.status for r in again.summary.records] == ["ok", "ok"], [r.error for r in again.summary.records]
        assert time.monotonic() - t0 < 15


def test_a_timed_out_job_on_a_worker_without_nanny_closes_that_worker_and_the_rest_runs_elsewhere(
        tmp_path: Path, monkeypatch) -> None:
    data = write_synthetic_data(tmp_path / "data")
    monkeypatch.setenv("TRAJ_TEST_FIT_SLEEP", "8")  # in this process: its thread outlives the timeout, not the test
    config = CompareConfig(datasets=["eth"], predictors=["sleep-in-fit", "cv"], data_dir=str(data),
                           plugins=[DASK_PLUGINS])
    with LocalCluster(n_workers=2, processes=False, threads_per_worker=1, dashboard_address=":0") as cluster:
        res = run_compare(config, out=tmp_path / "lb.csv",
                          run=RunOptions(backend="dask", scheduler=cluster.scheduler_address, progress=False,
                                         timeout=2))
        left = set(cluster.scheduler_info["workers"])
    by_name = {r.spec["predictor"]: r for r in res.summary.records}
    assert by_name["cv"].status == "ok", by_name["cv"].error
    slow = by_name["sleep-in-fit"]
    assert slow.status == "failed" and slow.error.endswith("has no nanny to restart it and was closed")
    closed = slow.error.split("its worker ")[1].split()[0]
    assert closed not in left and len(left) == 1
