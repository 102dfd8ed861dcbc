"""The command line's view of results: show, report, --format, one-line errors, check, predictors, data info."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

import cli
from toolkit.data.synthetic import write_synthetic_data

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(cli.app, [str(a) for a in args])


def errors(result) -> list[str]:
    text = result.stderr if result.stderr_bytes is not None else result.output
    return [line for line in text.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def compared(tmp_path_factory, data_dir: Path):
    """compare through the command line once: cv, kalman-cv and gp-time on ETH, quick, with a baseline."""
    out = tmp_path_factory.mktemp("cli_view") / "lb.csv"
    res = invoke("compare", "--datasets", "eth", "--predictors", "cv,kalman-cv,gp-time", "--quick", "--data-dir",
                 data_dir, "--out", out, "--backend", "inline", "--bootstrap", "100", "--baseline", "cv", "--quiet")
    assert res.exit_code == 0, res.output
    return out, res.stdout


def test_show_reprints_compares_table_from_the_csv(compared) -> None:
    out, printed = compared
    res = invoke("show", out)
    assert res.exit_code == 0, res.output
    assert res.stdout.strip() and printed.startswith(res.stdout.rstrip("\n"))
    assert "leaderboard written to" not in res.stdout


def test_default_table_of_a_real_leaderboard_fits_100_columns(compared) -> None:
    _, printed = compared
    tables = printed.split("\nleaderboard written to")[0]  # then the file paths, as long as they are
    widest = max(len(line) for line in tables.splitlines())
    assert widest <= 100, tables
    header = next(line for line in printed.splitlines() if line.startswith("predictor"))
    assert header.split()[:8] == ["predictor", "n", "ade", "fde", "coverage_95", "nll", "energy", "mace_2d"]
    # then the scene metrics (the windows carry neighbours), in the same table or the next one that fits
    headers = " ".join(line for line in tables.splitlines() if line.startswith("predictor")).split()
    assert set(headers) >= {"col_ii", "col_i", "jade_20", "jfde_20"}
    assert "paired differences to cv" in printed and " verdict" in printed


@pytest.mark.parametrize("fmt,needle", [("markdown", "| predictor | n |"), ("latex", "\\toprule"),
                                        ("csv", "dataset,protocol,predictor,n_windows"), ("json", '"predictor": ')])
def test_show_formats_and_options(compared, fmt: str, needle: str) -> None:
    out, _ = compared
    res = invoke("show", out, "--format", fmt, "--metrics", "ade,nll", "--intervals")
    assert res.exit_code == 0, res.output
    assert needle in res.stdout and "ade" in res.stdout and "coverage_95" not in res.stdout


def test_report_command_writes_a_self_contained_page(compared, tmp_path: Path) -> None:
    out, _ = compared
    html = tmp_path / "page.html"
    res = invoke("report", out, "--out", html, "--figure-format", "png", "--no-figures")
    assert res.exit_code == 0, res.output
    text = html.read_text()
    assert 'id="table-eth-within"' in text and "<script src" not in text


def _bad(tmp_path: Path, data_dir: Path) -> list[tuple[list[str], str]]:
    csv = str(tmp_path / "lb.csv")
    run = ["compare", "--data-dir", str(data_dir), "--datasets", "eth", "--predictors", "cv"]
    return [
        (run + ["--out", csv, "--pred-len", "0"], "--pred-len must be at least 1"),
        (run + ["--out", csv, "--obs-len", "1"], "--obs-len must be at least 2"),
        (run + ["--out", csv, "--stride", "0"], "--stride must be at least 1"),
        (run + ["--out", "/sys/lb.csv"], "is not writable"),
        (run + ["--out", str(tmp_path)], "is a directory"),
        (run + ["--out", csv, "--dropout", "1.5"], "--dropout must be a probability"),
        (run + ["--out", csv, "--mc-samples", "0"], "--mc-samples must be at least 2"),
        (run + ["--out", csv, "--seeds", "0,-1"], "--seeds must be integers"),
        (run + ["--out", csv, "--backend", "dask", "--scheduler", "notanaddress"], "not an address like tcp://"),
        (run + ["--out", csv, "--protocol", "withn"], "did you mean 'within'"),
        (run + ["--out", csv, "--predictors", "kalmn-cv"], "did you mean 'kalman-cv'"),
        (run + ["--out", csv, "--datasets", "ethh"], "did you mean 'eth'"),
        (run + ["--out", csv, "--format", "markdwn"], "did you mean 'markdown'"),
        (run + ["--out", csv, "--metrics", "coverag_95"], "did you mean 'coverage_95'"),
        (run + ["--out", csv, "--html", str(tmp_path / "r.txt")], "must end in .html"),
        (run + ["--out", csv, "--pred-len", "abc"], "--pred-len"),
        (run + ["--out", csv, "--bogus"], "No such option"),
        (["sweep", "--param", "dropout", "--values", "1.5", "--out", csv], "--values for dropout"),
        (["plot", csv, "--kind", "relability"], "did you mean 'reliability'"),
        (["plot", csv, "--figure-format", "pgn"], "did you mean 'png'"),
        (["report", csv, "--out", str(tmp_path / "r.txt")], "must end in .html"),
        (["check", "kalmn-cv"], "did you mean 'kalman-cv'"),
        (run + ["--out", csv, "--device", "gpu"], "did you mean 'cpu'"),
        (run + ["--out", csv, "--batch-size", "0"], "--batch-size must be at least 1"),
        (["sweep", "--param", "batch_size", "--values", "0,32", "--out", csv], "--values for batch_size"),
    ] + ([] if _has_gpu() else [
        (run + ["--out", csv, "--device", "cuda"], "sees no GPU"),
        (["sweep", "--param", "dropout", "--device", "cuda", "--out", csv], "sees no GPU"),
        (["reproduce", "--device", "cuda", "--out-dir", str(tmp_path / "rep")], "sees no GPU"),
    ])


def _has_gpu() -> bool:
    return torch.cuda.is_available()


def test_every_bad_option_is_one_line_exit_2_before_any_work(tmp_path: Path, data_dir: Path) -> None:
    for args, needle in _bad(tmp_path, data_dir):
        res = invoke(*args)
        lines = errors(res)
        assert res.exit_code == 2, (args, res.output)
        assert len(lines) == 1 and needle in lines[0], (args, lines)
        assert res.exception is None or isinstance(res.exception, SystemExit), (args, res.exception)
        assert not (tmp_path / "lb.runs").exists(), args  # no job ever started


def test_missing_results_are_one_line_exit_1(tmp_path: Path) -> None:
    for command in ("show", "report", "plot"):
        res = invoke(command, tmp_path / "nothing.csv")
        assert res.exit_code == 1 and len(errors(res)) == 1 and "no " in errors(res)[0], (command, res.output)


def test_protocols_are_case_insensitive_and_help_and_version(tmp_path: Path) -> None:
    data = write_synthetic_data(tmp_path / "data", n_agents=6, n_steps=40, seed=1)
    res = invoke("compare", "--protocol", "LOO", "--datasets", "eth", "--predictors", "cv", "--data-dir", data,
                 "--out", tmp_path / "lb.csv", "--backend", "inline", "--bootstrap", "0", "--quiet")
    assert res.exit_code == 0, res.output
    assert "eth · loo" in res.stdout
    assert invoke("-h").exit_code == 0 and "compare" in invoke("-h").stdout
    assert invoke("compare", "-h").exit_code == 0
    version = invoke("--version")
    assert version.exit_code == 0 and version.stdout.startswith("traj-toolkit ")
    assert "--datasets" in invoke("plot", "-h").stdout and "--dataset " not in invoke("plot", "-h").stdout


def test_data_info_exits_1_on_a_mismatching_copy(tmp_path: Path) -> None:
    data = write_synthetic_data(tmp_path / "data", n_agents=4, n_steps=30, seed=0)
    res = invoke("data", "info", "--data-dir", data)
    assert res.exit_code == 1
    assert any("differ from the public copies" in line and "data download" in line for line in errors(res))


def test_data_info_prints_each_scenes_median_speed_at_its_step(tmp_path: Path) -> None:
    import numpy as np

    from toolkit.data.scenes import SCENES

    data = write_synthetic_data(tmp_path / "data", n_agents=4, n_steps=30, seed=0)
    # ETH walks five times as far per step as written
    eth = data / "all_data" / "biwi_eth.txt"
    rows = np.loadtxt(eth)
    rows[:, 2:] *= 5.0
    np.savetxt(eth, rows, delimiter="\t", fmt="%.6f")
    res = invoke("data", "info", "--data-dir", data)
    lines = {line.split()[0]: line for line in res.stdout.splitlines() if line.startswith("  ") and "m/s" in line}
    assert list(lines) == list(SCENES)
    for name, line in lines.items():
        steps = []
        for stem in SCENES[name].all_files:
            rows = np.loadtxt(data / "all_data" / f"{stem}.txt")
            for ped in np.unique(rows[:, 1]):
                track = rows[rows[:, 1] == ped]
                steps.append(np.linalg.norm(np.diff(track[np.argsort(track[:, 0]), 2:], axis=0), axis=1))
        median = float(np.median(np.concatenate(steps)))
        assert f"{median / 0.4:.2f} m/s" in line and f"median step {median:.3f} m at dt 0.4 s" in line, line
    speeds = {name: float(line.split()[1]) for name, line in lines.items()}
    assert speeds["eth"] > 2 * max(v for k, v in speeds.items() if k != "eth")  # synthetic speeds: 0.8-1.6 m/s


PLUGIN = '''
import numpy as np
from toolkit import BasePredictor, Forecast, register_predictor


@register_predictor("stand-still-ok", description="Stays at the last observed position")
class StandStill(BasePredictor):
    probabilistic = True

    def __init__(self, sigma: float = 1.0):
        self.sigma = sigma

    def _predict(self, obs, horizon, seed):
        mean = np.repeat(obs.obs[:, -1:], horizon, axis=1)
        return Forecast(mean=mean, cov=np.broadcast_to(self.sigma**2 * np.eye(2), mean.shape[:2] + (2, 2)).copy())


@register_predictor("one-step-too-many", description="Forecasts a step more than asked")
class TooLong(StandStill):
    def _predict(self, obs, horizon, seed):
        return super()._predict(obs, horizon + 1, seed)
'''


def test_check_runs_the_conformance_suite_with_a_readable_report(tmp_path: Path) -> None:
    plugin = tmp_path / "check_plugin.py"
    plugin.write_text(PLUGIN)
    good = invoke("check", "--plugin", plugin, "stand-still-ok")
    assert good.exit_code == 0, good.output
    assert good.stdout.splitlines()[0].startswith("stand-still-ok: ") and " FAIL " not in good.stdout
    bad = invoke("check", "--plugin", plugin, "one-step-too-many")
    assert bad.exit_code == 1
    lines = bad.stdout.splitlines()
    assert any(line.startswith("  FAIL  shapes_and_horizon") for line in lines)
    assert lines[-1].startswith("cause of the first failure (") and bad.stdout.count("(24, 13, 2)") == 2


@pytest.mark.slow
def test_predictors_lists_every_declared_name_without_importing_torch() -> None:
    """What keeps ``predictors`` fast: nothing heavy is imported (its time is measured by bench/startup.py)."""
    code = ("import sys, runpy; sys.argv = ['cli.py', 'predictors']\n"
            "try:\n    runpy.run_path('cli.py', run_name='__main__')\nexcept SystemExit:\n    pass\n"
            "heavy = ('torch', 'sklearn', 'filterpy', 'scipy', 'numpy')\n"
            "print('heavy:', sorted(m for m in heavy if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                         env={**os.environ, "TRAJ_QUIET": "1"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-1] == "heavy: []"
    listing = res.stdout.split("\n\n")[0]  # the predictors, before the named sets
    names = {line.split()[0] for line in listing.splitlines()}
    assert {"cv", "kalman-cv", "gp-time", "lstm", "lstm-mc", "cnn-lstm-mc"} <= names


def test_a_failed_download_says_what_to_do_next(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("TRAJ_DATA_URL", f"file://{tmp_path}/no-mirror/{{path}}")
    res = invoke("data", "download", "--data-dir", tmp_path / "data", "--quiet")
    lines = errors(res)
    assert res.exit_code == 1 and len(lines) == 1
    assert "could not fetch" in lines[0] and "run the command again" in lines[0] and "TRAJ_DATA_URL" in lines[0]
