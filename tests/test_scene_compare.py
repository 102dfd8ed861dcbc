"""compare with neighbours: scene metrics on the leaderboard, rows per stratum (--by), and their figure.

Everything goes through ``cli.py compare`` (in-process backend) on the real
ZARA1 scene with quick budgets, and once through a hand-made file of one's own.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

import cli
from toolkit.metrics.categories import CATEGORIES, SUBTYPES
from toolkit.metrics.table import SCENE_METRICS, metric_spec
from toolkit.reporting.figures import load_run
from toolkit.reporting.report import figure_context, leaderboard_figures
from toolkit.results.leaderboard import read_leaderboard
from toolkit.scoring.strata import partition_names, stratum_names

pytestmark = pytest.mark.slow

runner = CliRunner()
PREDICTORS = ("cv", "kalman-cv", "cv-avoid")


def invoke(*args):
    return runner.invoke(cli.app, [str(a) for a in args])


@pytest.fixture(scope="module")
def stratified(tmp_path_factory, data_dir: Path):
    """cv, kalman-cv and cv-avoid on ZARA1 (within), quick, by category, difficulty and speed, PNG at 120 dpi."""
    out = tmp_path_factory.mktemp("scene") / "lb.csv"
    res = invoke("compare", "--datasets", "zara1", "--predictors", ",".join(PREDICTORS), "--quick", "--data-dir",
                 data_dir, "--out", out, "--backend", "inline", "--bootstrap", "50", "--by",
                 "category,difficulty,speed", "--dpi", "120", "--quiet")
    assert res.exit_code == 0, res.output
    return out, res.stdout, read_leaderboard(out)


def _rows(rows, stratum="all", dataset="zara1"):
    return {r["predictor"]: r for r in rows if r["dataset"] == dataset and r["stratum"] == stratum}


def test_scene_columns_are_on_the_leaderboard(stratified) -> None:
    _, printed, rows = stratified
    whole = _rows(rows)
    assert set(whole) == set(PREDICTORS)
    for r in whole.values():
        assert r["status"] == "ok" and r["n_windows"] > 0
        for key in ("col_ii", "col_i"):
            assert 0.0 <= r[key] <= 100.0
            assert r[f"{key}_lo"] <= r[key] <= r[f"{key}_hi"]
    # the sampled and joint metrics need a distribution: kalman-cv has them, the deterministic ones not
    for spec in SCENE_METRICS:
        assert (whole["kalman-cv"][spec.key] is not None)
        assert (whole["cv"][spec.key] is None) == spec.probabilistic
    assert 0.0 <= whole["kalman-cv"]["col_ii_samples"] <= 100.0
    assert whole["kalman-cv"]["jade_20"] <= whole["kalman-cv"]["ade"]  # best of 20 joint draws vs the mean path
    assert "col_ii" in printed and "jade_20" in printed


def test_collision_avoiding_cv_collides_less_than_cv_on_a_real_scene(stratified) -> None:
    whole = _rows(stratified[2])
    assert whole["cv"]["col_ii"] > 0.0
    assert whole["cv-avoid"]["col_ii"] < whole["cv"]["col_ii"]
    assert whole["cv-avoid"]["col_i"] < whole["cv"]["col_i"]


@pytest.mark.parametrize("by", ["category", "difficulty", "speed"])
def test_strata_of_a_partition_sum_back_to_the_whole(stratified, by: str) -> None:
    rows = stratified[2]
    for name in PREDICTORS:
        whole = _rows(rows)[name]
        parts = [r for r in rows if r["dataset"] == "zara1" and r["predictor"] == name
                 and r["stratum"] in partition_names(by)]
        assert len(parts) >= 2
        assert sum(r["n_windows"] for r in parts) == whole["n_windows"]
        for key in ("ade", "fde", "col_ii", "col_i", "coverage_95", "nll", "jade_20", "col_ii_samples"):
            if whole[key] is None:
                assert all(r[key] is None for r in parts)
                continue
            weighted = sum(r["n_windows"] * r[key] for r in parts) / whole["n_windows"]
            assert weighted == pytest.approx(whole[key], rel=1e-9, abs=1e-12), key
        for r in parts:  # intervals resampled within the stratum
            assert r["ade_lo"] <= r["ade"] <= r["ade_hi"]
            if name == "kalman-cv":
                assert r["mace_2d"] is not None and r["mace_2d_lo"] <= r["mace_2d_hi"]


def test_speed_quintiles_hold_a_fifth_of_the_scene_each(stratified) -> None:
    rows = stratified[2]
    counts = {r["stratum"]: r["n_windows"] for r in rows if r["dataset"] == "zara1" and r["predictor"] == "cv"}
    quintiles = [counts[s] for s in partition_names("speed")]  # per scene: every quintile has windows
    assert max(quintiles) - min(quintiles) <= 1 and sum(quintiles) == counts["all"]
    whole = _rows(rows)["kalman-cv"]
    fast, slow = _rows(rows, "speed_q5")["kalman-cv"], _rows(rows, "speed_q1")["kalman-cv"]
    assert fast["ade"] > whole["ade"] > slow["ade"]  # the fast walkers' errors are the larger


def test_interacting_sub_types_overlap_and_cover_the_interacting_windows(stratified) -> None:
    rows = stratified[2]
    counts = {r["stratum"]: r["n_windows"] for r in rows if r["dataset"] == "zara1" and r["predictor"] == "cv"}
    subtypes = [f"interacting:{s}" for s in SUBTYPES if f"interacting:{s}" in counts]
    assert subtypes and all(counts[s] <= counts["interacting"] for s in subtypes)
    assert sum(counts[s] for s in subtypes) >= counts["interacting"]
    assert set(counts) <= {"all", *stratum_names("category"), *stratum_names("difficulty"), *stratum_names("speed")}
    # the same strata, with the same windows, for every predictor
    for name in PREDICTORS:
        assert {r["stratum"]: r["n_windows"] for r in rows if r["dataset"] == "zara1"
                and r["predictor"] == name} == counts


def test_figure_per_category_is_written_at_the_asked_dpi(stratified) -> None:
    out = stratified[0]
    png = out.parent / "lb.figures" / "strata_category_zara1.png"
    assert png.is_file() and png.with_suffix(".pdf").is_file()
    assert f"figure: {png}" in stratified[1]
    with Image.open(png) as im:
        dpi = im.info.get("dpi")
        pixels = np.asarray(im.convert("RGB"), dtype=np.float64)
    assert dpi is not None and all(math.isclose(d, 120, abs_tol=0.5) for d in dpi)
    assert pixels.std() > 10.0  # not blank: bars, whiskers and text on white
    assert len(np.unique(pixels[::5, ::5].reshape(-1, 3), axis=0)) > 20
    assert (out.parent / "lb.figures" / "strata_difficulty_zara1.png").is_file()
    assert (out.parent / "lb.figures" / "strata_speed_zara1.png").is_file()


def test_show_and_report_reprint_a_stratified_csv(stratified, tmp_path: Path) -> None:
    out, printed, _ = stratified
    res = invoke("show", out)
    assert res.exit_code == 0, res.output
    assert printed.startswith(res.stdout.rstrip("\n"))
    assert "zara1 · within · stratum linear" in res.stdout
    csv_view = invoke("show", out, "--format", "csv")
    assert csv_view.stdout.splitlines()[0].startswith("dataset,protocol,stratum,predictor")
    html = tmp_path / "r.html"
    res = invoke("report", out, "--out", html, "--no-figures")
    assert res.exit_code == 0, res.output
    assert "stratum interacting" in html.read_text()
    sections = leaderboard_figures(load_run(out), tmp_path / "report_figures", kinds=("strata",))
    assert [s.anchor for s in sections] == ["strata"]
    assert {f.path.name for f in sections[0].figures} == {f"strata_{by}_zara1.png" for by in ("category", "difficulty",
                                                                                  "speed")}
    assert "data:image/png;base64," in figure_context(sections)[0]["figures"][0]["data_uri"]
    figure = invoke("plot", out, "--kind", "strata", "--out-dir", tmp_path / "figs")
    assert figure.exit_code == 0, figure.output
    assert (tmp_path / "figs" / "strata_category_zara1.png").is_file()


def test_unknown_by_is_one_line(data_dir: Path, tmp_path: Path) -> None:
    res = invoke("compare", "--datasets", "zara1", "--predictors", "cv", "--by", "categroy", "--data-dir", data_dir,
                 "--out", tmp_path / "x.csv")
    assert res.exit_code == 2
    assert "did you mean 'category'" in res.output and "Traceback" not in res.output


def _lonely_walkers(path: Path, n_agents: int = 4, steps: int = 60, seed: int = 0) -> Path:
    """Walkers who never share a frame: every scene of their windows has one agent."""
    rng = np.random.default_rng(seed)
    lines = ["frame,agent_id,x,y"]
    for a in range(n_agents):
        start = a * (steps + 5)
        heading = rng.uniform(0, 2 * np.pi)
        vel = 1.2 * np.array([np.cos(heading), np.sin(heading)]) * 0.4
        pos = rng.uniform(-5, 5, size=2)
        for t in range(steps):
            pos = pos + vel + rng.normal(0, 0.05, size=2)
            lines.append(f"{start + t},{a},{pos[0]:.4f},{pos[1]:.4f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_jade_equals_min_ade_when_each_scene_has_one_agent(tmp_path: Path) -> None:
    data = _lonely_walkers(tmp_path / "lonely.csv")
    out = tmp_path / "lonely_lb.csv"
    res = invoke("compare", "--datasets", data, "--predictors", "kalman-cv", "--quick", "--out", out,
                 "--backend", "inline", "--bootstrap", "0", "--quiet")
    assert res.exit_code == 0, res.output
    row = next(r for r in read_leaderboard(out) if r["dataset"] == "lonely")
    assert row["n_windows"] > 0
    assert row["jade_20"] == pytest.approx(row["min_ade_20"], rel=1e-12)
    assert row["jfde_20"] == pytest.approx(row["min_fde_20"], rel=1e-12)
    assert row["col_ii"] == 0.0 and row["col_i"] == 0.0  # nobody to collide with
    assert metric_spec("jade_20").unit == "m"


def test_category_counts_of_a_split_are_those_of_the_partition(stratified) -> None:
    rows = stratified[2]
    present = [c for c in CATEGORIES if any(r["stratum"] == c for r in rows)]
    assert present, "no category rows"
    means = [r for r in rows if r["dataset"] == "mean" and r["stratum"] in present and r["predictor"] == "cv"]
    assert len(means) == len(present)  # one dataset: every stratum has a mean row
