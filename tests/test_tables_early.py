"""compare shows each dataset's table as soon as its jobs are done, with the final leaderboard's values."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from typer.testing import CliRunner

import cli
from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.reporting.view import ViewOptions
from toolkit.results.aggregate import AggregateOptions
from toolkit.runs.runner import RunOptions

runner = CliRunner()


@pytest.fixture(scope="module")
def small_data(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("walkers"), n_agents=30, n_steps=60, seed=5)


@pytest.mark.slow
def test_each_dataset_table_arrives_once_its_jobs_are_done_with_the_final_values(small_data, tmp_path):
    arrived: list[str] = []
    tables: list[tuple[int, list[dict]]] = []
    run = RunOptions(backend="inline", progress=False, on_record=lambda rec: arrived.append(rec.key))
    config = CompareConfig(datasets=["eth", "zara1"], predictors=["cv", "kalman-cv"], data_dir=small_data)
    output = run_compare(config, out=tmp_path / "lb.csv", run=run, aggregate=AggregateOptions(n_resamples=200),
                         on_table=lambda rows: tables.append((len(arrived), rows)))
    assert [{r["dataset"] for r in rows} for _, rows in tables] in ([{"eth"}, {"zara1"}], [{"zara1"}, {"eth"}])
    assert len(arrived) == 4
    assert tables[0][0] < 4  # the first table came while a job of the other dataset was still to run
    final = {(r["dataset"], r["predictor"]): r for r in output.rows}
    for _, rows in tables:
        assert {r["predictor"] for r in rows} == {"cv", "kalman-cv"}
        for row in rows:
            whole = final[(row["dataset"], row["predictor"])]
            for metric in ("ade", "fde", "nll", "coverage_95", "cs_x"):
                assert row[metric] == whole[metric]  # the same values, bit for bit
            assert row["ade_lo"] is None and whole["ade_lo"] is not None  # intervals only at the end


def test_early_tables_only_for_a_terminal_and_the_plain_table_without_intervals(monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr("sys.stdout", Terminal())
    assert cli._tables_while_running(ViewOptions())
    assert not cli._tables_while_running(ViewOptions(intervals=True))
    assert not cli._tables_while_running(ViewOptions(fmt="markdown"))
    monkeypatch.setattr("sys.stdout", io.StringIO())  # a pipe or a file
    assert not cli._tables_while_running(ViewOptions())


@pytest.mark.slow
def test_the_cli_prints_each_dataset_table_once_then_the_mean(small_data, tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "_tables_while_running", lambda view: True)
    result = runner.invoke(cli.app, ["compare", "--datasets", "eth,zara1", "--data-dir", str(small_data),
                                     "--predictors", "cv,kalman-cv", "--backend", "inline", "--bootstrap", "0",
                                     "--quiet", "--out", str(tmp_path / "lb.csv")], env={"TRAJ_QUIET": "1"})
    assert result.exit_code == 0, result.output
    text = result.output
    titles = [line.split(" (")[0] for line in text.splitlines() if " · " in line and "(1/" in line]
    assert sorted(titles[:2]) == ["eth · within", "zara1 · within"], text  # each shown once, the mean last
    assert len(titles) == 3 and titles[2].startswith("mean over datasets"), text
    assert text.count("average displacement error") == 1  # one legend, under the last table
    assert text.index("average displacement error") > text.index("mean over datasets")


@pytest.mark.slow
def test_rows_are_summarised_with_their_intervals_as_their_jobs_end_and_not_again(small_data, tmp_path,
                                                                                    monkeypatch):
    # each row (its bootstrap intervals too) is made once its last job has a record, while other jobs run; the
    # end of the run takes it: the same leaderboard as summarising every row at the end
    from toolkit.results import aggregate

    options = AggregateOptions(n_resamples=200)
    config = CompareConfig(datasets=["eth", "zara1"], predictors=["cv", "kalman-cv"], data_dir=small_data,
                           seeds=[0, 1])
    summarised: list[tuple[str, int]] = []
    arrived: list[str] = []
    real = aggregate._summarise

    def counting(jobs, opts):
        if opts.n_resamples:
            summarised.append((jobs[0].dataset + "/" + jobs[0].predictor, len(arrived)))
        return real(jobs, opts)

    monkeypatch.setattr(aggregate, "_summarise", counting)
    run = RunOptions(backend="inline", progress=False, on_record=lambda rec: arrived.append(rec.key))
    output = run_compare(config, out=tmp_path / "lb.csv", run=run, aggregate=options)
    assert sorted(name for name, _ in summarised) == ["eth/cv", "eth/kalman-cv", "zara1/cv", "zara1/kalman-cv"]
    assert min(at for _, at in summarised) < len(arrived)  # a row was made before the last job ended
    monkeypatch.setattr("toolkit.experiments.compare.GroupsAsTheyComplete.take", lambda *a: None)
    again = run_compare(config, out=tmp_path / "again.csv", run=RunOptions(backend="inline", progress=False,
                                                                           fresh=True), aggregate=options)
    differ = {k for a, b in zip(again.rows, output.rows) for k in a if a[k] != b[k]}
    assert len(again.rows) == len(output.rows) and differ <= {"fit_seconds", "predict_seconds", "created_at"}, differ
