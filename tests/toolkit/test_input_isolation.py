"""Predictors cannot change the windows they are handed: read-only private copies, one-line failures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.data.synthetic import write_synthetic_data
from toolkit.results.aggregate import job_row
from toolkit.runs.execute import execute_jobs
from toolkit.runs.jobs import JobSpec
from toolkit.scoring.job import EXECUTOR
from toolkit.windows import Windows

PLUGIN = str(Path(__file__).resolve().parents[1] / "plugins" / "hostile_plugins.py")


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory) -> str:
    return str(write_synthetic_data(tmp_path_factory.mktemp("synthetic")))


def _run(names: list[str], data_dir: str) -> dict:
    """Run jobs in this process, one after the other, sharing one split (as a worker does)."""
    specs = [JobSpec("eth", "within", n, plugins=(PLUGIN,), data_dir=data_dir) for n in names]
    records = []
    execute_jobs(specs, EXECUTOR, records.append)
    return {r.spec["predictor"]: r for r in records}


def _same_record(a, b) -> None:
    row_a, row_b = job_row(a), job_row(b)
    for k, v in row_a.items():
        if k not in ("fit_seconds", "predict_seconds", "created_at", "fit_info"):
            assert row_b[k] == v or (v != v and row_b[k] != row_b[k]), k
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)


@pytest.mark.parametrize("attacker, stage", [("scale-train", "fit"), ("overwrite-agent", "predict"),
                                             ("unlock-and-scale", "fit")])
def test_a_predictor_that_changes_its_inputs_fails_alone(attacker, stage, synthetic_dir):
    clean = _run(["kalman-cv", "cv"], synthetic_dir)
    attacked = _run([attacker, "kalman-cv", "cv"], synthetic_dir)
    bad = attacked[attacker]
    assert bad.status == "failed"
    assert bad.error.startswith(f"predictor {attacker!r} modified its input windows in {stage}")
    assert "\n" not in bad.error
    for name in ("kalman-cv", "cv"):  # the jobs after it see the data they would have seen alone
        assert attacked[name].status == "ok"
        _same_record(clean[name], attacked[name])
    assert len(set(attacked["kalman-cv"].arrays["agent"])) > 1


def test_read_only_copies_are_private_and_observed_copies_every_array():
    w = Windows(obs=np.zeros((2, 3, 2)), future=np.ones((2, 4, 2)), agent=np.array(["a:1", "a:2"]),
                start_frame=np.array([0.0, 10.0]), source=np.array(["a", "a"]))
    ro = w.read_only()
    for name in ("obs", "future", "agent", "start_frame", "source"):
        arr = getattr(ro, name)
        assert not arr.flags.writeable and not np.shares_memory(arr, getattr(w, name))
    with pytest.raises(ValueError, match="read-only"):
        ro.obs[0] = 1.0
    seen = w.observed()
    seen.agent[:] = "x"
    seen.start_frame[:] = -1
    assert list(w.agent) == ["a:1", "a:2"] and list(w.start_frame) == [0.0, 10.0]
    assert ro.differences(w) == [] and seen.differences(w) == ["future", "agent", "start_frame"]
