"""Executing jobs in the current process: split, predictor, evaluation, record."""

from __future__ import annotations

import os
import time
from typing import Any, Callable

import numpy as np

from toolkit.errors import ToolkitError
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.records import showcase_arrays
from toolkit.runs.store import JobRecord

__all__ = ["execute_jobs"]


def _set_threads() -> None:
    threads = os.environ.get("TRAJ_TORCH_THREADS")
    if threads:
        try:
            import torch

            torch.set_num_threads(max(1, int(threads)))
        except ImportError:
            pass


def execute_jobs(
    specs: list[JobSpec],
    on_record: Callable[[JobRecord], None],
    on_start: Callable[[str], None] | None = None,
) -> None:
    """Run jobs in this process, one after the other, calling ``on_start(key)`` before and ``on_record`` after each.

    A predictor's failure becomes a failed record; a failure to set up the
    job (unknown names, missing data, a broken plug-in) too.
    """
    from toolkit.data.protocols import make_split
    from toolkit.evaluation.aggregate import per_window_arrays
    from toolkit.evaluation.evaluate import evaluate
    from toolkit.evaluation.leaderboard import result_row
    from toolkit.predictors.registry import create_predictor, load_plugin

    if specs and os.environ.get("TRAJ_TORCH_THREADS"):
        _set_threads()
    splits: dict[tuple, Any] = {}
    for spec in specs:
        key = job_key(spec)
        if on_start is not None:
            on_start(key)
        t0 = time.perf_counter()
        try:
            for p in spec.plugins:
                load_plugin(p, check_builtins=False)
            skey = (spec.dataset, spec.protocol, spec.obs_len, spec.pred_len, spec.stride, spec.seed)
            if skey not in splits:
                splits[skey] = make_split(
                    spec.dataset, spec.protocol, data_dir=spec.data_dir or None, obs_len=spec.obs_len,
                    pred_len=spec.pred_len, stride=spec.stride, seed=spec.seed,
                )
            predictor = create_predictor(spec.predictor, quick=spec.quick, overrides=spec.overrides)
            result = evaluate(predictor, splits[skey], seed=spec.seed, keep_forecast=True)
        except ToolkitError as exc:
            on_record(JobRecord(key, spec.to_dict(), "failed", str(exc), seconds=time.perf_counter() - t0))
            continue
        row = result_row(result)
        row.update({k: v for k, v in spec.tag.items()})
        row["seed"] = spec.seed
        row["dt"] = splits[skey].test.dt
        arrays: dict[str, np.ndarray] = {"agent": np.asarray(result.agents, dtype=str)}
        arrays.update(per_window_arrays(result.per_window))
        for k, v in result.per_step.items():
            if v is not None:
                arrays[f"s_{k}"] = np.asarray(v, dtype=np.float64)
        if result.forecast is not None:
            arrays.update(showcase_arrays(result.forecast, splits[skey].test))
        result.forecast = None
        on_record(JobRecord(key, spec.to_dict(), result.status, result.error, row, arrays,
                            seconds=time.perf_counter() - t0))
