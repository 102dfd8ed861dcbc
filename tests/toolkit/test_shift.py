"""Calibration under shift on the leaderboard: the worst dataset's coverage and the rolling coverage in time order."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.metrics.table import LEADERBOARD_METRICS, ROLLING_WINDOWS, ROW_SUMMARIES, metric_spec
from toolkit.results.aggregate import AggregateOptions, aggregate_jobs
from toolkit.results.leaderboard import csv_text, leaderboard_columns, read_leaderboard, write_csv
from toolkit.results.result import make_result, stream_times
from toolkit.results.shift import job_rolling, rolling_values, stream_order
from toolkit.windows import Windows

NO_BOOTSTRAP = AggregateOptions(n_resamples=0)


def stream(dataset: str, n: int, *, seed: int, files: int = 1, predictor: str = "p", shuffle: int | None = None):
    """A job of ``n`` windows in time order (file, then frame, agent ``a<k>``), coverage 0 or 100 per window.

    With ``shuffle``, the same windows stored in a random order (seed ``shuffle``).
    Returns the job and its per-window coverage in time order.
    """
    rng = np.random.default_rng(seed)
    coverage = np.where(rng.random(n) < 0.9, 100.0, 0.0) * np.linspace(0.8, 1.0, n)  # drifts, so order matters
    file_rank = np.repeat(np.arange(files), -(-n // files))[:n]
    frames = np.concatenate([np.arange(np.sum(file_rank == f)) // 2 * 10.0 for f in range(files)])  # pairs tie
    agents = np.array([f"a{k:04d}" for k in range(n)])
    order = np.arange(n) if shuffle is None else np.random.default_rng(shuffle).permutation(n)
    job = make_result(dataset, "loo", predictor, agents=agents[order], values={"coverage_95": coverage[order]},
                      times=(file_rank[order], frames[order]), n_windows=n)
    return job, coverage


def by_hand_rolling(values: np.ndarray, size: int) -> tuple[float, float]:
    if len(values) < size:
        return float(np.mean(values)), float(np.mean(values))
    means = [sum(values[i:i + size]) / size for i in range(len(values) - size + 1)]
    return min(means), max(means)


def rows_by_dataset(rows):
    return {r["dataset"]: r for r in rows}


def test_the_row_summaries_are_columns_after_the_metrics_with_no_interval():
    columns = leaderboard_columns()
    keys = [m.key for m in ROW_SUMMARIES]
    assert keys == ["coverage_95_worst", "coverage_95_rolling_min", "coverage_95_rolling_max"]
    assert all(k in columns for k in keys)
    assert not any(f"{k}_lo" in columns or f"{k}_hi" in columns for k in keys)
    assert columns.index("coverage_95_worst") == columns.index(LEADERBOARD_METRICS[-1].key) + 1
    assert metric_spec("coverage_95_rolling_min").target == 95.0


def test_columns_equal_their_computation_by_hand():
    eth, eth_cov = stream("eth", 250, seed=1)
    zara, zara_cov = stream("zara1", 180, seed=2, files=2)
    short, short_cov = stream("hotel", ROLLING_WINDOWS - 1, seed=3)
    rows = rows_by_dataset(aggregate_jobs([eth, zara, short], NO_BOOTSTRAP)[0])
    for name, cov in (("eth", eth_cov), ("zara1", zara_cov), ("hotel", short_cov)):
        row = rows[name]
        lo, hi = by_hand_rolling(cov, ROLLING_WINDOWS)
        assert row["coverage_95"] == pytest.approx(np.mean(cov))
        assert row["coverage_95_worst"] == row["coverage_95"]  # a dataset is its own worst
        assert row["coverage_95_rolling_min"] == pytest.approx(lo, abs=1e-9)
        assert row["coverage_95_rolling_max"] == pytest.approx(hi, abs=1e-9)
    # the stream shorter than the rolling window: its whole-stream value
    assert rows["hotel"]["coverage_95_rolling_min"] == pytest.approx(rows["hotel"]["coverage_95"])
    assert rows["hotel"]["coverage_95_rolling_max"] == pytest.approx(rows["hotel"]["coverage_95"])
    mean = rows["mean"]
    per = [rows[d] for d in ("eth", "zara1", "hotel")]
    assert mean["coverage_95_worst"] == min(r["coverage_95"] for r in per)
    assert mean["coverage_95_rolling_min"] == min(r["coverage_95_rolling_min"] for r in per)
    assert mean["coverage_95_rolling_max"] == max(r["coverage_95_rolling_max"] for r in per)
    assert mean["coverage_95_worst"] < mean["coverage_95"]


def test_the_rolling_order_is_time_order_not_stored_order():
    ordered, cov = stream("eth", 240, seed=4, files=2)
    shuffled, _ = stream("eth", 240, seed=4, files=2, shuffle=7)
    assert not np.array_equal(ordered.agents, shuffled.agents)
    a, b = job_rolling(ordered), job_rolling(shuffled)
    assert a == pytest.approx(b, abs=1e-12) and a == pytest.approx(by_hand_rolling(cov, ROLLING_WINDOWS), abs=1e-9)
    # and the stored order alone would give other values (the stream drifts)
    stored = rolling_values(shuffled.values["coverage_95"], np.arange(240))
    assert (stored.min(), stored.max()) != pytest.approx(a, abs=1e-6)
    row_a = aggregate_jobs([ordered], NO_BOOTSTRAP)[0][0]
    row_b = aggregate_jobs([shuffled], NO_BOOTSTRAP)[0][0]
    for key in ("coverage_95_rolling_min", "coverage_95_rolling_max"):
        assert row_a[key] == pytest.approx(row_b[key], abs=1e-12)


def test_ties_in_time_go_by_agent_id_and_files_come_one_after_the_other():
    files = np.array([1, 0, 0, 1, 0])
    frames = np.array([0.0, 5.0, 5.0, 0.0, 1.0])
    agents = np.array(["b", "z", "y", "a", "q"])
    assert stream_order(files, frames, agents).tolist() == [4, 2, 1, 3, 0]


def test_seeds_average_their_rolling_extremes_and_deterministic_rows_stay_empty():
    one, c1 = stream("eth", 150, seed=5)
    two, c2 = stream("eth", 150, seed=6)
    two.spec["seed"] = 1
    row = aggregate_jobs([one, two], NO_BOOTSTRAP)[0][0]
    lows = [by_hand_rolling(c, ROLLING_WINDOWS)[0] for c in (c1, c2)]
    assert row["coverage_95_rolling_min"] == pytest.approx(np.mean(lows), abs=1e-9)
    deterministic = make_result("eth", "loo", "cv", agents=np.array(["a", "b"]), values={"ade": np.ones(2)},
                                times=(np.zeros(2), np.arange(2.0)), n_windows=2)
    drow = aggregate_jobs([deterministic], NO_BOOTSTRAP)[0][0]
    assert all(drow[m.key] is None for m in ROW_SUMMARIES)


def test_a_result_without_forecast_times_has_no_rolling_value_but_its_worst():
    job = make_result("eth", "loo", "p", agents=np.array(["a", "b"]), values={"coverage_95": np.array([100., 50.])},
                      n_windows=2)
    assert stream_times(job) is None and job_rolling(job) is None
    row = aggregate_jobs([job], NO_BOOTSTRAP)[0][0]
    assert row["coverage_95_worst"] == 75.0 and row["coverage_95_rolling_min"] is None


def test_the_columns_survive_the_csv(tmp_path):
    eth, _ = stream("eth", 130, seed=8)
    rows = aggregate_jobs([eth], NO_BOOTSTRAP)[0]
    path = write_csv(rows, tmp_path / "lb.csv")
    read = read_leaderboard(path)
    for key in ("coverage_95_worst", "coverage_95_rolling_min", "coverage_95_rolling_max"):
        assert isinstance(read[0][key], float) and read[0][key] == pytest.approx(rows[0][key])
    assert "coverage_95_rolling_min" in csv_text(rows).splitlines()[0]


def test_a_scored_job_keeps_the_forecast_times_of_the_online_stream():
    from tests.toolkit.test_online_conformal import FixedNoiseCV, stream_windows
    from toolkit.data.protocols import Split
    from toolkit.predictors.online import stream_schedule
    from toolkit.runs.jobs import JobSpec
    from toolkit.scoring.evaluate import evaluate
    from toolkit.scoring.job import job_result

    test = Windows.concat([stream_windows(30, np.full(30, 0.1), seed=1, source="b", start=5),
                           stream_windows(20, np.full(20, 0.1), seed=2, source="a")])
    train = stream_windows(40, np.full(40, 0.1), seed=3, source="train")
    result = evaluate(FixedNoiseCV(0.1), Split("synthetic", "loo", train, train.subset(np.arange(0)), test))
    job = job_result(JobSpec(dataset="synthetic", protocol="loo", predictor="fixed"), result, test, seconds=0.0)
    files, frames = stream_times(job)
    schedule = stream_schedule(test)
    np.testing.assert_array_equal(files, schedule.file_rank)
    np.testing.assert_array_equal(frames, schedule.forecast_time)
    assert files[0] == 1 and frames[0] == 5 + 7  # file "b" after "a"; the last of 8 observed frames
    assert job.windows(np.arange(50) < 10, {}).arrays["t_frame"].shape == (10,)  # cut with the windows


# ------------------------------------------------------------------------------ --by speed
def walkers(n: int, speeds: np.ndarray, *, source: str) -> Windows:
    """Straight walkers at the given speeds (m/s), 8 observed + 12 future steps of 0.4 s."""
    angle = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    steps = np.arange(20)
    path = steps[None, :, None] * (0.4 * speeds)[:, None, None] * direction[:, None, :]
    return Windows(obs=path[:, :8], future=path[:, 8:], agent=np.array([f"{source}:{k}" for k in range(n)]),
                   start_frame=np.arange(n, dtype=np.float64), source=np.full(n, source), dt=0.4)


def test_speed_strata_cut_each_scene_at_its_own_test_quintiles_and_partition_it():
    from toolkit.choices import STRATIFICATIONS
    from toolkit.data.protocols import Split
    from toolkit.scoring.strata import SPEED_STRATA, check_by, partition_names, speed_edges, window_strata

    assert "speed" in STRATIFICATIONS and check_by("speed") == ("speed",)
    assert partition_names("speed") == SPEED_STRATA == tuple(f"speed_q{k}" for k in range(1, 6))
    train = walkers(100, np.linspace(3.0, 4.0, 100), source="train")  # far faster: must not move the edges
    test_speeds = np.random.default_rng(0).permutation(np.linspace(0.2, 2.0, 50))
    test = walkers(len(test_speeds), test_speeds, source="test")  # no neighbours: speed needs none
    edges = speed_edges(test)
    np.testing.assert_allclose(edges, np.quantile(test_speeds, [0.2, 0.4, 0.6, 0.8]), atol=1e-9)
    masks = window_strata(Split("synthetic", "loo", train, train.subset(np.arange(0)), test), ("speed",))
    assert list(masks) == list(SPEED_STRATA)
    stacked = np.stack(list(masks.values()))
    assert np.array_equal(stacked.sum(axis=0), np.ones(len(test_speeds)))  # each window in exactly one
    assert stacked.sum(axis=1).tolist() == [10] * 5  # a fifth of the scene each
    by_hand = [int(np.sum(edges < s)) for s in test_speeds]  # (edge_{k-1}, edge_k]
    assert np.argmax(stacked, axis=0).tolist() == by_hand
    slowest = test_speeds[masks["speed_q1"]]
    fastest = test_speeds[masks["speed_q5"]]
    assert slowest.max() < fastest.min() and sorted(slowest) == pytest.approx(np.sort(test_speeds)[:10])


def test_walkers_standing_still_are_the_slowest_stratum_not_an_empty_one():
    from toolkit.scoring.strata import speed_edges, speed_strata

    speeds = np.concatenate([np.zeros(30), np.linspace(0.5, 2.0, 70)])  # 30 % stand still, as 22 % of HOTEL's
    test = walkers(len(speeds), speeds, source="test")
    assert speed_edges(test)[0] == 0.0
    counts = {k: int(m.sum()) for k, m in speed_strata(test).items()}
    assert counts == {"speed_q1": 30, "speed_q2": 10, "speed_q3": 20, "speed_q4": 20, "speed_q5": 20}
    assert np.all(speeds[speed_strata(test)["speed_q1"]] == 0.0)


def test_speed_strata_need_no_neighbours_but_categories_still_do():
    from toolkit.data.protocols import Split
    from toolkit.errors import ConfigError
    from toolkit.scoring.strata import window_strata

    w = walkers(20, np.linspace(0.5, 1.5, 20), source="s")
    split = Split("synthetic", "loo", w, w.subset(np.arange(0)), w)
    assert len(window_strata(split, ("speed",))) == 5
    with pytest.raises(ConfigError, match="neighbours"):
        window_strata(split, ("speed", "difficulty"))


def test_speed_rows_partition_the_whole_and_roll_in_time_order():
    from toolkit.scoring.strata import SPEED_STRATA

    job, cov = stream("eth", 400, seed=9)
    bins = np.random.default_rng(3).integers(0, 5, 400)
    job.strata = {name: bins == k for k, name in enumerate(SPEED_STRATA)}
    rows = aggregate_jobs([job], NO_BOOTSTRAP)[0]
    whole = next(r for r in rows if r["stratum"] == "all" and r["dataset"] == "eth")
    parts = [r for r in rows if r["stratum"] in SPEED_STRATA and r["dataset"] == "eth"]
    assert [r["stratum"] for r in parts] == list(SPEED_STRATA)
    assert sum(r["n_windows"] for r in parts) == whole["n_windows"] == 400
    weighted = sum(r["n_windows"] * r["coverage_95"] for r in parts) / 400
    assert weighted == pytest.approx(whole["coverage_95"])
    for k, r in enumerate(parts):  # the stratum's windows, still in time order
        lo, hi = by_hand_rolling(cov[bins == k], ROLLING_WINDOWS)
        assert r["coverage_95_rolling_min"] == pytest.approx(lo) and r["coverage_95_rolling_max"] == pytest.approx(hi)



# ------------------------------------------------------------------------------ the rolling figure
def family_run(tmp_path, n: int = 260):
    """A saved run in memory: p, p+conformal and p+aci on eth (two files), q alone, and a deterministic cv."""
    from toolkit.reporting.figures import SavedRun

    jobs, covs = [], {}
    for k, name in enumerate(("p", "p+conformal", "p+aci", "q")):
        job, cov = stream("eth", n, seed=20 + k, files=2, predictor=name)
        jobs.append(job)
        covs[name] = cov
    jobs.append(make_result("eth", "loo", "cv", agents=np.array(["a", "b"]), values={"ade": np.ones(2)},
                            times=(np.zeros(2), np.arange(2.0)), n_windows=2))
    return SavedRun(tmp_path / "lb.csv", [], jobs, {}), covs


def test_the_rolling_curve_is_the_leaderboard_rolling_coverage_at_each_position(tmp_path):
    from toolkit.results.shift import rolling_curve

    run, covs = family_run(tmp_path)
    curve = rolling_curve(run.records[0])
    size = ROLLING_WINDOWS
    by_hand = [np.mean(covs["p"][i:i + size]) for i in range(len(covs["p"]) - size + 1)]
    np.testing.assert_allclose(curve.values, by_hand, atol=1e-9)
    assert curve.end.tolist() == list(range(size, 261)) and curve.size == size
    assert curve.file_starts.tolist() == [131]  # the second file's first window, 1-based in time order
    assert (curve.values.min(), curve.values.max()) == pytest.approx(job_rolling(run.records[0]), abs=1e-12)
    short = rolling_curve(make_result("eth", "loo", "p", agents=np.array(["a", "b"]), n_windows=2,
                                      values={"coverage_95": np.array([100.0, 0.0])}, times=(np.zeros(2), np.ones(2))))
    assert short.end.tolist() == [2] and short.values.tolist() == [50.0]


@pytest.mark.slow
def test_the_rolling_figure_puts_a_predictor_and_its_recalibrations_side_by_side(tmp_path):
    from PIL import Image

    from toolkit.reporting.figures import rolling_families, rolling_figures
    from toolkit.reporting.plots import FigureOptions
    from toolkit.reporting.report import leaderboard_figures

    run, _ = family_run(tmp_path)
    assert rolling_families(run, "eth") == {"p": ["p", "p+conformal", "p+aci"]}  # q is alone, cv has no coverage
    assert rolling_families(run, "zara1") == {}
    paths = rolling_figures(run, tmp_path / "figs", options=FigureOptions(("png",), 80))
    assert [p.name for p in paths] == ["rolling_eth_p.png"]
    with Image.open(paths[0]) as img:
        width, height = img.size
        pixels = np.asarray(img.convert("L"), dtype=float)
    assert width > 2 * height and pixels.std() > 10.0  # three panels in a row, not blank
    sections = leaderboard_figures(run, tmp_path / "report", FigureOptions(("png",), 80), kinds=("rolling",))
    assert [s.anchor for s in sections] == ["rolling"]
    [figure] = sections[0].figures
    assert figure.path.name == "rolling_eth_p.png" and "p, p+conformal, p+aci" in figure.caption


# ------------------------------------------------------------------------------ bad input of +aci, before any work
@pytest.fixture(scope="module")
def short_eth(tmp_path_factory):
    """Synthetic ETH/UCY whose ETH holds two walkers of 25 steps: 12 windows, none whose truth arrives in time."""
    from toolkit.data.recordings import write_recording
    from toolkit.data.synthetic import synthetic_recording, write_synthetic_data

    root = write_synthetic_data(tmp_path_factory.mktemp("short_eth"), n_agents=8, n_steps=40)
    write_recording(synthetic_recording(n_agents=2, n_steps=25, seed=5, name="biwi_eth", stagger=False),
                    root / "all_data" / "biwi_eth.txt")
    return root


def invoke(*args):
    from typer.testing import CliRunner

    import cli

    return CliRunner().invoke(cli.app, [str(a) for a in args])


def refused_in_one_line(res, out, *words: str) -> str:
    assert res.exit_code != 0
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    assert all(w in lines[0] for w in words), lines[0]
    assert not out.exists() and not out.with_suffix(".runs").exists()  # before any job: nothing written
    return lines[0]


@pytest.mark.slow
def test_aci_on_a_deterministic_predictor_is_one_line_naming_the_wrapped_name(short_eth, tmp_path):
    out = tmp_path / "lb.csv"
    res = invoke("compare", "--datasets", "zara1", "--protocol", "loo", "--predictors", "kalman-cv,cv+aci",
                 "--data-dir", short_eth, "--out", out, "--backend", "inline", "--quiet")
    refused_in_one_line(res, out, "cv+aci", "deterministic")


@pytest.mark.parametrize("gamma", [0.0, 1.0, -0.5, 2.0, "fast"])
def test_a_learning_rate_outside_0_1_is_refused_before_any_job(short_eth, tmp_path, gamma):
    from toolkit.errors import ConfigError
    from toolkit.experiments.compare import CompareConfig, build_jobs

    config = CompareConfig(datasets=["zara1"], protocol="loo", predictors=["kalman-cv", "kalman-cv+aci"],
                           data_dir=str(short_eth), quick=True, overrides={"gamma": gamma})
    with pytest.raises(ConfigError, match=r"^zara1 under loo: kalman-cv\+aci: gamma \(the ACI learning rate\) must"):
        build_jobs(config)
    config.overrides = {"gamma": 0.05}
    assert len(build_jobs(config)) == 2


@pytest.mark.slow
def test_a_scene_with_fewer_windows_than_the_delay_is_refused_before_any_job(short_eth, tmp_path):
    out = tmp_path / "lb.csv"
    res = invoke("compare", "--datasets", "zara1,eth", "--protocol", "loo", "--predictors",
                 "kalman-cv,kalman-cv+aci", "--quick", "--data-dir", short_eth, "--out", out, "--backend", "inline",
                 "--quiet")
    line = refused_in_one_line(res, out, "eth under loo", "kalman-cv+aci", "none of the 12 test windows",
                               "ACI could never update")
    assert "zara1" not in line
    # without the online wrapper the same short scene runs
    res = invoke("compare", "--datasets", "zara1,eth", "--protocol", "loo", "--predictors",
                 "kalman-cv,kalman-cv+conformal", "--quick", "--data-dir", short_eth, "--out", out, "--backend",
                 "inline", "--quiet", "--bootstrap", "0")
    assert res.exit_code == 0, res.output
