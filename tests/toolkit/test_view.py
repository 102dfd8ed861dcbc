"""The printed forms of a leaderboard: names, best marks, widths, formats, the baseline table."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from toolkit.errors import ConfigError
from toolkit.metrics.table import COLUMN_METRICS, CS_NOMINAL, LEADERBOARD_METRICS, METRICS, metric_spec, view_keys
from toolkit.reporting.view import (
    FORMATS,
    ViewOptions,
    best_rows,
    render_baseline,
    render_leaderboard,
    select_metrics,
)
from toolkit.results.leaderboard import read_leaderboard


def row(predictor: str, **metrics) -> dict:
    return {"dataset": "eth", "protocol": "within", "predictor": predictor, "n_windows": 10, "status": "ok",
            "leaky": False, **metrics}


def test_every_metric_has_a_direction_consistent_with_its_target() -> None:
    for m in METRICS:
        assert m.direction in ("lower", "higher", "target", None), m.key
        if m.direction == "target":
            assert m.target is not None
    assert metric_spec("coverage_95").direction == "target" and metric_spec("coverage_95").target == 95.0
    # CS is a coverage too: judged by its distance to the 2-sigma mass, not "higher is better"
    for key in ("cs_x", "cs_y"):
        assert metric_spec(key).direction == "target"
        assert metric_spec(key).target == pytest.approx(CS_NOMINAL) == pytest.approx(95.45, abs=0.01)


def test_best_is_lowest_highest_or_nearest_the_target() -> None:
    rows = [row("a", ade=0.5, coverage_95=99.0, signed_2d=0.02, sharpness=0.3),
            row("b", ade=0.4, coverage_95=93.0, signed_2d=-0.01, sharpness=0.1),
            row("c", ade=None, coverage_95=80.0, signed_2d=0.2, sharpness=0.2)]
    assert best_rows(rows, metric_spec("ade")) == {1}
    assert best_rows(rows, metric_spec("coverage_95")) == {1}  # 93 is nearer 95 than 99
    assert best_rows(rows, metric_spec("signed_2d")) == {1}  # nearest zero
    assert best_rows(rows, metric_spec("sharpness")) == set()  # no better side
    rows[1]["status"] = "failed"
    assert best_rows(rows, metric_spec("ade")) == set()  # one value left: nothing to beat


def test_headers_are_csv_columns_explained_in_a_legend_with_the_best_marked() -> None:
    rows = [row("cv", ade=0.9, fde=2.0), row("kalman-cv", ade=0.8, fde=2.1, coverage_95=93.0, nll=1.5, energy=0.7,
                                             mace_2d=0.05)]
    text = render_leaderboard(rows)
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("predictor"))
    assert header.split() == ["predictor", "n"] + view_keys("within")
    for key in view_keys("within"):
        assert any(line.startswith(key + " ") for line in lines), f"{key} missing from the legend"
    kalman = next(line for line in lines if line.startswith("kalman-cv"))
    cv = next(line for line in lines if line.startswith("cv "))
    assert "0.800*" in kalman and "2.000*" in cv
    assert "* best in its column" in text


def test_random_protocol_shows_the_papers_metrics_and_is_flagged_leaky() -> None:
    rows = [dict(row("cv", ade=0.9, fde=2.0), protocol="random", leaky=True),
            dict(row("lstm-mc", ade=0.8, fde=2.1, cs_x=90.0, cs_y=97.0), protocol="random", leaky=True)]
    text = render_leaderboard(rows)
    assert "eth · random · LEAKY" in text
    header = next(line for line in text.splitlines() if line.startswith("predictor"))
    assert header.split()[2:6] == ["ade", "fde", "cs_x", "cs_y"]
    assert "LEAKY" in render_leaderboard(rows, ViewOptions(fmt="markdown"))
    assert json.loads(render_leaderboard(rows, ViewOptions(fmt="json")))[0]["leaky"] is True


def test_rows_of_another_window_rule_are_a_group_of_their_own_that_names_it() -> None:
    rows = [dict(row("cv", ade=0.9), protocol="loo"), dict(row("cv", ade=0.5), protocol="loo", windows="cvm")]
    text = render_leaderboard(rows)
    assert "eth · loo · windows cvm" in text
    titles = [line for line in text.splitlines() if line.startswith("eth · loo")]
    assert titles == ["eth · loo", "eth · loo · windows cvm"]


def test_default_view_of_a_real_leaderboard_fits_100_columns(saved_leaderboard: Path) -> None:
    rows = read_leaderboard(saved_leaderboard)
    for options in (ViewOptions(), ViewOptions(intervals=True), ViewOptions(metrics=["all"])):
        text = render_leaderboard(rows, options)
        widest = max(len(line) for line in text.splitlines())
        assert widest <= 100, f"{options}: {widest} columns\n{text}"
    # every metric of the CSV appears with --metrics all, cut into tables that fit
    text = render_leaderboard(rows, ViewOptions(metrics=["all"]))
    headers = " ".join(line for line in text.splitlines() if line.startswith("predictor"))
    assert set(headers.split()) >= {m.key for m in LEADERBOARD_METRICS}


@pytest.mark.parametrize("fmt", FORMATS)
def test_saved_csv_renders_exactly_as_the_rows_in_memory(saved_run, fmt: str) -> None:
    csv_path, output = saved_run
    for options in (ViewOptions(fmt=fmt), ViewOptions(fmt=fmt, intervals=True, metrics=["all"])):
        assert render_leaderboard(read_leaderboard(csv_path), options) == render_leaderboard(output.rows, options)
    baseline = read_leaderboard(csv_path.with_suffix(".baseline.csv"))
    assert render_baseline(baseline) == render_baseline(output.baseline)


def test_intervals_on_request(saved_leaderboard: Path) -> None:
    rows = read_leaderboard(saved_leaderboard)
    plain = render_leaderboard(rows)
    with_ci = render_leaderboard(rows, ViewOptions(intervals=True))
    kalman = next(r for r in rows if r["predictor"] == "kalman-cv" and r["dataset"] == "eth")
    shown = f"{kalman['ade_lo']:.2f}\u2013{kalman['ade_hi']:.2f}"
    assert shown in with_ci and shown not in plain
    md = render_leaderboard(rows, ViewOptions(fmt="markdown", intervals=True))
    assert f"[{kalman['ade_lo']:.2f}, {kalman['ade_hi']:.2f}]" in md


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_renders_the_same_rows(saved_leaderboard: Path, fmt: str) -> None:
    rows = read_leaderboard(saved_leaderboard)
    text = render_leaderboard(rows, ViewOptions(fmt=fmt, metrics=["ade", "coverage_95"], intervals=True))
    for predictor in ("cv", "kalman-cv", "gp-time"):
        assert predictor in text
    if fmt == "csv":
        parsed = list(csv.DictReader(io.StringIO(text)))
        assert len(parsed) == len(rows)
        assert {"ade", "ade_lo", "ade_hi", "coverage_95"} <= set(parsed[0])
        by = {(r["dataset"], r["predictor"]): r for r in parsed}
        assert float(by[("eth", "kalman-cv")]["ade"]) == next(
            r["ade"] for r in rows if r["dataset"] == "eth" and r["predictor"] == "kalman-cv")
        assert by[("eth", "cv")]["coverage_95"] == ""  # does not apply, never zero
    if fmt == "json":
        parsed = json.loads(text)
        assert len(parsed) == len(rows) and parsed[0]["ade"] is not None
        assert next(p for p in parsed if p["predictor"] == "cv")["coverage_95"] is None
    if fmt == "latex":
        assert "\\toprule" in text and "\\texttt{coverage\\_95}" in text and "\\textbf{" in text
    if fmt == "markdown":
        assert "| predictor | n | `ade` | `coverage_95` |" in text and "**" in text


def test_unknown_names_get_one_line_with_a_suggestion() -> None:
    with pytest.raises(ConfigError, match="did you mean 'coverage_95'"):
        select_metrics(["coverag_95"])
    with pytest.raises(ConfigError, match="did you mean 'markdown'"):
        ViewOptions(fmt="markdwn")
    with pytest.raises(ConfigError, match="did you mean 'ade'"):
        ViewOptions(sort="aed")
    assert [m.key for m in select_metrics("ade, fde")] == ["ade", "fde"]
    assert len(select_metrics("all")) == len(COLUMN_METRICS)  # the row summaries too


def test_sorted_best_first_by_the_chosen_metric() -> None:
    rows = [row("a", ade=0.5, coverage_95=99.0), row("b", ade=0.4, coverage_95=80.0), row("c", ade=0.6,
                                                                                         coverage_95=94.0)]
    order = lambda text: [line.split()[0] for line in text.splitlines() if line[:1] in "abc" and line[1:2] == " "]  # noqa: E731
    assert order(render_leaderboard(rows))[:3] == ["b", "a", "c"]
    assert order(render_leaderboard(rows, ViewOptions(sort="coverage_95")))[:3] == ["c", "a", "b"]


def test_baseline_table_names_every_column_and_judges_coverage_by_distance_to_nominal() -> None:
    over = {"dataset": "eth", "protocol": "within", "predictor": "wide", "baseline": "base", "excludes_zero": True,
            "lo": 1.0, "hi": 3.0}
    rows = [
        # both over-cover: further from nominal is worse for coverage and for CS alike
        {**over, "metric": "coverage_95", "value": 99.0, "baseline_value": 97.0, "difference": 2.0,
         "better": metric_spec("coverage_95").is_better(99.0, 97.0)},
        {**over, "metric": "cs_x", "value": 99.0, "baseline_value": 97.0, "difference": 2.0,
         "better": metric_spec("cs_x").is_better(99.0, 97.0)},
        {**over, "metric": "ade", "value": 0.5, "baseline_value": 0.6, "difference": -0.1, "lo": -0.2, "hi": 0.1,
         "excludes_zero": False, "better": True},
    ]
    text = render_baseline(rows)
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("dataset"))
    assert header.split() == ["dataset", "predictor", "metric", "value", "base", "difference", "95", "%",
                              "interval", "verdict"]
    assert next(line for line in lines if " coverage_95 " in line).endswith("worse")
    assert next(line for line in lines if " cs_x " in line).endswith("worse")
    assert next(line for line in lines if " ade " in line).endswith("unclear")


def test_saved_baseline_rows_agree_with_the_metric_table(saved_leaderboard: Path) -> None:
    rows = read_leaderboard(saved_leaderboard.with_suffix(".baseline.csv"))
    assert rows
    for r in rows:
        assert r["better"] == metric_spec(r["metric"]).is_better(r["value"], r["baseline_value"])
