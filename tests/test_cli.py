"""The command line end to end: real ETH data, the CSV against the printed table, bad input."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from toolkit.results.leaderboard import leaderboard_columns

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, cwd: Path = ROOT, env: dict | None = None) -> subprocess.CompletedProcess:
    full_env = {**os.environ, "TRAJ_QUIET": "1", **(env or {})}
    return subprocess.run(
        [sys.executable, str(ROOT / "cli.py"), *args],
        cwd=cwd, capture_output=True, text=True, env=full_env, timeout=600,
    )


def parse_printed(stdout: str) -> dict[tuple[str, str], dict[str, str]]:
    """Rows of the printed tables keyed by (dataset, predictor): cells by header, best marks removed."""
    out: dict[tuple[str, str], dict[str, str]] = {}
    lines = stdout.splitlines()
    for i, line in enumerate(lines):
        if not line.startswith("predictor ") or i == 0:
            continue
        title = lines[i - 1].split(" · ")
        dataset = "mean" if title[0] == "mean over datasets" else title[0]
        headers = line.split()
        for row in lines[i + 2:]:
            if not row.strip():
                break
            if row.startswith(" "):  # the interval line under a row
                continue
            cells = row.split()
            out[(dataset, cells[0])] = {h: c.rstrip("*") for h, c in zip(headers, cells)}
    return out


@pytest.mark.slow
def test_compare_on_real_eth_matches_printed_table(tmp_path: Path, data_dir: Path) -> None:
    out = tmp_path / "lb.csv"
    res = run_cli("compare", "--datasets", "eth", "--predictors", "cv", "--data-dir", str(data_dir),
                  "--out", str(out), "--quick")
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    df = pd.read_csv(out)
    assert list(df.columns) == leaderboard_columns()
    assert set(df["dataset"]) == {"eth", "mean"}
    printed = parse_printed(res.stdout)
    for _, row in df.iterrows():
        shown = printed[(row["dataset"], row["predictor"])]
        assert int(shown["n"]) == row["n_windows"]
        assert shown["ade"] == f"{row['ade']:.3f}"
        assert shown["fde"] == f"{row['fde']:.3f}"
    eth = df[df["dataset"] == "eth"].iloc[0]
    assert eth["n_windows"] == 99  # the ETH val part, 8 + 12 steps, stride 1
    assert eth["protocol"] == "within" and eth["status"] == "ok"
    # deterministic predictor: probabilistic columns empty, never zero
    assert pd.isna(eth["cs_x"]) and pd.isna(eth["cs_y"]) and pd.isna(eth["coverage_95"])
    assert json.loads(eth["params"]) == {"n_velocity": 1}
    assert 0.5 < eth["ade"] < 1.5


@pytest.mark.slow
def test_random_protocol_is_flagged_leaky(tmp_path: Path, data_dir: Path) -> None:
    out = tmp_path / "lb.csv"
    res = run_cli("compare", "--datasets", "zara1", "--predictors", "cv", "--protocol", "random",
                  "--data-dir", str(data_dir), "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "LEAKY" in res.stdout
    df = pd.read_csv(out)
    assert df["leaky"].all()


def cvm_repository_scores(path: Path) -> tuple[int, float, float]:
    """Windows, ADE and FDE of constant velocity by the constant-velocity repository's evaluation, re-typed.

    Its rule (Schöller et al., ``ped_dataset.py``): each pedestrian's positions
    in frame order; a window of up to 20 positions starts at every position
    and is kept with at least 10; 8 observed; errors over the future steps
    the window has.
    """
    rows = np.loadtxt(path)
    ade, fde = [], []
    for ped in np.unique(rows[:, 1]):
        mine = rows[rows[:, 1] == ped]
        pos = mine[np.argsort(mine[:, 0], kind="stable"), 2:4]
        for start in range(len(pos)):
            window = pos[start:start + 20]
            if len(window) < 10:
                continue
            obs, future = window[:8], window[8:]
            guess = obs[-1] + (obs[-1] - obs[-2]) * np.arange(1, len(future) + 1)[:, None]
            error = np.linalg.norm(guess - future, axis=1)
            ade.append(error.mean())
            fde.append(error[-1])
    return len(ade), float(np.mean(ade)), float(np.mean(fde))


@pytest.mark.slow
def test_windows_cvm_gives_the_constant_velocity_repository_numbers(tmp_path: Path, data_dir: Path) -> None:
    out = tmp_path / "lb.csv"
    res = run_cli("compare", "--datasets", "hotel", "--predictors", "cv", "--protocol", "loo", "--windows", "cvm",
                  "--backend", "inline", "--data-dir", str(data_dir), "--out", str(out))
    assert res.returncode == 0, res.stderr
    df = pd.read_csv(out)
    assert list(df.columns) == leaderboard_columns(["windows"])
    hotel = df[df["dataset"] == "hotel"].iloc[0]
    assert hotel["windows"] == "cvm" and hotel["status"] == "ok"
    n, ade, fde = cvm_repository_scores(data_dir / "all_data" / "biwi_hotel.txt")
    assert hotel["n_windows"] == n
    assert hotel["ade"] == pytest.approx(ade, abs=1e-9) and hotel["fde"] == pytest.approx(fde, abs=1e-9)


@pytest.mark.parametrize(("args", "needle"), [
    (["--windows", "cvm", "--protocol", "within"], "applies to the loo protocol"),
    (["--windows", "cvn", "--protocol", "loo"], "sgan, trajectron, cvm"),
])
def test_windows_option_errors_are_one_line(args: list[str], needle: str, data_dir: Path, tmp_path: Path) -> None:
    res = run_cli("compare", "--datasets", "hotel", "--predictors", "cv", *args, "--data-dir", str(data_dir),
                  "--out", str(tmp_path / "x.csv"))
    _assert_one_line_error(res, needle)
    assert not (tmp_path / "x.csv").exists()


def test_predictors_lists_names_and_kinds() -> None:
    res = run_cli("predictors")
    assert res.returncode == 0, res.stderr
    line = next(row for row in res.stdout.splitlines() if row.startswith("cv "))
    assert "deterministic" in line


def _assert_one_line_error(res: subprocess.CompletedProcess, *needles: str) -> None:
    assert res.returncode != 0
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout
    lines = [text for text in res.stderr.strip().splitlines() if text.strip()]
    assert len(lines) == 1, res.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_unknown_dataset(data_dir: Path, tmp_path: Path) -> None:
    res = run_cli("compare", "--datasets", "eth,atlantis", "--data-dir", str(data_dir),
                  "--out", str(tmp_path / "x.csv"))
    _assert_one_line_error(res, "atlantis")
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.slow
def test_unknown_protocol(data_dir: Path, tmp_path: Path) -> None:
    res = run_cli("compare", "--protocol", "sideways", "--data-dir", str(data_dir), "--out", str(tmp_path / "x.csv"))
    _assert_one_line_error(res, "sideways")


@pytest.mark.slow
def test_unknown_predictor(data_dir: Path, tmp_path: Path) -> None:
    res = run_cli("compare", "--predictors", "cv,oracle9000", "--data-dir", str(data_dir),
                  "--out", str(tmp_path / "x.csv"))
    _assert_one_line_error(res, "oracle9000")


@pytest.mark.slow
def test_missing_data_directory(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    res = run_cli("compare", "--data-dir", str(missing), "--out", str(tmp_path / "x.csv"))
    _assert_one_line_error(res, str(missing), "data download")


@pytest.mark.slow
def test_missing_data_from_environment(tmp_path: Path) -> None:
    env = {"TRAJ_DATA_DIR": str(tmp_path / "empty")}
    res = run_cli("compare", "--out", str(tmp_path / "x.csv"), env=env)
    _assert_one_line_error(res, "TRAJ_DATA_DIR", "data download")


def test_plugin_failing_to_import(tmp_path: Path, data_dir: Path) -> None:
    bad = tmp_path / "broken_plugin.py"
    bad.write_text("import numpy\nraise RuntimeError('model weights not found')\n")
    res = run_cli("compare", "--plugin", str(bad), "--data-dir", str(data_dir), "--out", str(tmp_path / "x.csv"))
    _assert_one_line_error(res, "broken_plugin", "model weights not found")
    res = run_cli("predictors", "--plugin", "no_such_module_anywhere")
    _assert_one_line_error(res, "no_such_module_anywhere")


@pytest.mark.slow
def test_plugin_predictor_is_compared(tmp_path: Path, data_dir: Path) -> None:
    plugin = tmp_path / "my_plugin.py"
    plugin.write_text(
        "import numpy as np\n"
        "from toolkit import BasePredictor, Forecast, register_predictor\n"
        "@register_predictor('stand-still', description='Stays at the last observed position')\n"
        "class StandStill(BasePredictor):\n"
        "    probabilistic = True\n"
        "    def _predict(self, obs, horizon, seed):\n"
        "        mean = np.repeat(obs.obs[:, -1:], horizon, axis=1)\n"
        "        cov = np.broadcast_to(np.eye(2), mean.shape[:2] + (2, 2)).copy()\n"
        "        return Forecast(mean=mean, cov=cov)\n"
    )
    out = tmp_path / "lb.csv"
    res = run_cli("compare", "--plugin", str(plugin), "--predictors", "cv,stand-still", "--datasets", "eth",
                  "--data-dir", str(data_dir), "--out", str(out))
    assert res.returncode == 0, res.stderr
    df = pd.read_csv(out).set_index(["dataset", "predictor"])
    assert df.loc[("eth", "stand-still"), "ade"] > df.loc[("eth", "cv"), "ade"]
    assert 0 <= df.loc[("eth", "stand-still"), "cs_x"] <= 100


@pytest.mark.slow
def test_failing_predictor_does_not_lose_other_rows(tmp_path: Path, data_dir: Path) -> None:
    plugin = tmp_path / "crashy.py"
    plugin.write_text(
        "import numpy as np\n"
        "from toolkit import BasePredictor, Forecast, register_predictor\n"
        "@register_predictor('wrong-shape')\n"
        "class WrongShape(BasePredictor):\n"
        "    'Returns one step too few'\n"
        "    def _predict(self, obs, horizon, seed):\n"
        "        return Forecast(mean=np.zeros((len(obs), horizon - 1, 2)))\n"
        "@register_predictor('nan-maker')\n"
        "class NaNMaker(BasePredictor):\n"
        "    'Returns NaN'\n"
        "    def _predict(self, obs, horizon, seed):\n"
        "        return Forecast(mean=np.full((len(obs), horizon, 2), np.nan))\n"
        "@register_predictor('raiser')\n"
        "class Raiser(BasePredictor):\n"
        "    'Raises in fit'\n"
        "    def _fit(self, train, val):\n"
        "        raise MemoryError('out of patience')\n"
    )
    out = tmp_path / "lb.csv"
    res = run_cli("compare", "--plugin", str(plugin), "--predictors", "cv,wrong-shape,nan-maker,raiser",
                  "--datasets", "eth", "--data-dir", str(data_dir), "--out", str(out))
    assert res.returncode != 0
    assert "Traceback" not in res.stderr
    df = pd.read_csv(out).set_index(["dataset", "predictor"])
    assert df.loc[("eth", "cv"), "status"] == "ok"
    assert "shape" in df.loc[("eth", "wrong-shape"), "error"]
    assert "non-finite" in df.loc[("eth", "nan-maker"), "error"]
    assert "out of patience" in df.loc[("eth", "raiser"), "error"]
    assert ("mean", "raiser") not in df.index


def _copy_data(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


@pytest.mark.slow
@pytest.mark.parametrize(
    "bad_line, needle",
    [
        ("790.0\t1.0\t9.57\n", "expected 4 columns"),
        ("790.0\t1.0\tnine\t3.79\n", "not a number"),
        ("790.0\t1.0\tnan\t3.79\n", "non-finite"),
        ("780.0\t1.0\t8.46\t3.59\n", "duplicate row"),
    ],
)
def test_malformed_data_file(tmp_path: Path, data_dir: Path, bad_line: str, needle: str) -> None:
    copy = _copy_data(data_dir, tmp_path / "data")
    target = copy / "train" / "biwi_eth_train.txt"
    lines = target.read_text().splitlines(keepends=True)
    lines.insert(2, bad_line)  # becomes line 3
    target.write_text("".join(lines))
    out = tmp_path / "lb.csv"
    out.write_text("previous results\n")
    res = run_cli("compare", "--datasets", "eth", "--predictors", "cv", "--data-dir", str(copy), "--out", str(out))
    _assert_one_line_error(res, "biwi_eth_train.txt:3", needle)
    assert out.read_text() == "previous results\n"  # nothing already written is damaged
