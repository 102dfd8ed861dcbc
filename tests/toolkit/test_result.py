"""One job's result (toolkit.results.result): its declared facts, its layout, the store that keeps it, a run's paths."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, build_jobs
from toolkit.forecast import Forecast
from toolkit.metrics.steps import step_curves
from toolkit.metrics.table import METRICS
from toolkit.results import result as layout
from toolkit.results.aggregate import job_row
from toolkit.results.layout import ReportDirectory, RunDirectory
from toolkit.results.leaderboard import csv_text, leaderboard_columns, read_leaderboard
from toolkit.results.store import ResultStore
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.runner import RunOptions, run_jobs
from toolkit.scoring.evaluate import EvalResult, score_forecast
from toolkit.scoring.job import EXECUTOR, job_result
from toolkit.windows import Windows

N, OBS, HORIZON = 12, 4, 3


def windows() -> Windows:
    """``N`` test windows of three pedestrians: ``(N, OBS, 2)`` observed, ``(N, HORIZON, 2)`` future, 0.5 s a step."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(N, OBS, 2)).cumsum(axis=1)
    future = obs[:, -1:] + rng.normal(size=(N, HORIZON, 2)).cumsum(axis=1)
    return Windows(obs=obs, future=future, agent=np.repeat(np.array(["a", "b", "c"]), 4),
                   start_frame=np.arange(N, dtype=float), source=np.full(N, "f"), dt=0.5)


def evaluated(test: Windows) -> EvalResult:
    """An evaluation result of a Gaussian forecast of ``test``, with the forecast kept."""
    mean = test.future + 0.3
    forecast = Forecast(mean=mean, cov=np.broadcast_to(0.5 * np.eye(2), mean.shape[:2] + (2, 2)).copy())
    return EvalResult("eth", "within", "p", {"sigma": 0.5}, len(test), per_window=score_forecast(forecast, test.future),
                      per_step=step_curves(forecast, test.future), agents=test.agent, fit_seconds=1.5,
                      predict_seconds=0.25, fit_info={"epochs": 3}, probabilistic=True, forecast=forecast)


SPEC = JobSpec("eth", "within", "p", seed=2, overrides={"sigma": 0.5, "seed": 2}, tag={"sweep_value": 0.5})


def test_a_result_keeps_values_by_metric_key_and_reads_back_whole(tmp_path: Path) -> None:
    test = windows()
    result = evaluated(test)
    rec = job_result(SPEC, result, test, seconds=2.0)
    store = ResultStore(tmp_path / "store")
    store.put(rec)
    back = job = store.get(rec.key)
    assert (back.key, back.status, back.facts, back.metric_arrays) == (rec.key, rec.status, rec.facts,
                                                                       rec.metric_arrays)
    assert back.arrays.keys() == rec.arrays.keys()
    assert (job.dataset, job.protocol, job.predictor, job.seed, job.tags) == ("eth", "within", "p", 2,
                                                                              {"sweep_value": 0.5})
    assert job.n_windows == N and job.fact("fit_seconds") == 1.5 and job.fact("params") == {"sigma": 0.5}
    assert job.fact("fit_info") == {"epochs": 3} and job.fact("dt") == 0.5 and job.fact("probabilistic") is True
    np.testing.assert_array_equal(job.agents, test.agent)
    for spec in METRICS:
        np.testing.assert_array_equal(job.values[spec.key], result.per_window[spec.key])
        np.testing.assert_array_equal(layout.metric_values(back, spec.key), result.per_window[spec.key])
    for key, curve in result.per_step.items():
        np.testing.assert_array_equal(layout.step_curve(back, key), curve)
    # the calibration summaries of one coverage curve share one stored array
    assert layout.metric_values(back, "rmsce_2d") is layout.metric_values(back, "mace_2d")
    assert job.values["rmsce_2d"] is job.values["mace_2d"]
    curves = [name for name in back.arrays if back.metric_arrays.get("mace_2d") == name]
    assert len(curves) == 1
    # forecasts kept for figures, and the mean covariance per step
    kept = layout.showcase(back)
    assert kept.mean.shape == (len(kept.index), HORIZON, 2) and kept.cov is not None and kept.samples is None
    np.testing.assert_allclose(layout.mean_covariance(back), 0.5 * np.broadcast_to(np.eye(2), (HORIZON, 2, 2)))
    # the document holds the declared facts, readable with any JSON tool; the job's row is built from it
    doc = json.loads((tmp_path / "store" / f"{rec.key}.json").read_text())
    assert doc["spec"]["dataset"] == "eth" and "row" not in doc
    assert set(doc["facts"]) - {"timings"} == set(layout.stored_facts())
    assert job_row(job)["ade"] == pytest.approx(result.per_window["ade"].mean())


def test_a_record_is_found_whatever_device_or_model_cache_computed_it(tmp_path: Path) -> None:
    """The networks' device and the model cache are not part of a job's key: a stored record serves them all."""
    test = windows()
    on_gpu = JobSpec("eth", "within", "p", seed=2, overrides={"sigma": 0.5, "seed": 2, "device": "cuda",
                                                             "cache_dir": "/a"})
    store = ResultStore(tmp_path / "store")
    store.put(job_result(on_gpu, evaluated(test), test, seconds=1.0))
    default = JobSpec("eth", "within", "p", seed=2, overrides={"sigma": 0.5, "seed": 2})
    assert job_key(default) == job_key(on_gpu)
    back = store.get(job_key(default), default.to_dict())
    assert back is not None and not (tmp_path / "store" / "damaged").exists()
    other = JobSpec("eth", "within", "p", seed=2, overrides={"sigma": 0.7, "seed": 2})
    assert job_key(other) != job_key(default)


def test_a_failed_record_keeps_what_the_job_was_asked(tmp_path: Path) -> None:
    rec = layout.failed_record(SPEC, "worker process killed by SIGKILL", seconds=3.0)
    assert rec.status == "failed" and rec.n_windows is None and rec.fact("params") == {"sigma": 0.5}
    row = job_row(rec)
    assert row["status"] == "failed" and row["ade"] is None and row["error"] == "worker process killed by SIGKILL"
    again = layout.from_document(json.loads(layout.record_json(rec)))
    assert again == rec


def test_a_record_of_another_layout_is_not_read(tmp_path: Path, caplog) -> None:
    store = ResultStore(tmp_path)
    test = windows()
    rec = job_result(SPEC, evaluated(test), test, seconds=1.0)
    store.put(rec)
    path = tmp_path / f"{rec.key}.json"
    doc = json.loads(path.read_text())
    for field in ("layout", "facts", "metric_arrays"):
        doc.pop(field)
    path.write_text(json.dumps(doc))
    with caplog.at_level(logging.WARNING):
        assert store.get(rec.key) is None
    assert "record layout 1" in caplog.text and "recomputed" in caplog.text
    with pytest.raises(ValueError, match="layout"):
        layout.from_document(doc)


def test_a_store_written_in_the_old_layout_is_recomputed(tmp_path: Path) -> None:
    data = write_synthetic_data(tmp_path / "data", n_agents=12, n_steps=60, seed=3)
    specs = build_jobs(CompareConfig(datasets=["eth"], predictors=["cv"], data_dir=data))
    paths = RunDirectory(tmp_path / "lb.csv")
    options = RunOptions(backend="inline", progress=False)
    first = run_jobs(specs, paths, options, executor=EXECUTOR)
    assert first.computed == 1 and first.failed == 0
    # rewrite the record as the toolkit wrote it before records had a layout: dt in the row, no facts
    path = paths.store / f"{job_key(specs[0])}.json"
    doc = json.loads(path.read_text())
    old = {k: doc[k] for k in ("key", "spec", "status", "error", "seconds")} | {"row": {"ade": 0.1, "dt": 0.4}}
    path.write_text(json.dumps(old))
    again = run_jobs(specs, paths, options, executor=EXECUTOR)
    assert again.computed == 1 and again.skipped == 0
    assert json.loads(path.read_text())["layout"] == layout.RECORD_LAYOUT
    assert run_jobs(specs, paths, options, executor=EXECUTOR).skipped == 1


def test_every_declared_fact_reaches_the_leaderboard_columns_and_reads_back_typed(tmp_path: Path) -> None:
    """Facts are declared once (FACTS): the evaluation fills the stored ones, the CSV shows the rest, typed."""
    columns = leaderboard_columns()
    shown = [f.name for f in layout.FACTS if f.column]
    assert shown and all(name in columns for name in shown)
    assert [c for c in columns if c in shown] == shown  # in declared order
    assert all(f.name not in columns for f in layout.FACTS if not f.column)
    # a scored job carries every stored fact, and its row every shown one, with the type the CSV reads back
    test = windows()
    rec = job_result(SPEC, evaluated(test), test, seconds=1.0)
    assert set(rec.facts) - {"timings"} == set(layout.stored_facts())
    path = tmp_path / "lb.csv"
    path.write_text(csv_text([job_row(rec)], leaderboard_columns(["sweep_value"])))
    typed = read_leaderboard(path)[0]
    kinds = {"int": int, "float": float, "bool": bool, "text": str, "json": str}
    for f in layout.FACTS:
        if f.column and typed[f.name] is not None:
            assert isinstance(typed[f.name], kinds[f.kind]), f.name
    assert typed["n_windows"] == N and typed["fit_seconds"] == 1.5 and json.loads(typed["params"]) == {"sigma": 0.5}
    assert typed["status"] == "ok" and typed["probabilistic"] is True


def test_a_result_takes_declared_facts_only() -> None:
    with pytest.raises(ValueError, match="not declared"):
        layout.scored_result(SPEC, status="ok", error="", facts={"n_windows": 1, "gpu_name": "x"},
                             agents=np.array(["a"]), metric_arrays={}, metric_index={}, step_curves={},
                             extra_arrays={}, seconds=1.0)


def test_run_directory_knows_every_path(tmp_path: Path) -> None:
    paths = RunDirectory(tmp_path / "results" / "lb.csv")
    root = tmp_path / "results"
    assert paths.leaderboard == root / "lb.csv"
    assert paths.steps == root / "lb.steps.csv" and paths.baseline == root / "lb.baseline.csv"
    assert paths.figures == root / "lb.figures" and paths.run_dir == root / "lb.runs"
    assert (paths.store, paths.logs, paths.failed, paths.manifest) == (
        root / "lb.runs" / "store", root / "lb.runs" / "logs", root / "lb.runs" / "failed",
        root / "lb.runs" / "manifest.json")
    with pytest.raises(Exception, match="no job records"):
        paths.read_manifest()
    paths.write_manifest(["k1", "k2"])
    assert paths.read_manifest() == ["k1", "k2"]
    report = ReportDirectory(tmp_path / "rep")
    assert report.leaderboard("random").leaderboard == tmp_path / "rep" / "table1_random.csv"
    assert (report.figures, report.html, report.markdown) == (
        tmp_path / "rep" / "figures", tmp_path / "rep" / "report.html", tmp_path / "rep" / "report.md")
