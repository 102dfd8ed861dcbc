"""sweep, plot and reproduce end to end on a synthetic data directory with tiny budgets."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from toolkit.data.synthetic import write_synthetic_data
from toolkit.results.layout import RunDirectory
from toolkit.results.leaderboard import leaderboard_columns

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--epochs", "1", "--bootstrap", "50", "--quiet"]


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> dict[str, str]:
    root = tmp_path_factory.mktemp("experiments")
    data = write_synthetic_data(root / "data", n_agents=12, n_steps=60, seed=3)
    return {"data": str(data), "cache": str(root / "cache"), "root": str(root)}


def run_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "TRAJ_QUIET": "1"}
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *args], capture_output=True, text=True,
                          env=env, timeout=timeout)


def assert_real_png(path: Path) -> None:
    import matplotlib.image as mpimg

    assert path.is_file(), path
    img = mpimg.imread(path)
    assert img.shape[0] > 150 and img.shape[1] > 150, img.shape
    assert float(np.std(img[..., :3])) > 0.02, f"{path} looks blank"


def test_dropout_sweep_retrains_per_p_and_draws_figures(tmp_path: Path, synthetic) -> None:
    out = tmp_path / "sweep.csv"
    res = run_cli("sweep", "--param", "dropout", "--values", "0.2,0.4", "--predictors", "lstm,lstm-mc,cv",
                  "--datasets", "eth,zara1", "--data-dir", synthetic["data"], "--cache-dir", synthetic["cache"],
                  "--out", str(out), *TINY)
    assert res.returncode == 0, res.stderr
    df = pd.read_csv(out)
    assert list(df.columns) == leaderboard_columns(["sweep_param", "sweep_value"])
    assert set(df["sweep_param"]) == {"dropout"} and set(df["sweep_value"]) == {0.2, 0.4}
    rows = df[df["dataset"] != "mean"]
    assert len(rows) == 2 * 2 * 3
    # each p trains its own network; deterministic and MC variants share it
    for p in (0.2, 0.4):
        info = {r["predictor"]: json.loads(r["fit_info"]) for _, r in rows[(rows["sweep_value"] == p)
                                                                        & (rows["dataset"] == "eth")].iterrows()}
        assert info["lstm"]["cache_key"] == info["lstm-mc"]["cache_key"]
        assert json.loads(rows[(rows["sweep_value"] == p) & (rows["dataset"] == "eth")
                               & (rows["predictor"] == "lstm-mc")]["params"].iloc[0])["dropout"] == p
    keys = {json.loads(r["fit_info"])["cache_key"] for _, r in rows[rows["predictor"] == "lstm"].iterrows()}
    assert len(keys) == 4  # two datasets x two p
    assert pd.isna(rows[rows["predictor"] == "lstm"]["cs_x"]).all()
    assert rows[rows["predictor"] == "lstm-mc"]["cs_x"].notna().all()
    figs = out.parent / "sweep.figures"
    assert_real_png(figs / "sweep_dropout_ade_fde.png")
    assert_real_png(figs / "sweep_dropout_cs.png")
    assert_real_png(figs / "reliability_eth.png")


def test_cv_residual_sweep_under_loo_parses_booleans_and_trains_one_model_per_value(tmp_path: Path, synthetic) -> None:
    bad = run_cli("sweep", "--param", "cv_residual", "--values", "maybe", "--predictors", "lstm,cnn", "--protocol",
                  "loo", "--datasets", "zara1", "--data-dir", synthetic["data"], "--out", str(tmp_path / "bad.csv"),
                  *TINY)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == ["error: --values for cv_residual must be true or false, got 'maybe'"]
    assert list(tmp_path.iterdir()) == []  # refused before any work: no store, no CSV
    out = tmp_path / "sweep.csv"
    res = run_cli("sweep", "--param", "cv_residual", "--values", "false,true", "--predictors", "lstm",
                  "--protocol", "loo", "--datasets", "zara1", "--data-dir", synthetic["data"], "--cache-dir",
                  synthetic["cache"], "--out", str(out), *TINY)
    assert res.returncode == 0, res.stderr
    df = pd.read_csv(out)
    rows = df[df["dataset"] != "mean"]
    assert sorted(rows["sweep_value"].astype(str).str.lower()) == ["false", "true"]
    assert set(rows["protocol"]) == {"loo"}
    for _, r in rows.iterrows():
        assert json.loads(r["params"])["cv_residual"] is (str(r["sweep_value"]).lower() == "true")
    keys = {json.loads(r["fit_info"])["cache_key"] for _, r in rows.iterrows()}
    assert len(keys) == 2  # one trained network per value
    assert_real_png(out.parent / "sweep.figures" / "sweep_cv_residual_ade_fde.png")


def test_speed_norm_sweep_of_a_network_and_the_gp_reads_booleans_and_changes_their_forecasts(
        tmp_path: Path, synthetic) -> None:
    out = tmp_path / "sweep.csv"
    res = run_cli("sweep", "--param", "speed_norm", "--values", "false,true", "--predictors", "cnn-het,gp-regression",
                  "--datasets", "zara1", "--data-dir", synthetic["data"], "--cache-dir", synthetic["cache"],
                  "--out", str(out), *TINY)
    assert res.returncode == 0, res.stderr
    rows = pd.read_csv(out)
    rows = rows[rows["dataset"] != "mean"]
    assert len(rows) == 4
    for _, r in rows.iterrows():
        assert json.loads(r["params"])["speed_norm"] is (str(r["sweep_value"]).lower() == "true")
    for name in ("cnn-het", "gp-regression"):
        mine = rows[rows["predictor"] == name]
        assert mine["nll"].nunique() == 2, name  # the option changes the forecast
    keys = {json.loads(r["fit_info"])["cache_key"] for _, r in rows[rows["predictor"] == "cnn-het"].iterrows()}
    assert len(keys) == 2


def test_inference_only_dropout_sweep_shares_one_model(tmp_path: Path, synthetic) -> None:
    out = tmp_path / "inf.csv"
    res = run_cli("sweep", "--param", "dropout", "--values", "0.1,0.5", "--inference-only", "--predictors", "cnn-mc",
                  "--datasets", "eth", "--data-dir", synthetic["data"], "--cache-dir", synthetic["cache"],
                  "--out", str(out), "--no-figures", *TINY)
    assert res.returncode == 0, res.stderr
    df = pd.read_csv(out)
    rows = df[df["dataset"] == "eth"].set_index("sweep_value")
    keys = {json.loads(x)["cache_key"] for x in rows["fit_info"]}
    assert len(keys) == 1
    # a larger inference p spreads the samples more
    assert rows.loc[0.5, "sharpness"] > rows.loc[0.1, "sharpness"]


def test_horizon_sweep_changes_pred_len(tmp_path: Path, synthetic) -> None:
    out = tmp_path / "hor.csv"
    res = run_cli("sweep", "--param", "horizon", "--values", "3.2,4.8", "--predictors", "kalman-cv,cv",
                  "--datasets", "zara1", "--data-dir", synthetic["data"], "--out", str(out), *TINY)
    assert res.returncode == 0, res.stderr
    steps = pd.read_csv(RunDirectory(out).steps)
    kal = steps[(steps["predictor"] == "kalman-cv") & (steps["dataset"] == "zara1")]
    assert sorted(kal.groupby("sweep_value")["step"].max().tolist()) == [8, 12]
    df = pd.read_csv(out).set_index(["dataset", "predictor", "sweep_value"])
    assert df.loc[("zara1", "kalman-cv", 4.8), "fde"] > df.loc[("zara1", "kalman-cv", 3.2), "fde"]
    assert_real_png(out.parent / "hor.figures" / "sweep_horizon_cs.png")


def _cmdlines() -> list[str]:
    """The command lines of the processes living now (``/proc/<pid>/cmdline``)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                out.append((entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
            except OSError:  # ended meanwhile
                pass
    return out


def test_interrupted_sweep_resumes_without_recomputing(tmp_path: Path, synthetic) -> None:
    out = tmp_path / "resume.csv"
    args = [sys.executable, str(ROOT / "cli.py"), "sweep", "--param", "mc_samples", "--values", "5,10",
            "--predictors", "lstm-mc", "--datasets", "eth,zara1", "--data-dir", synthetic["data"],
            "--cache-dir", synthetic["cache"], "--out", str(out), "--jobs", "1", "--no-figures", *TINY]
    store = RunDirectory(out).store
    proc = subprocess.Popen(args, env={**os.environ, "TRAJ_QUIET": "1"}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        done = [json.loads(p.read_text())["spec"]["tag"]["sweep_value"] for p in store.glob("*.json")]
        if done.count(5) == 2:  # the first point is finished
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    # a kept worker leads a session of its own: it ends its group (and may write its record) once its runner is
    # gone; count the records when no process of this run is left
    while time.monotonic() < deadline and any(str(store) in line for line in _cmdlines()):
        time.sleep(0.05)
    finished = len(list(store.glob("*.json")))
    assert 2 <= finished < 4, "the interruption should land after the first point"
    res = subprocess.run(args, capture_output=True, text=True, env={**os.environ, "TRAJ_QUIET": "1"}, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"{4 - finished} job(s) computed, {finished} taken from the results store" in res.stdout
    df = pd.read_csv(out)
    assert set(df["sweep_value"]) == {5, 10} and (df["status"] == "ok").all()


def test_plot_draws_from_saved_results(tmp_path: Path, synthetic) -> None:
    out = tmp_path / "lb.csv"
    res = run_cli("compare", "--predictors", "kalman-cv,cnn-mc,cv", "--datasets", "eth", "--data-dir",
                  synthetic["data"], "--cache-dir", synthetic["cache"], "--out", str(out), *TINY)
    assert res.returncode == 0, res.stderr
    figs = tmp_path / "figs"
    res = run_cli("plot", str(out), "--kind", "window", "--predictors", "cnn-mc", "--window", "wrong",
                  "--out-dir", str(figs))
    assert res.returncode == 0, res.stderr
    assert_real_png(figs / "window_eth_cnn-mc_wrong.png")
    res = run_cli("plot", str(out), "--out-dir", str(figs))
    assert res.returncode == 0, res.stderr
    for name in ("covariance_eth.png", "reliability_eth.png", "window_eth_kalman-cv_uncertain.png"):
        assert_real_png(figs / name)
    # a window index that was not kept for figures, and a missing results file: one-line errors
    res = run_cli("plot", str(out), "--kind", "window", "--predictors", "cnn-mc", "--window", "99999")
    assert res.returncode != 0 and "Traceback" not in res.stderr and "not kept" in res.stderr
    res = run_cli("plot", str(tmp_path / "nothing.csv"))
    assert res.returncode != 0 and "Traceback" not in res.stderr and "no leaderboard" in res.stderr


def test_reproduce_writes_the_comparison_and_a_self_contained_report(tmp_path: Path, synthetic) -> None:
    out = tmp_path / "rep"
    res = run_cli("reproduce", "--data-dir", synthetic["data"], "--cache-dir", synthetic["cache"],
                  "--out-dir", str(out), "--predictors", "lstm,lstm-mc,cv", *TINY)
    assert res.returncode == 0, res.stderr
    assert "0.54" in res.stdout and "0.94" in res.stdout  # the paper's LSTM on ETH
    for protocol in ("random", "within"):
        df = pd.read_csv(out / f"table1_{protocol}.csv")
        assert set(df["predictor"]) == {"lstm", "lstm-mc", "cv"}
        assert df["leaky"].all() == (protocol == "random")
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 4
    md = (out / "report.md").read_text()
    assert "Under `random`" in md and "Under `within`" in md
    for line in md.splitlines():
        if line.startswith("!["):
            assert_real_png(out / line.split("(")[1].rstrip(")"))
