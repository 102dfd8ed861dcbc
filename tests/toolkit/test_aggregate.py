"""Aggregation of job results into leaderboard rows (toolkit.results.aggregate), on hand-made jobs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit.forecast import Forecast
from toolkit.metrics.calibration import NOMINAL_LEVELS
from toolkit.metrics.steps import step_curves
from toolkit.metrics.table import METRICS, metric_spec
from toolkit.results.aggregate import (
    AggregateOptions,
    aggregate_jobs,
    baseline_columns,
    baseline_rows,
    job_row,
    step_table,
    step_table_columns,
)
from toolkit.results.bootstrap import bootstrap_interval
from toolkit.results.leaderboard import leaderboard_columns
from toolkit.results.result import JobResult, make_result
from toolkit.scoring.evaluate import score_forecast

PEDESTRIANS = np.repeat(np.arange(20).astype(str), 3)  # 20 pedestrians, 3 windows each


def forecasts(n: int = 60, seed: int = 0) -> tuple[Forecast, np.ndarray]:
    """A Gaussian forecast ``(n, 3, 2)`` with covariance ``(n, 3, 2, 2)`` and truth ``(n, 3, 2)`` near it."""
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=(n, 3, 2))
    cov = np.broadcast_to(np.eye(2) * 0.3, (n, 3, 2, 2)).copy()
    truth = mean + rng.normal(size=(n, 3, 2)) * 0.6
    return Forecast(mean=mean, cov=cov), truth


def scored(forecast: Forecast, truth: np.ndarray, *, agents: np.ndarray = PEDESTRIANS, dataset: str = "eth",
           predictor: str = "p", seed: int = 0, **facts) -> JobResult:
    """A scored job of ``forecast`` against ``truth``: every metric and step curve that applies."""
    values = {k: v for k, v in score_forecast(forecast, truth).items() if v is not None}
    steps = {k: v for k, v in step_curves(forecast, truth).items() if v is not None}
    base = dict(n_windows=len(truth), fit_seconds=1.0, predict_seconds=0.5, params={"a": 1}, fit_info={"b": 2},
                probabilistic=forecast.is_probabilistic, leaky=False, toolkit_version="t", created_at="2020")
    base.update(facts)
    tags = base.pop("tags", None)
    return make_result(dataset, "within", predictor, seed=seed, tags=tags, agents=agents, values=values,
                       step_curves=steps, **base)


def ade_job(values: np.ndarray, agents: np.ndarray, *, seed: int = 0, dataset: str = "eth",
            predictor: str = "p", **kw) -> JobResult:
    """A job with one metric, ADE, of the given per-window values ``(n,)``."""
    return make_result(dataset, "within", predictor, seed=seed, n_windows=len(values), fit_seconds=1.0,
                       predict_seconds=1.0, agents=agents, values={"ade": np.asarray(values, float)},
                       created_at="2020", **kw)


def rows_by(rows: list[dict]) -> dict[tuple[str, str], dict]:
    return {(r["dataset"], r["predictor"]): r for r in rows}


def test_rows_have_every_leaderboard_column() -> None:
    rows, _ = aggregate_jobs([scored(*forecasts())], AggregateOptions(n_resamples=50))
    for row in rows:
        assert set(leaderboard_columns()) <= set(row)


def test_mean_and_std_over_seeds() -> None:
    rng = np.random.default_rng(1)
    jobs = [ade_job(rng.uniform(size=60), PEDESTRIANS, seed=s) for s in (0, 1, 2)]
    row = rows_by(aggregate_jobs(jobs, AggregateOptions(n_resamples=0))[0])[("eth", "p")]
    per_seed = [j.values["ade"].mean() for j in jobs]
    assert row["ade"] == pytest.approx(np.mean(per_seed))
    assert row["ade_seed_std"] == pytest.approx(np.std(per_seed, ddof=1))
    assert row["n_seeds"] == 3 and row["seeds"] == "0,1,2" and row["status"] == "ok"
    assert row["fde"] is None  # a metric no seed has stays empty
    one = rows_by(aggregate_jobs(jobs[:1], AggregateOptions(n_resamples=0))[0])[("eth", "p")]
    assert one["ade_seed_std"] is None and one["n_seeds"] == 1


def test_aligned_seeds_are_averaged_window_by_window() -> None:
    rng = np.random.default_rng(2)
    jobs = [ade_job(rng.uniform(size=60), PEDESTRIANS, seed=s) for s in (0, 1)]
    options = AggregateOptions(n_resamples=200, seed=3)
    rows, values = aggregate_jobs(jobs, options)
    averaged = (jobs[0].values["ade"] + jobs[1].values["ade"]) / 2
    np.testing.assert_allclose(values[("eth", "within", "p", "{}")].values["ade"], averaged)
    assert (rows[0]["ade_lo"], rows[0]["ade_hi"]) == pytest.approx(
        bootstrap_interval(averaged, PEDESTRIANS, 200, 0.95, 3))


def test_seeds_with_different_windows_are_pooled() -> None:
    # as under ``random``: each seed tests other windows (here: other pedestrians and counts)
    rng = np.random.default_rng(4)
    peds_a, peds_b = PEDESTRIANS, np.repeat(np.arange(100, 110).astype(str), 4)
    a, b = ade_job(rng.uniform(size=60), peds_a, seed=0), ade_job(rng.uniform(1, 2, size=40), peds_b, seed=1)
    options = AggregateOptions(n_resamples=200, seed=5)
    rows, values = aggregate_jobs([a, b], options)
    gv = values[("eth", "within", "p", "{}")]
    np.testing.assert_array_equal(gv.agents, np.concatenate([peds_a, peds_b]))
    pooled = np.concatenate([a.values["ade"], b.values["ade"]])
    np.testing.assert_array_equal(gv.values["ade"], pooled)
    row = rows[0]
    # the value is the mean over seeds of each seed's mean, the interval that of the pooled windows
    assert row["ade"] == pytest.approx((a.values["ade"].mean() + b.values["ade"].mean()) / 2)
    assert row["ade"] != pytest.approx(pooled.mean())
    assert (row["ade_lo"], row["ade_hi"]) == pytest.approx(bootstrap_interval(pooled, gv.agents, 200, 0.95, 5))
    assert row["n_windows"] == 60  # the first seed's test windows


def test_curve_metrics_summarise_the_seed_averaged_curve() -> None:
    f, truth = forecasts(seed=6)
    wide = Forecast(mean=f.mean, cov=f.cov * 4.0)  # a second seed, far less confident
    jobs = [scored(f, truth, seed=0), scored(wide, truth, seed=1)]
    rows, values = aggregate_jobs(jobs, AggregateOptions(n_resamples=0))
    spec = metric_spec("mace_2d")
    mean_curve = (jobs[0].values["mace_2d"] + jobs[1].values["mace_2d"]) / 2
    per_seed = [spec.aggregate(j.values["mace_2d"]) for j in jobs]
    row = rows[0]
    assert row["mace_2d"] == pytest.approx(spec.aggregate(mean_curve))
    assert row["mace_2d"] != pytest.approx(np.mean(per_seed))  # not the mean of the seeds' summaries
    assert row["mace_2d_seed_std"] == pytest.approx(np.std(per_seed, ddof=1))
    # the curve of every calibration summary of one coverage curve, averaged over seeds
    curve = values[("eth", "within", "p", "{}")].values["mace_2d"]
    assert curve.shape == (60, len(NOMINAL_LEVELS))
    np.testing.assert_allclose(curve, mean_curve)
    # a mean metric is still the mean over seeds of the seeds' means
    assert row["ade"] == pytest.approx(np.mean([j.values["ade"].mean() for j in jobs]))


def test_bootstrap_intervals_bracket_every_metric() -> None:
    f, truth = forecasts()
    rows, _ = aggregate_jobs([scored(f, truth)], AggregateOptions(n_resamples=200))
    row = rows_by(rows)[("eth", "p")]
    per_window = score_forecast(f, truth)
    for spec in METRICS:
        value = spec.aggregate(per_window[spec.key])
        assert row[spec.key] == pytest.approx(value), spec.key
        assert row[f"{spec.key}_lo"] <= value + 1e-9 and value - 1e-9 <= row[f"{spec.key}_hi"], spec.key
    # a deterministic forecast: probabilistic metrics have neither values nor intervals
    det = rows_by(aggregate_jobs([scored(Forecast(mean=f.mean), truth)], AggregateOptions(n_resamples=50))[0])
    det_row = det[("eth", "p")]
    assert det_row["ade_lo"] is not None
    for key in ("coverage_95", "mace_2d", "nll"):
        assert det_row[key] is None and det_row[f"{key}_lo"] is None and det_row[f"{key}_hi"] is None
    # no resamples: values without intervals
    plain = aggregate_jobs([scored(f, truth)], AggregateOptions(n_resamples=0))[0][0]
    assert plain["ade"] == row["ade"] and plain["ade_lo"] is None and plain["mace_2d_hi"] is None


def test_a_failed_job_gives_a_failed_row_with_empty_metrics() -> None:
    knew = make_result("eth", "within", "broken", status="failed", error="predictor 'broken' raised in fit: boom",
                     n_windows=99, params={"sigma": 1.0}, fit_info={}, probabilistic=True, leaky=False,
                     toolkit_version="t", created_at="2020")
    rows, values = aggregate_jobs([knew, ade_job(np.ones(60), PEDESTRIANS, predictor="cv")])
    row = rows_by(rows)[("eth", "broken")]
    assert row["status"] == "failed" and "boom" in row["error"]
    assert row["n_windows"] == 99 and json.loads(row["params"]) == {"sigma": 1.0}  # what it ran on
    assert all(row[m.key] is None and row[f"{m.key}_lo"] is None and row[f"{m.key}_seed_std"] is None
               for m in METRICS)
    assert row["n_seeds"] == 0 and row["seeds"] == ""
    assert ("eth", "within", "broken", "{}") not in values
    assert ("mean", "broken") not in rows_by(rows) and ("mean", "cv") in rows_by(rows)
    # a job that failed before it knew anything: empty cells, never zeros
    blind = make_result("eth", "within", "broken", status="failed", error="worker process killed by SIGKILL")
    row = rows_by(aggregate_jobs([blind])[0])[("eth", "broken")]
    assert row["n_windows"] is None and row["fit_seconds"] is None and row["fit_info"] is None
    # one seed failed, one succeeded: the row shows the one that ran, and says the other failed
    ok, failed = ade_job(np.ones(60), PEDESTRIANS, seed=0), make_result("eth", "within", "p", seed=1, status="failed",
                                                                     error="timed out")
    row = rows_by(aggregate_jobs([ok, failed])[0])[("eth", "p")]
    assert row["status"] == "failed" and row["error"] == "timed out"
    assert row["ade"] == 1.0 and row["n_seeds"] == 1 and row["seeds"] == "0"


def test_mean_rows_only_for_predictors_that_succeeded_on_every_dataset() -> None:
    rng = np.random.default_rng(7)
    jobs = []
    for d in ("eth", "zara1"):
        jobs.append(ade_job(rng.uniform(size=60), PEDESTRIANS, dataset=d, predictor="good", fit_info={"d": d}))
        jobs.append(ade_job(rng.uniform(size=60), PEDESTRIANS, dataset=d, predictor="flaky") if d == "eth"
                    else make_result(d, "within", "flaky", status="failed", error="boom"))
    jobs.append(ade_job(rng.uniform(size=60), PEDESTRIANS, dataset="eth", predictor="eth-only"))
    rows = rows_by(aggregate_jobs(jobs, AggregateOptions(n_resamples=100))[0])
    assert ("mean", "flaky") not in rows and ("mean", "eth-only") not in rows
    mean = rows[("mean", "good")]
    assert mean["ade"] == pytest.approx((rows[("eth", "good")]["ade"] + rows[("zara1", "good")]["ade"]) / 2)
    assert mean["n_windows"] == 120 and mean["fit_seconds"] == 2.0
    assert mean["ade_lo"] < mean["ade"] < mean["ade_hi"]
    assert json.loads(mean["fit_info"]) == {"eth": {"d": "eth"}, "zara1": {"d": "zara1"}}


def test_each_protocol_of_a_grid_has_its_mean_rows_over_its_own_datasets() -> None:
    """One grid of ``loo`` on three scenes and ``within`` on two: a mean row for each, over its own datasets."""
    rng = np.random.default_rng(9)
    jobs = [make_result(d, protocol, "p", n_windows=60, fit_seconds=1.0, predict_seconds=1.0, agents=PEDESTRIANS,
                        values={"ade": rng.uniform(size=60)}, created_at="2020")
            for protocol, scenes in (("loo", ("eth", "hotel", "zara1")), ("within", ("eth", "zara1")))
            for d in scenes]
    rows = {(r["protocol"], r["dataset"]): r for r in aggregate_jobs(jobs, AggregateOptions(n_resamples=0))[0]}
    for protocol, scenes in (("loo", ("eth", "hotel", "zara1")), ("within", ("eth", "zara1"))):
        mean = rows[(protocol, "mean")]
        assert mean["ade"] == pytest.approx(np.mean([rows[(protocol, d)]["ade"] for d in scenes]))
        assert mean["n_windows"] == 60 * len(scenes)


def test_mean_row_seed_spread_is_that_of_the_per_seed_means_over_datasets() -> None:
    rng = np.random.default_rng(8)
    jobs = [ade_job(rng.uniform(size=60), PEDESTRIANS, dataset=d, seed=s) for d in ("eth", "zara1") for s in (0, 1)]
    rows = rows_by(aggregate_jobs(jobs, AggregateOptions(n_resamples=0))[0])
    per_seed = [np.mean([j.values["ade"].mean() for j in jobs if j.seed == s]) for s in (0, 1)]
    assert rows[("mean", "p")]["ade_seed_std"] == pytest.approx(np.std(per_seed, ddof=1))


def test_job_row_is_the_row_of_one_job_without_intervals() -> None:
    f, truth = forecasts()
    job = scored(f, truth, seed=4)
    row = job_row(job)
    group = aggregate_jobs([job], AggregateOptions(n_resamples=0))[0][0]
    assert row == group
    assert row["seeds"] == "4" and row["ade"] == pytest.approx(job.values["ade"].mean())


def test_step_table_follows_the_seed_averaged_curves() -> None:
    f, truth = forecasts()
    job = scored(f, truth, dt=0.5, tags={"sweep_param": "x", "sweep_value": 1})
    _, values = aggregate_jobs([job], AggregateOptions(n_resamples=0))
    steps = step_table(values, AggregateOptions(n_resamples=50))
    assert [s["step"] for s in steps] == [1, 2, 3] and [s["time_s"] for s in steps] == [0.5, 1.0, 1.5]
    assert steps[0]["ade"] == pytest.approx(job.step_curves["ade"][:, 0].mean())
    assert steps[0]["sweep_value"] == 1 and set(step_table_columns(["sweep_param", "sweep_value"])) <= set(steps[0])


def _baseline_pair(other: Forecast, base: Forecast, truth: np.ndarray, options: AggregateOptions) -> dict:
    jobs = [scored(base, truth, predictor="base"), scored(other, truth, predictor="other")]
    _, values = aggregate_jobs(jobs, options)
    rows = baseline_rows(values, "base", list(m.key for m in METRICS), options)
    for r in rows:
        assert set(r) == set(baseline_columns())
    return {r["metric"]: r for r in rows}


def test_baseline_rows_pair_the_windows() -> None:
    f, truth = forecasts()
    options = AggregateOptions(n_resamples=200)
    worse = _baseline_pair(Forecast(mean=f.mean + 1.0, cov=f.cov), f, truth, options)
    assert worse["ade"]["difference"] > 0 and worse["ade"]["excludes_zero"]
    assert worse["nll"]["difference"] > 0 and worse["nll"]["excludes_zero"]
    spec = metric_spec("mace_2d")
    assert worse["mace_2d"]["difference"] == pytest.approx(worse["mace_2d"]["value"]
                                                           - worse["mace_2d"]["baseline_value"])
    assert worse["mace_2d"]["value"] == pytest.approx(spec.aggregate(score_forecast(
        Forecast(mean=f.mean + 1.0, cov=f.cov), truth)["mace_2d"]))
    for r in worse.values():
        assert r["lo"] <= r["difference"] + 1e-9 and r["difference"] - 1e-9 <= r["hi"], r["metric"]
        assert r["excludes_zero"] == (r["lo"] > 0 or r["hi"] < 0)
    # a deterministic predictor against a probabilistic baseline: only the metrics both have
    det = _baseline_pair(Forecast(mean=f.mean), f, truth, options)
    assert "ade" in det and "coverage_95" not in det and "mace_2d" not in det
    # no resamples: the difference without an interval
    plain = _baseline_pair(Forecast(mean=f.mean + 1.0, cov=f.cov), f, truth, AggregateOptions(n_resamples=0))
    assert plain["ade"]["lo"] is None and plain["ade"]["excludes_zero"] is None
    assert plain["ade"]["difference"] == pytest.approx(plain["ade"]["value"] - plain["ade"]["baseline_value"])


def test_baseline_rows_say_which_side_is_better() -> None:
    f, truth = forecasts()  # the truth is off the mean by N(0, 0.6^2) per coordinate
    options = AggregateOptions(n_resamples=0)
    # lower is better (ADE): a mean nearer the truth is better
    nearer = Forecast(mean=truth + 0.1 * (f.mean - truth), cov=f.cov)
    assert _baseline_pair(nearer, f, truth, options)["ade"]["better"] is True
    assert _baseline_pair(f, nearer, truth, options)["ade"]["better"] is False
    eye = np.broadcast_to(np.eye(2), f.cov.shape)
    narrow = Forecast(mean=f.mean, cov=0.09 * eye)     # over-confident: 95 % ellipses hold about half the truths
    calibrated = Forecast(mean=f.mean, cov=0.36 * eye)  # the truth's own spread
    wide = Forecast(mean=f.mean, cov=36.0 * eye)        # under-confident: nearly every truth inside
    # higher is better (CS_x): more truths within 2 sigma
    cs = _baseline_pair(calibrated, narrow, truth, options)["cs_x"]
    assert cs["difference"] > 0 and cs["better"] is True
    # a target (coverage_95, 95 %): nearer the target is better, on either side of it
    up = _baseline_pair(calibrated, narrow, truth, options)["coverage_95"]
    assert up["difference"] > 0 and up["better"] is True
    past = _baseline_pair(wide, calibrated, truth, options)["coverage_95"]
    assert past["value"] > 99 and past["difference"] > 0 and past["better"] is False
    # a calibration summary (target 0): nearer zero is better, whatever the sign of the difference
    sce = _baseline_pair(calibrated, narrow, truth, options)["signed_2d"]
    assert sce["baseline_value"] < 0 and sce["difference"] > 0 and sce["better"] is True
    sce = _baseline_pair(wide, calibrated, truth, options)["signed_2d"]
    assert sce["value"] > 0 and sce["difference"] > 0 and sce["better"] is False
    mace = _baseline_pair(narrow, calibrated, truth, options)["mace_2d"]
    assert mace["difference"] > 0 and mace["better"] is False


@pytest.mark.parametrize("values", [
    np.array([1.5, -0.0, np.nan, np.inf, -np.inf, 1e-320, -2.0]),
    np.array([-0.0, 3.25], dtype=np.float32),
    np.array([3, -1, 0]), np.array([True, False, True]), np.arange(4, dtype=np.uint8), np.zeros(0)])
def test_the_seed_mean_of_one_job_is_np_mean_bit_for_bit(values):
    """One seed: the array plus zero, in mean's type (-0.0 becomes 0.0 as mean's sum makes it), a new array."""
    from toolkit.results.aggregate import _seed_mean

    want = np.mean([values], axis=0)
    got = _seed_mean([values])
    assert got.dtype == want.dtype and got.shape == want.shape and got.tobytes() == want.tobytes()
    assert not np.shares_memory(got, values)
    several = [values, values[::-1].copy()]
    np.testing.assert_array_equal(_seed_mean(several), np.mean(several, axis=0))


def test_groups_summarised_as_they_complete_give_the_rows_of_the_end_and_are_not_summarised_again(monkeypatch):
    from toolkit.results import aggregate

    rng = np.random.default_rng(4)
    jobs = [ade_job(rng.uniform(size=60), PEDESTRIANS, seed=s, dataset=d, predictor=p)
            for d in ("eth", "zara1") for p in ("a", "b") for s in (0, 1)]
    jobs.append(ade_job(rng.uniform(size=60), PEDESTRIANS, dataset="hotel", predictor="a").failed("boom"))
    options = AggregateOptions(n_resamples=200, seed=3)
    expected = aggregate_jobs(jobs, options)[0]
    groups = [[j.key for j in jobs if (j.dataset, j.predictor) == (d, p)]
              for d, p in dict.fromkeys((j.dataset, j.predictor) for j in jobs)]
    early = aggregate.GroupsAsTheyComplete(groups, options)
    for j in reversed(jobs):  # any order of arrival
        early.add(j)
    calls = []
    real = aggregate._summarise
    monkeypatch.setattr(aggregate, "_summarise", lambda js, o: calls.append(js[0].key) or real(js, o))
    assert aggregate_jobs(jobs, options, early=early)[0] == expected
    assert calls == []  # every group was taken from the early summaries
    # other options, other records (equal but not the same objects), or a group still missing a seed: summarised
    assert aggregate_jobs(jobs, AggregateOptions(n_resamples=200, seed=4), early=early)[0] != expected
    assert len(calls) == len(groups)
    calls.clear()
    copies = [JobResult(**{f: getattr(j, f) for f in j.__dataclass_fields__}) for j in jobs]
    assert aggregate_jobs(copies, options, early=early)[0] == expected and len(calls) == len(groups)
    partial = aggregate.GroupsAsTheyComplete(groups, options)
    for j in jobs[1:]:
        partial.add(j)
    calls.clear()
    assert aggregate_jobs(jobs, options, early=partial)[0] == expected
    assert calls == [jobs[0].key]  # the group whose first seed never arrived
