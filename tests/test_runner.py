"""The job runner: store, resume after SIGKILL, parallel and Dask backends, seeds, fault isolation."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from toolkit.experiments.compare import (
    CompareConfig,
    build_jobs,
    run_compare,
)
from toolkit.results.aggregate import job_row
from toolkit.results.layout import RunDirectory
from toolkit.results.result import JobResult, document_sha256
from toolkit.results.store import ResultStore
from toolkit.runs.jobs import job_key
from toolkit.runs.runner import RunOptions, run_jobs
from toolkit.scoring.job import EXECUTOR

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = str(ROOT / "tests" / "plugins" / "runner_plugins.py")


def config(data_dir: str, predictors: list[str], **kw) -> CompareConfig:
    base = dict(datasets=["eth", "zara1"], predictors=predictors, data_dir=data_dir, plugins=[PLUGIN])
    base.update(kw)
    return CompareConfig(**base)


def _without_time(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=["created_at", "fit_seconds", "predict_seconds"]).reset_index(drop=True)


def test_store_roundtrip_and_atomic_marker(tmp_path: Path) -> None:
    import numpy as np

    store = ResultStore(tmp_path / "store")
    rec = JobResult("k1", {"dataset": "eth"}, "ok", "",
                    {"w_ade": np.arange(3.0), "agent": np.array(["a", "b", "c"])},
                    facts={"n_windows": 3}, metric_arrays={"ade": "w_ade"})
    assert not store.has("k1")
    store.put(rec)
    got = store.get("k1")
    assert got.facts == {"n_windows": 3} and list(got.arrays["agent"]) == ["a", "b", "c"]
    np.testing.assert_array_equal(got.values["ade"], np.arange(3.0))
    # an .npz without its .json (a write interrupted between the two) is no record
    (tmp_path / "store" / "k2.npz").write_bytes(b"partial")
    assert store.keys() == ["k1"]
    # a corrupt record is reported as absent, to be recomputed
    (tmp_path / "store" / "k1.json").write_text("{not json")
    assert store.get("k1") is None


def test_store_never_unpickles(tmp_path: Path) -> None:
    import hashlib
    import json

    import numpy as np

    store = ResultStore(tmp_path / "store")
    store.put(JobResult("k", {"dataset": "eth"}, "ok", "", {"w_ade": np.arange(3.0)}))
    # replace the arrays with a file that needs pickle to load (an object array), and vouch for it
    np.savez(tmp_path / "store" / "k.npz", w_ade=np.array([{"payload": 1}], dtype=object))
    doc = json.loads((tmp_path / "store" / "k.json").read_text())
    doc["arrays_sha256"] = hashlib.sha256((tmp_path / "store" / "k.npz").read_bytes()).hexdigest()
    doc["record_sha256"] = document_sha256(doc)
    (tmp_path / "store" / "k.json").write_text(json.dumps(doc))
    assert store.get("k") is None  # refused and reported as damaged, never unpickled


def test_job_keys_are_stable_and_configuration_sensitive(data_dir: str) -> None:
    a = build_jobs(config(data_dir, ["jitter-cv"]))
    b = build_jobs(config(data_dir, ["jitter-cv"]))
    assert [job_key(s) for s in a] == [job_key(s) for s in b]
    c = build_jobs(config(data_dir, ["jitter-cv"], overrides={"sigma": 0.5}))
    assert not set(job_key(s) for s in a) & set(job_key(s) for s in c)


@pytest.mark.slow
def test_rerun_skips_finished_jobs_and_fresh_recomputes(tmp_path: Path, data_dir: str) -> None:
    out = tmp_path / "lb.csv"
    first = run_compare(config(data_dir, ["jitter-cv", "cv"]), out=out, run=RunOptions(n_jobs=2, progress=False))
    assert first.summary.computed == 4 and first.summary.skipped == 0
    before = pd.read_csv(out)
    again = run_compare(config(data_dir, ["jitter-cv", "cv"]), out=out, run=RunOptions(n_jobs=2, progress=False))
    assert again.summary.computed == 0 and again.summary.skipped == 4
    pd.testing.assert_frame_equal(_without_time(pd.read_csv(out)), _without_time(before))
    fresh = run_compare(config(data_dir, ["jitter-cv"]), out=out, run=RunOptions(fresh=True, progress=False),
                        force=True)  # a leaderboard of fewer rows replaces the first only when asked
    assert fresh.summary.computed == 2


@pytest.mark.slow
def test_sigkill_then_rerun_gives_the_same_csv(tmp_path: Path, data_dir: str) -> None:
    args = [sys.executable, str(ROOT / "cli.py"), "compare", "--plugin", PLUGIN, "--datasets", "eth,zara1,zara2",
            "--predictors", "jitter-cv", "--seeds", "0,1", "--data-dir", str(data_dir), "--quiet", "--jobs", "1"]
    env = {**os.environ, "TRAJ_QUIET": "1"}
    reference = tmp_path / "ref" / "lb.csv"
    subprocess.run(args + ["--out", str(reference)], check=True, capture_output=True, env=env, timeout=600)
    out = tmp_path / "killed" / "lb.csv"
    store = RunDirectory(out).store
    proc = subprocess.Popen(args + ["--out", str(out)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and len(list(store.glob("*.json"))) < 2 and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(list(store.glob("*.json")))
    assert 0 < done_before < 6, "the kill should land mid-run"
    res = subprocess.run(args + ["--out", str(out)], capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"{6 - done_before} job(s) computed, {done_before} taken from the results store" in res.stdout
    pd.testing.assert_frame_equal(_without_time(pd.read_csv(out)), _without_time(pd.read_csv(reference)))


@pytest.mark.slow
def test_seeds_give_mean_and_std(tmp_path: Path, data_dir: str) -> None:
    out = tmp_path / "lb.csv"
    res = run_compare(config(data_dir, ["jitter-cv", "cv"], seeds=[0, 1, 2]), out=out, run=RunOptions(progress=False))
    df = pd.read_csv(out).set_index(["dataset", "predictor"])
    jit = df.loc[("eth", "jitter-cv")]
    assert jit["n_seeds"] == 3 and jit["seeds"] == "0,1,2"
    per_seed = [job_row(r)["ade"] for r in res.summary.records
                if r.spec["predictor"] == "jitter-cv" and r.spec["dataset"] == "eth"]
    assert len(per_seed) == 3 and len(set(per_seed)) == 3
    assert jit["ade"] == pytest.approx(sum(per_seed) / 3)
    assert jit["ade_seed_std"] == pytest.approx(pd.Series(per_seed).std(ddof=1))
    assert jit["ade_lo"] < jit["ade"] < jit["ade_hi"]
    # a deterministic predictor runs once and has no spread across seeds
    assert df.loc[("eth", "cv"), "n_seeds"] == 1 and pd.isna(df.loc[("eth", "cv"), "ade_seed_std"])


@pytest.mark.slow
def test_failures_are_isolated(tmp_path: Path, data_dir: str) -> None:
    out = tmp_path / "lb.csv"
    res = run_compare(config(data_dir, ["cv", "sleeper", "killed", "not-psd", "inf-maker"], datasets=["eth"]),
                      out=out, run=RunOptions(n_jobs=2, timeout=12, progress=False))
    df = pd.read_csv(out).set_index(["dataset", "predictor"])
    assert df.loc[("eth", "cv"), "status"] == "ok"
    assert "timed out after 12 s" in df.loc[("eth", "sleeper"), "error"]
    assert "SIGKILL" in df.loc[("eth", "killed"), "error"]
    assert "positive semi-definite" in df.loc[("eth", "not-psd"), "error"]
    assert "non-finite" in df.loc[("eth", "inf-maker"), "error"]
    assert res.summary.failed == 4
    # failed jobs are not stored as finished: a rerun retries them, and keeps cv
    again = run_jobs(build_jobs(config(data_dir, ["cv", "not-psd"], datasets=["eth"])), RunDirectory(out),
                     RunOptions(progress=False), executor=EXECUTOR)
    assert again.skipped == 1 and again.computed == 1


@pytest.mark.slow
def test_dask_backend_on_a_local_cluster(tmp_path: Path, data_dir: str) -> None:
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        out = tmp_path / "dask" / "lb.csv"
        res = run_compare(config(data_dir, ["jitter-cv", "cv"]), out=out,
                          run=RunOptions(backend="dask", scheduler=cluster.scheduler_address, progress=False))
    assert res.summary.computed == 4 and res.summary.failed == 0
    progress = res.summary.progress
    assert progress.counts() == {"total": 4, "done": 4, "stored": 0, "running": 0, "failed": 0, "queued": 0}
    # phases travel as cluster events; a job's data is read well before its record comes back
    assert any(e.event == "phase" and e.phase.name == "loading" for e in progress.history)
    local = tmp_path / "local" / "lb.csv"
    run_compare(config(data_dir, ["jitter-cv", "cv"]), out=local, run=RunOptions(progress=False))
    pd.testing.assert_frame_equal(_without_time(pd.read_csv(out)), _without_time(pd.read_csv(local)))
    # the client wrote the store: a local rerun finds every job
    assert run_jobs(build_jobs(config(data_dir, ["jitter-cv", "cv"])), RunDirectory(out),
                    RunOptions(progress=False), executor=EXECUTOR).skipped == 4


@pytest.mark.slow
def test_baseline_differences(tmp_path: Path, data_dir: str) -> None:
    out = tmp_path / "lb.csv"
    run_compare(config(data_dir, ["jitter-cv", "cv"]), out=out, baseline="cv", run=RunOptions(progress=False))
    diffs = pd.read_csv(RunDirectory(out).baseline)
    ade = diffs[(diffs["metric"] == "ade") & (diffs["dataset"] == "eth")].iloc[0]
    rows = pd.read_csv(out).set_index(["dataset", "predictor"])
    assert ade["difference"] == pytest.approx(rows.loc[("eth", "jitter-cv"), "ade"] - rows.loc[("eth", "cv"), "ade"])
    assert ade["lo"] <= ade["difference"] <= ade["hi"]
    assert ade["excludes_zero"] == (ade["lo"] > 0 or ade["hi"] < 0)
    steps = pd.read_csv(RunDirectory(out).steps)
    cv_eth = steps[(steps["predictor"] == "cv") & (steps["dataset"] == "eth")]
    assert list(cv_eth["step"]) == list(range(1, 13))
    assert cv_eth["ade"].mean() == pytest.approx(rows.loc[("eth", "cv"), "ade"])
    assert cv_eth["coverage_95"].isna().all()


@pytest.mark.slow
def test_timeout_counts_each_job_of_a_group_separately(tmp_path: Path, data_dir: str) -> None:
    # both predictors run in one worker process (one group); each takes ~3 s, together more than the timeout
    res = run_compare(config(data_dir, ["jitter-cv", "jitter-cv-2"], datasets=["eth"], overrides={"delay": 3.0}),
                      out=tmp_path / "lb.csv", run=RunOptions(timeout=5, progress=False))
    assert res.summary.failed == 0, [r.error for r in res.summary.records]


@pytest.mark.slow
def test_fresh_rerun_of_a_now_failing_job_reports_the_failure(tmp_path: Path, data_dir: str, monkeypatch) -> None:
    out = tmp_path / "lb.csv"
    assert run_compare(config(data_dir, ["flaky"], datasets=["eth"]), out=out,
                       run=RunOptions(progress=False)).summary.failed == 0
    monkeypatch.setenv("TRAJ_TEST_FLAKY", "1")
    res = run_compare(config(data_dir, ["flaky"], datasets=["eth"]), out=out,
                      run=RunOptions(fresh=True, progress=False))
    assert res.summary.failed == 1
    row = pd.read_csv(out).set_index("predictor").loc["flaky"]
    assert row["status"] == "failed" and "flaky failure on demand" in row["error"]
    assert row["n_windows"] == 99  # the failed row still says what it was run on


@pytest.mark.slow
def test_duplicate_seeds_and_names_run_once(tmp_path: Path, data_dir: str) -> None:
    res = run_compare(config(data_dir, ["jitter-cv", "jitter-cv"], datasets=["eth"], seeds=[0, 0, 1]),
                      out=tmp_path / "lb.csv", run=RunOptions(progress=False))
    assert res.summary.computed == 2
    row = pd.read_csv(tmp_path / "lb.csv").set_index(["dataset", "predictor"]).loc[("eth", "jitter-cv")]
    assert row["n_seeds"] == 2 and row["seeds"] == "0,1"


def test_sweep_of_a_parameter_nobody_takes_is_refused(data_dir: str, tmp_path: Path) -> None:
    from toolkit.errors import ConfigError
    from toolkit.experiments.sweep import run_sweep

    with pytest.raises(ConfigError, match="mc_sampels"):
        run_sweep(config(data_dir, ["jitter-cv", "cv"]), "mc_sampels", [1, 2], out=tmp_path / "s.csv",
                  run=RunOptions(progress=False))


def test_job_keys_ignore_cache_location_but_follow_plugin_contents(tmp_path: Path, data_dir: str) -> None:
    a = build_jobs(config(data_dir, ["jitter-cv"], overrides={"cache_dir": "/somewhere"}))
    b = build_jobs(config(data_dir, ["jitter-cv"], overrides={"cache_dir": "/elsewhere"}))
    assert [job_key(s) for s in a] == [job_key(s) for s in b]
    copy = tmp_path / "runner_plugins.py"
    copy.write_text(Path(PLUGIN).read_text() + "\n# edited\n")
    from toolkit.runs.jobs import JobSpec

    spec = a[0]
    edited = JobSpec.from_dict({**spec.to_dict(), "plugins": [str(copy)]})
    assert job_key(edited) != job_key(spec)
