"""Longest jobs first: declared cost hints, the estimated order, results independent of it, worker use."""

from __future__ import annotations

import random
from pathlib import Path

import pandas as pd
import pytest

from toolkit import BasePredictor, register_predictor
from toolkit.data.synthetic import write_synthetic_data
from toolkit.errors import RegistryError
from toolkit.experiments.compare import CompareConfig, build_jobs
from toolkit.predictors.base import COST_HINTS
from toolkit.predictors.registry import get_predictor, unregister_predictor
from toolkit.results.aggregate import aggregate_jobs
from toolkit.results.layout import RunDirectory
from toolkit.results.leaderboard import leaderboard_columns, write_csv
from toolkit.results.result import TIMING_KEYS, job_timings
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.runner import RunOptions, run_jobs
from toolkit.runs.schedule import (
    PROBABILISTIC_SCORE_WEIGHT,
    SCORE_WEIGHT,
    group_cost,
    job_cost,
    longest_first,
    worker_use,
)
from toolkit.scoring.job import EXECUTOR

CLOCKS = ["created_at", "fit_seconds", "predict_seconds"]


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("synthetic"))


def spec(predictor: str, train: int, test: int = 10, dataset: str = "eth") -> JobSpec:
    return JobSpec(dataset, "loo", predictor, window_counts={"train": train, "val": 0, "test": test})


def test_built_in_predictors_declare_their_cost() -> None:
    assert get_predictor("cv").cost == COST_HINTS["light"]
    assert get_predictor("kalman-cv").cost == COST_HINTS["light"]
    assert get_predictor("gp-time").cost == COST_HINTS["medium"]
    for name in ("lstm", "cnn-mc", "cnn-lstm-het", "lstm-ens"):
        assert get_predictor(name).cost == COST_HINTS["heavy"], name
    # a recalibrated copy costs what its base predictor costs
    assert get_predictor("lstm-mc+conformal").cost == COST_HINTS["heavy"]


def test_a_plug_in_gets_the_medium_default_and_may_declare_a_name_or_a_number() -> None:
    class Silent(BasePredictor):
        pass

    class Costly(BasePredictor):
        cost = 250.0

    try:
        register_predictor("sched-silent")(Silent)
        register_predictor("sched-costly")(Costly)
        register_predictor("sched-light", cost="light")(Silent)
        assert get_predictor("sched-silent").cost == COST_HINTS["medium"]
        assert get_predictor("sched-costly").cost == 250.0
        assert get_predictor("sched-light").cost == COST_HINTS["light"]
        with pytest.raises(RegistryError, match="cost must be one of light, medium, heavy"):
            register_predictor("sched-bad", cost="enormous")(Silent)
        with pytest.raises(RegistryError, match="got -1"):
            register_predictor("sched-bad", cost=-1)(Silent)
    finally:
        for name in ("sched-silent", "sched-costly", "sched-light", "sched-bad"):
            unregister_predictor(name)


def test_costs_follow_the_windows_and_the_hint() -> None:
    assert job_cost(spec("cv", 1000, 50)) == COST_HINTS["light"] * (1000 + 50) + SCORE_WEIGHT * 50
    assert job_cost(spec("lstm", 1000)) > job_cost(spec("gp-time", 1000)) > job_cost(spec("cv", 1000))
    assert job_cost(spec("lstm", 2000)) > job_cost(spec("lstm", 1000))
    # a job planned without window counts counts one window of each
    assert job_cost(JobSpec("eth", "loo", "cv")) == 2 * COST_HINTS["light"] + SCORE_WEIGHT


def test_a_shared_trained_model_counts_once_per_group() -> None:
    # lstm is deterministic, lstm-mc probabilistic: its scoring counts more
    forecasts = (COST_HINTS["heavy"] + SCORE_WEIGHT) * 10 + (COST_HINTS["heavy"] + PROBABILISTIC_SCORE_WEIGHT) * 10
    shared = group_cost([spec("lstm", 1000), spec("lstm-mc", 1000)])
    assert shared == COST_HINTS["heavy"] * 1000 + forecasts
    independent = group_cost([spec("cv", 1000), spec("kalman-cv", 1000)])
    light = COST_HINTS["light"]
    assert independent == (light + SCORE_WEIGHT) * 10 + (light + PROBABILISTIC_SCORE_WEIGHT) * 10 + 2 * light * 1000


def test_scoring_a_probabilistic_forecast_of_many_windows_comes_before_a_small_fit() -> None:
    """A light probabilistic baseline on a large test scene outweighs it on a small one with more training windows
    (a rerun that only scores: these jobs must not come last)."""
    big_test = [spec("kalman-cv", 9000, 24000)]
    small_test = [spec("kalman-cv", 30000, 200)]
    assert longest_first([small_test, big_test]) == [big_test, small_test]
    assert job_cost(spec("kalman-cv", 1000, 50)) > job_cost(spec("cv", 1000, 50))


def test_groups_start_longest_first_and_ties_keep_their_order() -> None:
    light_a, light_b = [spec("cv", 500, dataset="a")], [spec("cv", 500, dataset="b")]
    heavy_small, heavy_big = [spec("lstm", 100)], [spec("cnn", 5000)]
    medium = [spec("gp-time", 800)]
    order = longest_first([light_a, heavy_small, light_b, medium, heavy_big])
    assert order == [heavy_big, heavy_small, medium, light_a, light_b]
    assert longest_first([light_b, light_a]) == [light_b, light_a]


def test_planned_jobs_carry_their_window_counts_outside_the_key(synthetic_dir: Path) -> None:
    config = CompareConfig(datasets=["eth", "zara1"], predictors=["cv"], protocol="loo", data_dir=str(synthetic_dir))
    specs = build_jobs(config)
    from toolkit.data.protocols import make_split

    for s in specs:
        assert s.window_counts == make_split(s.dataset, "loo", data_dir=synthetic_dir).counts()
        bare = JobSpec.from_dict({**s.to_dict(), "window_counts": None})
        assert job_key(bare) == job_key(s)


def _csv(records, specs, path: Path) -> pd.DataFrame:
    """The leaderboard of the records taken in the grid's order, as ``run_grid`` writes it."""
    by_key = {r.key: r for r in records}
    rows, _ = aggregate_jobs([by_key[job_key(s)] for s in specs])
    write_csv(rows, path, leaderboard_columns([]))
    df = pd.read_csv(path).drop(columns=CLOCKS)
    return df


PLUGIN = str(Path(__file__).resolve().parents[1] / "plugins" / "schedule_plugins.py")


@pytest.mark.slow
def test_the_leaderboard_is_the_same_whatever_the_order_of_the_jobs(synthetic_dir: Path, tmp_path: Path) -> None:
    config = CompareConfig(datasets=["eth", "zara1"], predictors=["cv", "slow-heavy"], protocol="loo",
                           data_dir=str(synthetic_dir), quick=True, plugins=[PLUGIN])
    specs = build_jobs(config)
    shuffled = list(specs)
    random.Random(3).shuffle(shuffled)
    boards = []
    # in one process (the jobs share its splits and caches), in the order given, reversed and shuffled
    for name, order in (("given", specs), ("reversed", specs[::-1]), ("shuffled", shuffled)):
        summary = run_jobs(order, RunDirectory(tmp_path / name / "lb.csv"),
                           RunOptions(backend="inline", progress=False), executor=EXECUTOR)
        assert summary.failed == 0 and summary.computed == len(specs)
        assert [r.key for r in summary.records] == [job_key(s) for s in order]  # in the order asked for
        boards.append(_csv(summary.records, specs, tmp_path / name / "board.csv"))
    # on two local workers
    summary = run_jobs(shuffled, RunDirectory(tmp_path / "local" / "lb.csv"), RunOptions(n_jobs=2, progress=False),
                       executor=EXECUTOR)
    assert summary.failed == 0
    boards.append(_csv(summary.records, specs, tmp_path / "local" / "board.csv"))
    for other in boards[1:]:
        pd.testing.assert_frame_equal(boards[0], other)
    # whatever the order given, the two heavy jobs start first, one on each worker
    started = sorted(summary.records, key=lambda r: job_timings(r)["started"])
    assert [r.spec["predictor"] for r in started[:2]] == ["slow-heavy", "slow-heavy"]
    assert {job_timings(r)["worker"] for r in started[:2]} == {"local-0", "local-1"}
    for r in summary.records:  # every phase of every job is in its record, and read back from the store
        t = job_timings(r)
        assert set(TIMING_KEYS) <= set(t), set(TIMING_KEYS) - set(t)
        assert t["started"] < t["ended"] and all(t[k] >= 0 for k in ("data", "create", "score", "record", "cpu"))
    firsts = [r for r in summary.records if job_timings(r)["process_start"] > 0]
    assert len(firsts) == 4  # one worker process per group: 2 datasets x (slow-heavy, cv)
    use = summary.worker_use()
    assert [w.worker for w in use] == ["local-0", "local-1"]
    assert sum(w.jobs for w in use) == len(specs)
    assert all(0.0 <= w.idle_share < 1.0 and w.busy > 0 for w in use)


def test_worker_use_counts_overlaps_once_and_leaves_out_earlier_runs() -> None:
    from toolkit.results.result import JobResult

    def rec(worker, start, end, process_start=0.0):
        return JobResult("k", {}, "ok", facts={"timings": {"worker": worker, "started": start, "ended": end,
                                                          "process_start": process_start}})

    records = [rec("w0", 100.0, 110.0, process_start=2.0), rec("w0", 105.0, 112.0), rec("w1", 100.0, 101.0),
               rec("w1", 50.0, 60.0)]  # the last one ran before this run (taken from the store)
    use = {w.worker: w for w in worker_use(records, 98.0, 118.0, workers=("w0", "w1", "w2"))}
    assert use["w0"].busy == pytest.approx(14.0) and use["w0"].jobs == 2
    assert use["w0"].idle_share == pytest.approx(1 - 14.0 / 20.0)
    assert use["w1"].busy == pytest.approx(1.0) and use["w1"].jobs == 1
    assert use["w2"].jobs == 0 and use["w2"].idle_share == 1.0
