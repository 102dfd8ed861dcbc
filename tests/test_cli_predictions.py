"""The command line of users' own model outputs: export-windows, score, compare --predictions."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import cli

pytestmark = pytest.mark.slow


def test_export_score_and_compare_with_predictions(data_dir, tmp_path):
    runner = CliRunner()
    common = ["--datasets", "eth", "--data-dir", str(data_dir)]
    windows = tmp_path / "windows.npz"
    done = runner.invoke(cli.app, ["export-windows", *common, "--out", str(windows)])
    assert done.exit_code == 0, done.output
    assert "99 test windows written" in done.output
    with np.load(windows) as w:
        obs, dt = w["obs"], float(w["dt"])
        velocity = (obs[:, -1] - obs[:, -2]) / dt
        mean = obs[:, -1][:, None] + velocity[:, None] * (dt * np.arange(1, 13))[None, :, None]
        np.savez(tmp_path / "mine.npz", window_id=w["window_id"], mean=mean, fingerprint=w["fingerprint"])

    out = tmp_path / "score.csv"
    done = runner.invoke(cli.app, ["score", str(tmp_path / "mine.npz"), "--name", "mine", *common, "--out", str(out),
                                   "--bootstrap", "50", "--backend", "inline", "--quiet"])
    assert done.exit_code == 0, done.output
    assert set(pd.read_csv(out)["predictor"]) == {"mine"}

    out = tmp_path / "compare.csv"
    done = runner.invoke(cli.app, ["compare", "--predictors", "cv", "--predictions", f"mine={tmp_path / 'mine.npz'}",
                                   *common, "--out", str(out), "--bootstrap", "50", "--backend", "inline", "--quiet"])
    assert done.exit_code == 0, done.output
    table = pd.read_csv(out).set_index(["dataset", "predictor"])
    assert np.isclose(table.loc[("eth", "mine"), "ade"], table.loc[("eth", "cv"), "ade"], rtol=1e-12)

    done = runner.invoke(cli.app, ["score", str(tmp_path / "mine.npz"), "--name", "mine", "--datasets", "eth",
                                   "--protocol", "loo", "--data-dir", str(data_dir), "--out", str(out)])
    assert done.exit_code == 2  # a usage mistake: windows exported for another split
    assert done.output.count("\n") == 1 and "fingerprint" in done.output
