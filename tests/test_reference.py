"""The reference bundle: exact numbers from pedestrian sums, a real bundle's round trip, and its refusals."""

from __future__ import annotations

import csv
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.errors import ConfigError, DataError
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.experiments.prediction_jobs import export_config_windows
from toolkit.experiments.reference import dataset_fingerprints, window_settings
from toolkit.results import bootstrap as bs
from toolkit.results.aggregate import AggregateOptions, kept_rows
from toolkit.results.reference import read_bundle, write_bundle
from toolkit.runs.jobs import data_fingerprint
from toolkit.runs.runner import RunOptions

R = 60  # resamples: enough for a 95 % interval, few enough to be fast


def _max_gap(mean: np.ndarray) -> np.ndarray:  # a statistic of a mean curve, like the calibration summaries
    return np.abs(mean - np.linspace(0.05, 0.95, mean.shape[-1])).max(axis=-1)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 40), st.integers(1, 300), st.integers(0, 2**31 - 1))
def test_sums_give_the_numbers_of_the_per_window_values_exactly(n_peds, n_windows, seed):
    """Means, intervals (of means and of a curve's statistic), paired differences and means over datasets."""
    rng = np.random.default_rng(seed)
    groups = rng.integers(0, n_peds, n_windows).astype(str)
    a, b = rng.gamma(2.0, size=n_windows), rng.normal(size=n_windows) * 3
    curve = rng.random((n_windows, 5))
    sa, sb, sc = (bs.pedestrian_sums(v, groups) for v in (a, b, curve))
    assert float(sa.mean) == float(a.mean()) and sa.n_windows == n_windows
    assert bs.bootstrap_interval(sa, None, R, seed=seed) == bs.bootstrap_interval(a, groups, R, seed=seed)
    assert bs.bootstrap_interval(sc, None, R, seed=3, statistic=_max_gap) == \
        bs.bootstrap_interval(curve, groups, R, seed=3, statistic=_max_gap)
    full = bs.paired_difference(a, b, groups, R, seed=seed)
    assert bs.paired_difference(sa, sb, None, R, seed=seed) == full
    assert bs.paired_difference(a, sb, groups, R, seed=seed) == full  # a new model against a kept one
    other = rng.integers(0, 7, 50).astype(str), rng.random(50)
    parts = [(a, groups), (other[1], other[0])]
    summed = [(sa, None), (bs.pedestrian_sums(other[1], other[0]), None)]
    assert bs.mean_over_parts_interval(summed, R, seed=seed) == bs.mean_over_parts_interval(parts, R, seed=seed)


# ------------------------------------------------------------------ a real bundle

PREDICTORS = ["cv", "kalman-cv"]
OPTIONS = AggregateOptions(n_resamples=100)


def cv_predictions(windows: Path, out: Path) -> Path:
    """A forecaster run elsewhere: constant velocity from the exported windows."""
    with np.load(windows) as w:
        obs = w["obs"]
        velocity = obs[:, -1] - obs[:, -2]
        mean = obs[:, -1:, :] + velocity[:, None, :] * np.arange(1, 13)[None, :, None]
        np.savez(out, window_id=w["window_id"], mean=mean, fingerprint=w["fingerprint"])
    return out


@pytest.fixture(scope="module")
def made(data_dir, tmp_path_factory):
    """A bundle of cv and kalman-cv under LOO on ETH, the run it came from, and a prediction file of cv."""
    tmp = tmp_path_factory.mktemp("reference")
    config = CompareConfig(datasets=["eth"], predictors=PREDICTORS, protocol="loo", data_dir=data_dir)
    run = run_compare(config, out=tmp / "full" / "lb.csv", aggregate=OPTIONS,
                      run=RunOptions(backend="inline", progress=False))
    kept = kept_rows(run.summary.records, OPTIONS)
    manifest = {"data_fingerprint": data_fingerprint(data_dir), "settings": window_settings(config),
                "protocols": {"loo": {"datasets": ["eth"], "windows": dataset_fingerprints(config)}},
                "recipe": {"name": "paper", "quick": False, "overrides": {}}, "seeds": [0],
                "bootstrap": {"n_resamples": OPTIONS.n_resamples, "level": OPTIONS.level, "seed": OPTIONS.seed},
                "command": "tests/test_reference.py"}
    bundle = write_bundle(tmp / "bundle.zip", kept, manifest)
    export_config_windows(config, tmp / "windows.npz")
    return {"tmp": tmp, "config": config, "run": run, "bundle": bundle,
            "file": cv_predictions(tmp / "windows.npz", tmp / "mine.npz")}


def _score(made, out: Path, **changes):
    config = CompareConfig(**{"datasets": ["eth"], "protocol": "loo", "data_dir": made["config"].data_dir,
                              "predictions": {"mine": str(made["file"])}, **changes})
    return run_compare(config, out=out, aggregate=OPTIONS, baseline="kalman-cv",
                       run=RunOptions(backend="inline", progress=False), reference=read_bundle(made["bundle"]))


def _rows(path: Path) -> dict[tuple[str, str], dict[str, str]]:
    return {(r["dataset"], r["predictor"]): r for r in csv.DictReader(path.open())}


NOT_METRICS = {"predictor", "params", "fit_seconds", "predict_seconds", "created_at", "source", "fit_info"}


@pytest.mark.slow
def test_bundle_round_trips_and_score_reference_places_a_new_row(made):
    bundle = read_bundle(made["bundle"])
    assert bundle.predictors == PREDICTORS and bundle.manifest["settings"]["obs_len"] == 8
    assert set(bundle.manifest["members"]) >= {"cells.json", "means.json", "sums/0.npy"}
    full = _rows(made["run"].paths.leaderboard)
    out = _score(made, made["tmp"] / "scored" / "lb.csv")
    assert out.summary.computed == 1 and len(out.summary.records) == 1  # only the prediction file was scored
    rows = _rows(out.paths.leaderboard)
    for key, row in full.items():  # every built-in row is the full run's, marked as the bundle's
        assert rows[key]["source"] == "reference" and row["source"] == "computed"
        assert {k: v for k, v in rows[key].items() if k != "source"} == {k: v for k, v in row.items()
                                                                          if k != "source"}
    for dataset in ("eth", "mean"):  # the file reproduces cv: the same numbers, intervals included
        ours, theirs = rows[(dataset, "mine")], full[(dataset, "cv")]
        assert rows[(dataset, "mine")]["source"] == "computed"
        assert {k: ours[k] for k in ours if k not in NOT_METRICS} == {k: theirs[k] for k in theirs
                                                                       if k not in NOT_METRICS}
    # paired differences against a bundle row: exactly those of a full run scoring the file beside both
    both = run_compare(CompareConfig(datasets=["eth"], protocol="loo", data_dir=made["config"].data_dir,
                                     predictors=PREDICTORS, predictions={"mine": str(made["file"])}),
                       out=made["tmp"] / "both" / "lb.csv", aggregate=OPTIONS, baseline="kalman-cv",
                       run=RunOptions(backend="inline", progress=False))
    mine = [r for r in out.baseline if r["predictor"] == "mine"]
    assert mine and mine == [r for r in both.baseline if r["predictor"] == "mine"]
    steps = [r for r in out.steps if r["predictor"] == "cv"]
    assert steps == [r for r in made["run"].steps if r["predictor"] == "cv"]


def _refused(made, tmp_path, match: str, **changes) -> None:
    out = tmp_path / "lb.csv"
    with pytest.raises((ConfigError, DataError), match=match) as info:
        _score(made, out, **changes)
    assert "\n" not in str(info.value)
    assert not out.exists() and not (tmp_path / "lb.runs" / "store").exists()  # nothing computed


@pytest.mark.slow
def test_refusals_say_what_differs_and_compute_nothing(made, tmp_path, data_dir):
    _refused(made, tmp_path, "--obs-len 6 \\(the bundle's: 8\\)", obs_len=6, predictions={},
             predictors=["cv"])  # another --obs-len
    other = tmp_path / "other.npz"  # a prediction file for other windows
    export_config_windows(CompareConfig(datasets=["eth"], protocol="loo", data_dir=data_dir, stride=2),
                          tmp_path / "w2.npz")
    made_other = {**made, "file": cv_predictions(tmp_path / "w2.npz", other)}
    _refused(made_other, tmp_path, "fingerprint")
    copy = tmp_path / "data"  # another copy of the data: one more file
    shutil.copytree(data_dir, copy)
    next(p for p in copy.glob("*/*") if p.is_file()).with_name("notes.txt").write_text("edited\n")
    _refused(made, tmp_path, "other data", data_dir=str(copy))
    _refused(made, tmp_path, "no rows of hotel", datasets=["hotel"], predictions={}, predictors=["cv"])


@pytest.mark.slow
def test_a_damaged_bundle_is_refused_in_one_line(made, tmp_path):
    good = made["bundle"].read_bytes()
    cases = {"truncated": good[: len(good) // 2]}
    with zipfile.ZipFile(made["bundle"]) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    for name, change in [("bad checksum", ("cells.json", b"[]")), ("wrong format", ("manifest.json", None))]:
        edited = dict(members)
        if change[1] is None:
            manifest = json.loads(edited["manifest.json"])
            edited["manifest.json"] = json.dumps({**manifest, "format": 99}).encode()
        else:
            edited[change[0]] = change[1]
        path = tmp_path / f"{name}.zip"
        with zipfile.ZipFile(path, "w") as zf:
            for n, data in edited.items():
                zf.writestr(n, data)
        cases[name] = path.read_bytes()
    for name, data in cases.items():
        path = tmp_path / "damaged.zip"
        path.write_bytes(data)
        with pytest.raises(DataError, match="reference bundle") as info:
            read_bundle(path)
        assert "\n" not in str(info.value), name
        assert ("format 99" in str(info.value)) == (name == "wrong format")


@pytest.mark.slow
def test_the_command_line_scores_against_the_bundle_and_refuses_a_damaged_one(made, tmp_path, data_dir):
    from typer.testing import CliRunner

    import cli

    runner = CliRunner()
    common = ["score", str(made["file"]), "--name", "mine", "--datasets", "eth", "--protocol", "loo",
              "--data-dir", str(data_dir), "--bootstrap", str(OPTIONS.n_resamples), "--backend", "inline", "--quiet"]
    out, html = tmp_path / "lb.csv", tmp_path / "lb.html"
    done = runner.invoke(cli.app, [*common, "--reference-bundle", str(made["bundle"]), "--baseline", "kalman-cv",
                                   "--out", str(out), "--html", str(html)])
    assert done.exit_code == 0, done.output
    rows = _rows(out)
    assert {k[1]: r["source"] for k, r in rows.items() if k[0] == "eth"} == {
        "cv": "reference", "kalman-cv": "reference", "mine": "computed"}
    assert html.is_file() and (tmp_path / "lb.baseline.csv").is_file()
    assert "the bundle lacks" in done.output and "cv-avoid" in done.output  # built-ins it does not hold
    damaged = tmp_path / "damaged.zip"
    damaged.write_bytes(made["bundle"].read_bytes()[:1000])
    done = runner.invoke(cli.app, [*common, "--reference-bundle", str(damaged), "--out", str(tmp_path / "x.csv")])
    assert done.exit_code != 0 and done.output.count("\n") == 1 and "damaged" in done.output
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.runs").exists()


@pytest.mark.slow
def test_cell_differences_name_what_changed(made):
    from dataclasses import replace

    from toolkit.results.bootstrap import PedestrianSums
    from toolkit.results.reference import cell_differences

    cell = next(c for c in read_bundle(made["bundle"]).cells if c.row.labels["predictor"] == "kalman-cv")
    assert cell_differences(cell, cell) == []
    ade = cell.values.values["ade"]
    sums = ade.sums.copy()
    sums[0] = np.nextafter(sums[0], np.inf)  # one pedestrian's sum, one ulp off
    values = {**cell.values.values, "ade": PedestrianSums(ade.labels, ade.sizes, sums, ade.mean)}
    metrics = {**cell.row.metrics, "fde": replace(cell.row.metrics["fde"], hi=cell.row.metrics["fde"].hi + 1e-9)}
    other = replace(cell, row=replace(cell.row, metrics=metrics), values=replace(cell.values, values=values))
    assert cell_differences(cell, other) == ["fde", "ade (sums)"]


def _scored_job(rng, dataset: str, predictor: str, agents: np.ndarray):
    from toolkit.forecast import Forecast
    from toolkit.metrics.steps import step_curves
    from toolkit.results.result import make_result
    from toolkit.scoring.evaluate import score_forecast

    n = len(agents)
    mean = rng.normal(size=(n, 3, 2))
    forecast = Forecast(mean=mean, cov=np.broadcast_to(np.eye(2) * rng.uniform(0.1, 1.0), (n, 3, 2, 2)).copy())
    truth = mean + rng.normal(size=(n, 3, 2)) * 0.6
    values = {k: v for k, v in score_forecast(forecast, truth).items() if v is not None}
    steps = {k: v for k, v in step_curves(forecast, truth).items() if v is not None}
    return make_result(dataset, "within", predictor, seed=0, agents=agents, values=values, step_curves=steps,
                       n_windows=n, fit_seconds=1.0, predict_seconds=0.5, params={}, fit_info={},
                       probabilistic=True, leaky=False, toolkit_version="t", created_at="2020")


@pytest.mark.slow
@settings(max_examples=6, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 8), st.integers(1, 25)), min_size=1, max_size=3), st.integers(0, 2**16))
def test_rows_means_and_differences_from_a_written_bundle_equal_a_full_aggregation(tmp_path_factory, shapes, seed):
    """Random pedestrians and window counts on 1-3 datasets: kept rows (written and read back) give the numbers."""
    from toolkit.results.aggregate import aggregate_jobs, baseline_rows

    rng = np.random.default_rng(seed)
    options = AggregateOptions(n_resamples=50, seed=seed % 7)
    jobs_a, jobs_b = [], []
    for i, (n_peds, n) in enumerate(shapes):
        agents = np.sort(rng.integers(0, n_peds, n)).astype(str)
        jobs_a.append(_scored_job(rng, f"d{i}", "a", agents))
        jobs_b.append(_scored_job(rng, f"d{i}", "b", agents))
    full_rows, full_values = aggregate_jobs([j for pair in zip(jobs_a, jobs_b) for j in pair], options)
    manifest = {"bootstrap": {"n_resamples": options.n_resamples, "level": options.level, "seed": options.seed}}
    path = write_bundle(tmp_path_factory.mktemp("bundle") / "b.zip", kept_rows(jobs_a, options), manifest)
    bundle = read_bundle(path)
    rows, values = aggregate_jobs(jobs_b, options, kept=bundle.cells, kept_means=bundle.means)
    by_key = {(r["dataset"], r["predictor"]): r for r in rows}
    for r in full_rows:
        ours = by_key[(r["dataset"], r["predictor"])]
        assert {k: v for k, v in ours.items() if k != "source"} == {k: v for k, v in r.items() if k != "source"}
        assert ours["source"] == ("reference" if r["predictor"] == "a" else "computed")
    for baseline in ("a", "b"):  # a new row against a kept one, and a kept one against the new
        assert baseline_rows(values, baseline, options=options) == baseline_rows(full_values, baseline,
                                                                                  options=options)
