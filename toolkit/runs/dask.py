"""The Dask backend: the same jobs on an existing ``dask.distributed`` cluster; this process writes the store."""

from __future__ import annotations

import asyncio
import time
from typing import Any, Callable

import numpy as np

from toolkit.errors import ConfigError
from toolkit.runs.execute import execute_jobs
from toolkit.runs.jobs import JobSpec
from toolkit.runs.records import JobRecord, failed_record, from_document, to_document
from toolkit.runs.store import ResultStore

__all__ = ["run_dask"]


def _dask_task(spec_dicts: list[dict[str, Any]]) -> list[tuple[dict[str, Any], dict[str, np.ndarray]]]:
    """Run on a Dask worker: execute the jobs, return each record as plain data (document, arrays)."""
    out: list[tuple[dict[str, Any], dict[str, np.ndarray]]] = []

    def keep(rec: JobRecord) -> None:
        out.append((to_document(rec), rec.arrays))

    execute_jobs([JobSpec.from_dict(d) for d in spec_dicts], keep)
    return out


def run_dask(groups: list[list[JobSpec]], store: ResultStore, scheduler: str | None, timeout: float | None,
              arrived: Callable[[list[JobRecord]], None]) -> None:
    """Submit each group to the cluster; the timeout counts from submission, per round of workers."""
    try:
        from dask.distributed import Client, wait
    except ImportError:
        raise ConfigError("the dask backend needs the 'dask' extra: pip install 'traj-toolkit[dask]'") from None
    if not scheduler:
        raise ConfigError("the dask backend needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    try:
        client = Client(scheduler, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    try:
        slots = max(1, sum(client.nthreads().values()))
        futures = {}
        deadline = {}
        now = time.monotonic()
        for i, g in enumerate(groups):
            f = client.submit(_dask_task, [s.to_dict() for s in g], pure=False)
            futures[f] = g
            if timeout is not None:
                deadline[f] = now + timeout * (i // slots + 1)
        pending = set(futures)
        while pending:
            try:
                done, _ = wait(list(pending), timeout=0.5, return_when="FIRST_COMPLETED")
            except (TimeoutError, asyncio.TimeoutError):  # nothing finished within the poll interval
                done = set()
            for fut in done:
                pending.discard(fut)
                group = futures[fut]
                try:
                    docs = fut.result()
                except Exception as exc:  # noqa: BLE001 - a worker's failure fails only its jobs
                    arrived([failed_record(s, f"dask worker failed: {type(exc).__name__}: {exc}") for s in group])
                    continue
                recs = []
                for doc, arrays in docs:
                    rec = from_document(doc, {k: np.asarray(v) for k, v in arrays.items()})
                    if rec.status == "ok":
                        store.put(rec)
                    recs.append(rec)
                arrived(recs)
            if timeout is not None:
                t = time.monotonic()
                for fut in [f for f in pending if t > deadline[f]]:
                    pending.discard(fut)
                    fut.cancel()
                    arrived([failed_record(s, f"timed out after {timeout:g} s on the Dask cluster")
                             for s in futures[fut]])
    finally:
        client.close()
