"""The command line's options as ``-h`` shows them and as parsing checks them: choices, flags, numbers, start-up."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.main import get_command
from typer.testing import CliRunner

import cli
from toolkit.data.protocols import CARD_PROTOCOL, PROTOCOLS
from toolkit.predictors.recalibration import METHODS
from toolkit.reporting.figures import FIGURE_KINDS
from toolkit.reporting.view import FORMATS
from toolkit.runs.runner import BACKENDS

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(cli.app, [str(a) for a in args], env={"COLUMNS": "200", "TRAJ_QUIET": "1"})


def error_lines(result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.strip()]


def command_paths() -> list[list[str]]:
    """Every command and group of the command line, as the words that name it (``[]``: the top level)."""
    paths: list[list[str]] = []

    def walk(command, path: list[str]) -> None:
        paths.append(path)
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, [*path, name])

    walk(get_command(cli.app), [])
    return paths


def test_compare_help_lists_the_choices_of_fixed_options() -> None:
    res = invoke("compare", "-h")
    assert res.exit_code == 0, res.output
    text = res.stdout
    for choices in ((*PROTOCOLS, CARD_PROTOCOL), BACKENDS, FORMATS, METHODS):
        assert "|".join(choices) in text, choices
    assert "[split]" in text  # bracketed text of a help is shown, not read as markup
    assert "|".join(FIGURE_KINDS) in invoke("plot", "-h").stdout


@pytest.mark.parametrize("path", command_paths(), ids=lambda p: " ".join(p) or "top")
def test_no_flag_shows_a_value_placeholder(path: list[str]) -> None:
    res = invoke(*path, "-h")
    assert res.exit_code == 0, res.output
    assert "Usage:" in res.stdout and "<bool>" not in res.stdout


def test_help_texts_speak_only_of_their_own_command() -> None:
    """No help text describes what an option means for another command, or a fixed step that --dt changes."""
    for path in command_paths():
        text = " ".join(invoke(*path, "-h").stdout.split())
        for other in ("for plot", "for reproduce", "for data synthetic", "unless a sweep", "0.4 s each"):
            assert other not in text, (path, other)


def test_each_commands_force_says_what_it_replaces() -> None:
    """Two options of one name but different meaning each keep their own help (one annotation must not
    silently replace the other)."""
    def force_help(*path: str) -> str:
        option = invoke(*path, "-h").stdout.split("\n  --force", 1)[1]  # the option's entry, not a mention
        return " ".join(option.split())[:120]

    for path in (["compare"], ["sweep"], ["score"]):
        assert "leaderboard" in force_help(*path), path
    assert "data files" in force_help("data", "synthetic")


@pytest.mark.parametrize("args", [
    ["compare", "--job-timeout", "nan"],
    ["compare", "--job-timeout", "inf"],
    ["compare", "--dt", "inf"],
    ["compare", "--dt", "nan"],
    ["compare", "--dropout", "nan"],
    ["compare", "--fps", "-inf"],
    ["sweep", "--param", "dropout", "--job-timeout", "nan"],
    ["export-windows", "--out", "w.npz", "--dt", "inf"],
    ["sweep", "--param", "mc_samples", "--values", "2,nan"],
], ids=" ".join)
def test_non_finite_numbers_are_one_line_exit_2(args: list[str], tmp_path: Path) -> None:
    res = invoke(*args, "--data-dir", tmp_path / "nowhere")
    lines = error_lines(res)
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and "must be a finite number" in lines[0], lines
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception


@pytest.mark.parametrize(("args", "message"), [
    (["compare", "--dt", "-1"], "--dt must be a positive finite number of seconds, got -1.0"),
    (["compare", "--fps", "0"], "--fps must be a positive finite number of frames per second, got 0.0"),
    (["compare", "--job-timeout", "-1"], "--job-timeout must be a positive finite number of seconds, got -1"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else "")
def test_out_of_range_numbers_name_their_option_exit_2(args: list[str], message: str, tmp_path: Path) -> None:
    """A bad --dt is blamed on --dt (not on the first data file read on that clock), before any work."""
    res = invoke(*args, "--data-dir", tmp_path / "nowhere", "--out", tmp_path / "lb.csv")
    assert res.exit_code == 2, res.output
    assert error_lines(res) == [f"error: {message}"], res.output


def test_the_library_refuses_non_finite_numbers_before_any_work(tmp_path: Path) -> None:
    from toolkit.errors import ConfigError
    from toolkit.experiments.compare import CompareConfig, run_compare
    from toolkit.runs.runner import RunOptions

    for kw in ({"dt": float("inf")}, {"dt": float("nan")}, {"fps": float("inf")}, {"fps": -1.0}):
        with pytest.raises(ConfigError, match=rf"^--{next(iter(kw))} must be a positive finite number"):
            CompareConfig(datasets=["eth"], **kw)
    for timeout in (float("nan"), float("inf"), 0.0):
        with pytest.raises(ConfigError, match="^--job-timeout must be a positive finite number of seconds"):
            RunOptions(timeout=timeout).check()
    # checked before the jobs are planned: no data directory is read
    config = CompareConfig(datasets=["eth"], predictors=["cv"], data_dir=tmp_path / "nowhere")
    with pytest.raises(ConfigError, match="^--job-timeout"):
        run_compare(config, out=tmp_path / "lb.csv", run=RunOptions(timeout=float("inf")))


@pytest.mark.parametrize(("window", "hint"), [("-1", ""), ("1.5", ""), ("wrongg", " (did you mean 'wrong'?)")])
def test_plot_window_that_is_no_window_is_named_before_any_results_are_read(window, hint, tmp_path: Path) -> None:
    """--window -1 was answered with "no probabilistic forecasts" (every predictor skipped)."""
    res = invoke("plot", tmp_path / "absent.csv", "--kind", "window", f"--window={window}")
    assert res.exit_code == 2, res.output
    assert error_lines(res) == [f"error: --window must be uncertain, wrong, first or a test-window index (a whole "
                                f"number >= 0), got {window!r}{hint}"], res.output


def test_plot_window_index_is_read_as_a_number() -> None:
    from toolkit.reporting.figures import check_window_choice

    assert [check_window_choice(w) for w in (" 3", "03", 7, "first")] == ["3", "3", "7", "first"]


def test_unknown_choice_names_the_closest_and_every_choice(tmp_path: Path) -> None:
    res = invoke("compare", "--backend", "dsak", "--out", tmp_path / "lb.csv")
    lines = error_lines(res)
    assert res.exit_code == 2 and len(lines) == 1
    assert "did you mean 'dask'" in lines[0] and "known: local, dask, inline" in lines[0], lines


def test_sort_error_offers_sort_keys_only(tmp_path: Path) -> None:
    res = invoke("compare", "--sort", "al", "--out", tmp_path / "lb.csv", "--data-dir", tmp_path)
    lines = error_lines(res)
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert "--sort" in lines[0] and "known: ade, fde" in lines[0] and "'all'" not in lines[0], lines
    metrics = invoke("compare", "--metrics", "ad", "--out", tmp_path / "lb.csv", "--data-dir", tmp_path)
    assert "known: 'all' or ade" in error_lines(metrics)[0]  # --metrics does take all


def test_import_cli_leaves_heavy_modules_out() -> None:
    code = ("import sys, cli\n"
            "print(sorted(m for m in ('torch', 'scipy', 'sklearn', 'toolkit.metrics') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                         env={**os.environ, "TRAJ_QUIET": "1"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_lazy_package_names_are_the_modules_objects() -> None:
    code = ("import sys, toolkit\n"
            "assert 'toolkit.forecast' not in sys.modules\n"
            "from toolkit import Forecast, ConfigError, register_predictor\n"
            "from toolkit.forecast import Forecast as F\n"
            "from toolkit.predictors.registry import register_predictor as r\n"
            "assert Forecast is F and register_predictor is r and toolkit.ConfigError is ConfigError\n"
            "print(sorted(set(toolkit.__all__) - set(dir(toolkit))))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
