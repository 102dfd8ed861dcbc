"""Runs under damage: huge values in the data, damaged records, concurrent runs, stray processes, a lost cluster.

Each test attacks one run with cheap predictors on synthetic data and checks
that every other row equals that of a clean run, that the damage is reported
in one line, and that the leaderboard is written.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.process_checks import alive
from toolkit.data.synthetic import write_synthetic_data
from toolkit.errors import ConfigError
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.results.layout import RunDirectory
from toolkit.results.result import document_sha256
from toolkit.runs.runner import RunOptions

ROOT = Path(__file__).resolve().parents[1]
RUNNER_PLUGINS = str(ROOT / "tests" / "plugins" / "runner_plugins.py")
PROCESS_PLUGINS = str(ROOT / "tests" / "plugins" / "process_plugins.py")
VOLATILE = ["created_at", "fit_seconds", "predict_seconds"]
INLINE = RunOptions(backend="inline", progress=False)


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("synthetic"))


def _config(data_dir: Path, **kw) -> CompareConfig:
    base = dict(datasets=["eth", "zara1"], predictors=["cv", "kalman-cv"], data_dir=str(data_dir))
    base.update(kw)
    return CompareConfig(**base)


def _rows(csv: Path) -> pd.DataFrame:
    return pd.read_csv(csv).drop(columns=VOLATILE).set_index(["dataset", "predictor"]).sort_index()


def _same_rows(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a, b, check_dtype=False)


# ----------------------------------------------------------------- huge values
@pytest.mark.slow
def test_a_huge_coordinate_fails_its_jobs_with_a_reason_and_the_rest_is_written(synthetic_dir, tmp_path):
    damaged = tmp_path / "data"
    for p in synthetic_dir.rglob("*.txt"):
        (damaged / p.relative_to(synthetic_dir)).parent.mkdir(parents=True, exist_ok=True)
        (damaged / p.relative_to(synthetic_dir)).write_bytes(p.read_bytes())
    test_file = damaged / "val" / "biwi_eth_val.txt"
    lines = test_file.read_text().splitlines()
    f, ped, _, y = lines[40].split("\t")
    lines[40] = "\t".join([f, ped, "1e300", y])
    test_file.write_text("\n".join(lines) + "\n")

    clean = run_compare(_config(synthetic_dir), out=tmp_path / "clean.csv", run=INLINE)
    assert clean.summary.failed == 0
    for attempt in range(2):  # and again on a rerun: nothing bad was stored
        res = run_compare(_config(damaged), out=tmp_path / "damaged.csv", run=INLINE)
        df = _rows(tmp_path / "damaged.csv")
        bad = df.loc[("eth", "kalman-cv")]
        assert bad["status"] == "failed" and pd.isna(bad["ade"])
        assert bad["error"].startswith("predictor 'kalman-cv': metric 'ade' is not finite") and "\n" not in bad["error"]
        # constant velocity never reads that early observed step: its row is the clean one
        pd.testing.assert_series_equal(df.loc[("eth", "cv")], _rows(tmp_path / "clean.csv").loc[("eth", "cv")],
                                       check_dtype=False)
        assert (res.summary.computed, res.summary.skipped) == ((4, 0) if attempt == 0 else (1, 3))
    _same_rows(df.loc["zara1"], _rows(tmp_path / "clean.csv").loc["zara1"])


# ------------------------------------------------------------ damaged records
def _rewrite_npz(npz: Path, js: Path, change) -> None:
    """A self-consistent but wrong record: arrays changed, checksum updated to match."""
    with np.load(npz, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    npz.write_bytes(buf.getvalue())
    doc = json.loads(js.read_text())
    doc["arrays_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    doc["record_sha256"] = document_sha256(doc)  # vouched for again: the record's own checks must find it
    js.write_text(json.dumps(doc))


def _damage(how: str, js: Path, npz: Path) -> None:
    if how == "truncated_npz":
        npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    elif how == "flipped_byte_npz":
        data = bytearray(npz.read_bytes())
        data[len(data) // 2] ^= 0xFF
        npz.write_bytes(bytes(data))
    elif how == "empty_npz":
        npz.write_bytes(b"")
    elif how == "missing_npz":
        npz.unlink()
    elif how in ("json_empty_object", "json_null", "json_list", "json_garbage"):
        js.write_text({"json_empty_object": "{}", "json_null": "null", "json_list": "[1, 2]",
                       "json_garbage": "{not json"}[how])
    elif how == "edited_value":  # a number changed in the arrays, checksum left alone
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["w_ade"] = arrays["w_ade"] * 0.5
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        npz.write_bytes(buf.getvalue())
    elif how == "edited_spec":
        doc = json.loads(js.read_text())
        doc["spec"]["predictor"] = "cv"
        js.write_text(json.dumps(doc))
    elif how == "other_key":
        doc = json.loads(js.read_text())
        doc["key"] = doc["key"][:-1] + ("0" if doc["key"][-1] != "0" else "1")
        js.write_text(json.dumps(doc))
    elif how == "wrong_length":
        _rewrite_npz(npz, js, lambda a: a.update(w_ade=a["w_ade"][:-3]))
    elif how == "nan_values":
        _rewrite_npz(npz, js, lambda a: a.update(w_ade=np.full_like(a["w_ade"], np.nan)))
    else:  # pragma: no cover
        raise AssertionError(how)


DAMAGES = ["truncated_npz", "flipped_byte_npz", "empty_npz", "missing_npz", "json_empty_object", "json_null",
           "json_list", "json_garbage", "edited_value", "edited_spec", "other_key", "wrong_length", "nan_values"]


@pytest.fixture(scope="module")
def clean_run(synthetic_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "lb.csv"
    run_compare(_config(synthetic_dir, datasets=["eth"]), out=out, run=INLINE)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("how", DAMAGES)
def test_a_damaged_record_is_reported_moved_aside_and_recomputed(how, synthetic_dir, clean_run, tmp_path, caplog):
    out = tmp_path / "lb.csv"
    first = run_compare(_config(synthetic_dir, datasets=["eth"]), out=out, run=INLINE)
    victim = next(r.key for r in first.summary.records if r.spec["predictor"] == "kalman-cv")
    store = RunDirectory(out).store
    js, npz = store / f"{victim}.json", store / f"{victim}.npz"
    _damage(how, js, npz)
    with caplog.at_level(logging.WARNING, logger="toolkit.results.store"):
        again = run_compare(_config(synthetic_dir, datasets=["eth"]), out=out, run=INLINE)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "\n" not in warnings[0] and str(js) in warnings[0]
    assert "damaged" in warnings[0] and "moved aside" in warnings[0]
    assert (again.summary.computed, again.summary.skipped, again.summary.failed) == (1, 1, 0)
    assert len([p for p in (store / "damaged").iterdir() if p.name.startswith(victim)]) >= 1  # kept, not deleted
    _same_rows(_rows(out), _rows(clean_run))


# ------------------------------------------------------------- aggregation
def test_one_record_that_cannot_be_aggregated_fails_its_row_only():
    from toolkit.results.aggregate import AggregateOptions, aggregate_jobs
    from toolkit.results.result import JobResult, make_result

    rng = np.random.default_rng(0)
    peds = np.array([f"p{i % 5}" for i in range(20)])

    def job(predictor: str, ade: np.ndarray) -> JobResult:
        return make_result("eth", "within", predictor, n_windows=20, agents=peds,
                           values={"ade": ade, "fde": ade * 2}, fit_seconds=0.0, predict_seconds=0.0)

    good = rng.uniform(0.2, 0.5, 20)
    bad = good.copy()
    bad[3] = np.inf  # as a record from an older version might hold
    rows, values = aggregate_jobs([job("cv", good), job("kalman-cv", bad)], AggregateOptions(n_resamples=50))
    by = {r["predictor"]: r for r in rows if r["dataset"] == "eth"}
    assert by["cv"]["status"] == "ok" and by["cv"]["ade"] == pytest.approx(good.mean())
    assert by["kalman-cv"]["status"] == "failed" and by["kalman-cv"]["ade"] is None
    assert "cannot be aggregated" in by["kalman-cv"]["error"] and "\n" not in by["kalman-cv"]["error"]
    assert ("eth", "within", "kalman-cv", "{}") not in values


# ----------------------------------------------------------- concurrent runs
def _cli(*args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "TRAJ_QUIET": "1"}
    return subprocess.Popen([sys.executable, str(ROOT / "cli.py"), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.slow
def test_a_second_run_on_the_same_output_is_refused_and_never_touches_the_first(synthetic_dir, tmp_path):
    out = tmp_path / "lb.csv"
    common = ["compare", "--plugin", RUNNER_PLUGINS, "--datasets", "eth", "--data-dir", str(synthetic_dir),
              "--out", str(out), "--quiet"]
    first = _cli(*common, "--predictors", "cv,not-psd,sleeper", "--job-timeout", "5", "--jobs", "2")
    lock = RunDirectory(out).lock
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (lock.is_file() and lock.stat().st_size):
        time.sleep(0.1)
    time.sleep(1.0)
    second = _cli(*common, "--predictors", "cv")
    _, err = second.communicate(timeout=120)
    assert second.returncode != 0
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "in use by another run" in lines[0] and str(RunDirectory(out).run_dir) in lines[0]
    _, err = first.communicate(timeout=120)
    assert first.returncode == 1, err  # the sleeper timed out: its failure is reported, nothing else lost
    df = _rows(out)
    assert df.loc[("eth", "sleeper"), "status"] == "failed" and "timed out" in df.loc[("eth", "sleeper"), "error"]
    assert df.loc[("eth", "cv"), "status"] == "ok"
    assert df.loc[("eth", "not-psd"), "status"] == "failed" and "semi-definite" in df.loc[("eth", "not-psd"), "error"]
    kept = list(RunDirectory(out).run_dir.glob("failed/*/eth-within-not-psd-*.json"))
    assert len(kept) == 1  # the first run's own failure record, untouched by the second


# ------------------------------------------------------------------- sweep
def test_files_left_by_killed_runs_are_swept_at_start(synthetic_dir, tmp_path):
    out = tmp_path / "lb.csv"
    paths = RunDirectory(out)
    run_compare(_config(synthetic_dir, datasets=["eth"], predictors=["cv"]), out=out, run=INLINE)
    old = time.time() - 3600
    old_run = paths.run_dir / "failed" / "r"
    debris = [paths.store / ".k.json.x1.tmp", paths.store / ".k.npz.x2.tmp", old_run / ".jobs-1.json",
              old_run / ".k.progress.json", out.parent / f".{out.name}.x3.tmp",
              paths.steps.parent / f".{paths.steps.name}.x4.tmp"]
    keep = [out.parent / "notes.tmp", old_run / "k.json"]
    for p in debris + keep:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("x")
        os.utime(p, (old, old))
    res = run_compare(_config(synthetic_dir, datasets=["eth"], predictors=["cv"]), out=out, run=INLINE)
    assert res.summary.skipped == 1
    assert [p for p in debris if p.exists()] == []
    assert all(p.exists() for p in keep)


# ------------------------------------------------------------ worker processes
@pytest.mark.slow
def test_a_child_a_plugin_leaves_behind_is_killed_with_its_worker(synthetic_dir, tmp_path, monkeypatch):
    pid_file = tmp_path / "child.pid"
    monkeypatch.setenv("TRAJ_TEST_CHILD_PID_FILE", str(pid_file))
    res = run_compare(_config(synthetic_dir, datasets=["eth"], predictors=["forker"], plugins=[PROCESS_PLUGINS]),
                      out=tmp_path / "lb.csv", run=RunOptions(progress=False, n_jobs=1))
    assert res.summary.failed == 0
    pid = int(pid_file.read_text())
    deadline = time.monotonic() + 10
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(pid)


@pytest.mark.slow
def test_the_job_clock_starts_when_the_worker_is_ready(synthetic_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("TRAJ_TEST_IMPORT_DELAY", "3")  # the plug-in takes 3 s to import, in every worker
    res = run_compare(_config(synthetic_dir, datasets=["eth"], predictors=["slow-start-cv"], plugins=[PROCESS_PLUGINS]),
                      out=tmp_path / "lb.csv", run=RunOptions(progress=False, n_jobs=1, timeout=2.0))
    assert [(r.status, r.error) for r in res.summary.records] == [("ok", "")]


# ------------------------------------------------------------------- Dask
@pytest.mark.slow
def test_losing_the_dask_cluster_fails_the_unfinished_jobs_and_writes_the_rest(synthetic_dir, tmp_path):
    from dask.distributed import LocalCluster

    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)
    seen = []

    def close_after_first(rec) -> None:
        seen.append(rec)
        if len(seen) == 1:
            cluster.close()

    out = tmp_path / "lb.csv"
    try:
        res = run_compare(_config(synthetic_dir, datasets=["eth", "zara1", "zara2", "hotel"]), out=out,
                          run=RunOptions(backend="dask", scheduler=cluster.scheduler_address, progress=False,
                                         on_record=close_after_first))
    finally:
        cluster.close()
    lost = [r for r in res.summary.records if r.status != "ok"]
    assert lost and res.summary.failed == len(lost) < len(res.summary.records)
    assert all(r.error.startswith("the Dask cluster was lost") and "\n" not in r.error for r in lost)
    df = _rows(out)
    assert (df["status"] == "ok").sum() == len(res.summary.records) - len(lost)


@pytest.mark.parametrize("address", ["garbage", "tcp://127.0.0.1:notaport", "ftp://host:1"])
def test_a_malformed_scheduler_address_is_one_line(address, synthetic_dir, tmp_path):
    with pytest.raises(ConfigError) as err:
        run_compare(_config(synthetic_dir, datasets=["eth"]), out=tmp_path / "lb.csv",
                    run=RunOptions(backend="dask", scheduler=address, progress=False))
    assert "\n" not in str(err.value) and address in str(err.value)


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        out += [int(c) for c in task.read_text().split()]
    return out


@pytest.mark.slow
@pytest.mark.parametrize("who", ["parent", "everyone"])
def test_ctrl_c_stops_the_run_keeps_its_rows_and_leaves_no_worker(synthetic_dir, tmp_path, who):
    """SIGINT to the parent (a terminal's Ctrl-C: workers run in sessions of their own) or to every process
    (``pkill -INT``): the run stops within seconds with exit code 130, no worker is started again or left
    running, the finished jobs stay in the store, and the next run takes them from there."""
    import signal

    out = tmp_path / "lb.csv"
    args = ["compare", "--plugin", RUNNER_PLUGINS, "--datasets", "eth,hotel", "--data-dir", str(synthetic_dir),
            "--out", str(out), "--predictors", "cv,sleeper", "--jobs", "2"]
    # a terminal's default disposition of SIGINT, whatever this test inherited (a background job of a
    # non-interactive shell starts with SIGINT ignored, and Python then leaves it ignored)
    run = _cli(*args, start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    store = RunDirectory(out).store
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and len(list(store.glob("*-cv-*.json"))) < 2:
        time.sleep(0.2)
    assert len(list(store.glob("*-cv-*.json"))) == 2, "the cv jobs did not finish"
    workers = _children(run.pid)
    assert workers, "no worker process is running (the sleepers should be)"
    for pid in [run.pid] + (workers if who == "everyone" else []):
        os.kill(pid, signal.SIGINT)
    _, err = run.communicate(timeout=30)
    assert run.returncode == 130, err
    assert "interrupted: rows already written are kept" in err
    deadline = time.monotonic() + 10
    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in workers)
    assert len(list(store.glob("*-cv-*.json"))) == 2 and not list(store.glob("*-sleeper-*.json"))
    again = _cli(*[a if a != "cv,sleeper" else "cv" for a in args], "--quiet")
    _, err = again.communicate(timeout=120)
    assert again.returncode == 0, err
    assert (_rows(out)["status"] == "ok").all()
