"""Runs under damage: huge values in the data, damaged records, concurrent runs, stray processes, a lost cluster.

Each test attacks one run with cheap predictors on synthetic data and checks
that every other row equals that of a clean run, that the damage is reported
in one line, and that the leaderboard is written.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from toolkit.data.synthetic import write_synthetic_data
from toolkit.errors import ConfigError
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.experiments.layout import RunDirectory
from toolkit.runs.runner import RunOptions

ROOT = Path(__file__).resolve().parents[1]
RUNNER_PLUGINS = str(ROOT / "tests" / "plugins" / "runner_plugins.py")
PROCESS_PLUGINS = str(ROOT / "tests" / "plugins" / "process_plugins.py")
VOLATILE = ["created_at", "fit_seconds", "predict_seconds"]
INLINE = RunOptions(backend="inline", progress=False)


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("synthetic"))


def _config(data_dir: Path, **kw) -> CompareConfig:
    base = dict(datasets=["eth", "zara1"], predictors=["cv", "kalman-cv"], data_dir=str(data_dir))
    base.update(kw)
    return CompareConfig(**base)


def _rows(csv: Path) -> pd.DataFrame:
    return pd.read_csv(csv).drop(columns=VOLATILE).set_index(["dataset", "predictor"]).sort_index()


def _same_rows(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a, b, check_dtype=False)


# ----------------------------------------------------------------- huge values
def test_a_huge_coordinate_fails_its_jobs_with_a_reason_and_the_rest_is_written(synthetic_dir, tmp_path):
    damaged = tmp_path / "data"
    for p in synthetic_dir.rglob("*.txt"):
        (damaged / p.relative_to(synthetic_dir)).parent.mkdir(parents=True, exist_ok=True)
        (damaged / p.relative_to(synthetic_dir)).write_bytes(p.read_bytes())
    test_file = damaged / "val" / "biwi_eth_val.txt"
    lines = test_file.read_text().splitlines()
    f, ped, _, y = lines[40].split("\t")
    lines[40] = "\t".join([f, ped, "1e300", y])
    test_file.write_text("\n".join(lines) + "\n")

    clean = run_compare(_config(synthetic_dir), out=tmp_path / "clean.csv", run=INLINE)
    assert clean.summary.failed == 0
    for attempt in range(2):  # and again on a rerun: nothing bad was stored
        res = run_compare(_config(damaged), out=tmp_path / "damaged.csv", run=INLINE)
        df = _rows(tmp_path / "damaged.csv")
        bad = df.loc[("eth", "kalman-cv")]
        assert bad["status"] == "failed" and pd.isna(bad["ade"])
        assert bad["error"].startswith("predictor 'kalman-cv': metric 'ade' is not finite") and "\n" not in bad["error"]
        # constant velocity never reads that early observed step: its row is the clean one
        pd.testing.assert_series_equal(df.loc[("eth", "cv")], _rows(tmp_path / "clean.csv").loc[("eth", "cv")],
                                       check_dtype=False)
        assert (res.summary.computed, res.summary.skipped) == ((4, 0) if attempt == 0 else (1, 3))
    _same_rows(df.loc["zara1"], _rows(tmp_path / "clean.csv").loc["zara1"])
