"""The job runner: a grid of (dataset, protocol, predictor, configuration, seed) jobs.

Every job has a stable key (a hash of its full configuration, the toolkit
version and a fingerprint of the data files). Its record enters the results
store (:mod:`toolkit.store`) the moment it finishes; re-running the same grid
skips the jobs already stored, so a run killed at any moment and started
again ends with the same leaderboard.

Backends
--------
``local`` (default)
    ``n_jobs`` jobs at a time, each in a fresh Python process started by a
    joblib thread pool. A job that raises, hangs past ``timeout`` seconds, is
    killed (out of memory, a signal) or returns an invalid forecast fails
    alone, with a one-line reason; torch's thread count in each process is
    ``cores // n_jobs`` so that workers do not oversubscribe the cores.
``dask``
    The same jobs on an existing ``dask.distributed`` cluster (``scheduler``
    address); results come back to this process, which writes the store.
``inline``
    In this process, one after the other (no isolation; for debugging).

Predictors that share a trained model (e.g. ``lstm`` and ``lstm-mc``) run
in one process, one after the other, so that the model is trained once.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from toolkit.errors import ConfigError, ToolkitError
from toolkit.store import JobRecord, ResultStore

__all__ = ["JobSpec", "job_key", "data_fingerprint", "execute_jobs", "run_jobs", "RunSummary", "BACKENDS"]

log = logging.getLogger(__name__)

BACKENDS = ("local", "dask", "inline")


@dataclass(frozen=True)
class JobSpec:
    """The full configuration of one job (JSON-able).

    Parameters
    ----------
    dataset, protocol, predictor : str
    seed : int
    obs_len, pred_len, stride : int
    quick : bool
    overrides : dict
        Hyper-parameters given to the predictor (those it accepts).
    plugins : tuple of str
        Modules or files to import first (they register the predictor).
    data_dir : str
        Absolute data directory (not part of the key; the data fingerprint is).
    tag : dict
        Extra labels copied into the row (e.g. a swept parameter); part of the key.
    group : str
        Jobs with the same group, dataset, protocol and seed run in one process
        (a shared trained model).
    """

    dataset: str
    protocol: str
    predictor: str
    seed: int = 0
    obs_len: int = 8
    pred_len: int = 12
    stride: int = 1
    quick: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    plugins: tuple[str, ...] = ()
    data_dir: str = ""
    tag: dict[str, Any] = field(default_factory=dict)
    group: str = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["plugins"] = list(self.plugins)
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "JobSpec":
        d = dict(d)
        d["plugins"] = tuple(d.get("plugins", ()))
        return JobSpec(**d)


_FINGERPRINTS: dict[str, str] = {}


def data_fingerprint(data_dir: str | Path) -> str:
    """A hash of every data file's relative path and contents (cached per directory)."""
    root = Path(data_dir)
    key = str(root.resolve())
    if key not in _FINGERPRINTS:
        h = hashlib.sha256()
        for p in sorted(root.glob("*/*")):
            if p.is_file() and not p.name.startswith(".") and not p.parent.name.startswith("."):
                h.update(str(p.relative_to(root)).encode())
                h.update(p.read_bytes())
        _FINGERPRINTS[key] = h.hexdigest()[:16]
    return _FINGERPRINTS[key]


#: Overrides that change where things are cached, not what is computed (left out of job keys).
KEY_IGNORED_OVERRIDES = frozenset({"cache_dir", "retrain"})


def _plugin_identity(spec: str) -> str:
    """A plug-in file by its name and a hash of its contents (edits give new keys); a module by name."""
    path = Path(spec)
    if spec.endswith(".py") and path.is_file():
        return f"{path.name}:{hashlib.sha256(path.read_bytes()).hexdigest()[:12]}"
    return spec


def job_key(spec: JobSpec) -> str:
    """The stable key of a job: configuration, toolkit version and data fingerprint."""
    from toolkit import __version__

    d = spec.to_dict()
    d.pop("data_dir")
    d.pop("group")
    d["plugins"] = [_plugin_identity(p) for p in spec.plugins]
    d["overrides"] = {k: v for k, v in spec.overrides.items() if k not in KEY_IGNORED_OVERRIDES}
    d["toolkit_version"] = __version__
    d["data"] = data_fingerprint(spec.data_dir) if spec.data_dir else ""
    text = json.dumps(d, sort_keys=True, default=str)
    name = f"{spec.dataset}-{spec.protocol}-{spec.predictor}-s{spec.seed}"
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
    return f"{safe}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


# ------------------------------------------------------------------ execution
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
    from toolkit.aggregate import per_window_arrays
    from toolkit.evaluate import evaluate
    from toolkit.leaderboard import result_row
    from toolkit.predictor import create_predictor, load_plugin
    from toolkit.protocols import make_split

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


#: Windows whose forecasts are kept for figures: the first ones, the most uncertain, the most wrong.
SHOWCASE_FIRST = 10
SHOWCASE_TOP = 3
SHOWCASE_SAMPLES = 30


def showcase_arrays(forecast: Any, test: Any) -> dict[str, np.ndarray]:
    """Forecasts of a few test windows, kept in the record so figures need no retraining.

    Returns ``p_index`` (m,), ``p_kind`` (m,) ("first", "uncertain", "wrong"),
    ``p_obs`` (m, obs_len, 2), ``p_truth`` (m, horizon, 2), ``p_mean``
    (m, horizon, 2), and where the forecast has them ``p_cov`` (m, horizon, 2, 2)
    and ``p_samples`` (m, S, horizon, 2) with S <= 30; plus ``c_mean_cov``
    (horizon, 2, 2), the covariance per step averaged over all test windows.
    """
    n = forecast.n
    fde = np.linalg.norm(forecast.mean[:, -1] - test.future[:, -1], axis=-1)
    picks: list[tuple[int, str]] = [(i, "first") for i in range(min(n, SHOWCASE_FIRST))]
    if forecast.cov is not None:
        spread = np.sqrt(np.clip(np.linalg.det(forecast.cov[:, -1]), 0.0, None))
        picks += [(int(i), "uncertain") for i in np.argsort(-spread, kind="stable")[:SHOWCASE_TOP]]
    picks += [(int(i), "wrong") for i in np.argsort(-fde, kind="stable")[:SHOWCASE_TOP]]
    idx = np.array([i for i, _ in picks], dtype=np.int64)
    out = {
        "p_index": idx,
        "p_kind": np.array([k for _, k in picks]),
        "p_obs": test.obs[idx],
        "p_truth": test.future[idx],
        "p_mean": forecast.mean[idx],
    }
    if forecast.cov is not None:
        out["p_cov"] = forecast.cov[idx]
        out["c_mean_cov"] = forecast.cov.mean(axis=0)
    if forecast.samples is not None:
        out["p_samples"] = forecast.samples[idx, :SHOWCASE_SAMPLES]
    return out


def _exit_with_parent(poll_seconds: float = 0.5) -> None:
    """End this worker (and what it started) as soon as the process that launched it is gone.

    Workers lead their own session (so that a timeout can kill everything they
    started); without this, killing the runner with SIGKILL would leave them running.
    """
    import signal

    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(poll_seconds)
            if os.getppid() != parent:
                try:
                    os.killpg(0, signal.SIGKILL)
                finally:
                    os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _worker_main(argv: list[str]) -> int:
    """``python -m toolkit.runner JOBS.json STORE_DIR FAILED_DIR PROGRESS.json``: run jobs, record them.

    Before each job the worker writes the job's key and start time to
    ``PROGRESS.json``, so that the parent can time each job on its own.
    """
    jobs_file, store_dir, failed_dir, progress_file = argv
    _exit_with_parent()
    specs = [JobSpec.from_dict(d) for d in json.loads(Path(jobs_file).read_text())]
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from toolkit.progress import set_quiet

    set_quiet(True)
    store = ResultStore(store_dir)

    def record(rec: JobRecord) -> None:
        if rec.status == "ok":
            store.put(rec)
        else:
            from toolkit.atomic import atomic_write_text

            atomic_write_text(Path(failed_dir) / f"{rec.key}.json",
                              json.dumps({"key": rec.key, "error": rec.error, "row": rec.row}, default=str))
        log.info("job %s: %s %s", rec.key, rec.status, rec.error)

    from toolkit.atomic import atomic_write_text as _write

    def started(key: str) -> None:
        _write(progress_file, json.dumps({"key": key, "started": time.time()}))

    execute_jobs(specs, record, started)
    return 0


# ------------------------------------------------------------------ running
@dataclass
class RunSummary:
    """What a run did: records of every job of the grid, and counts."""

    records: list[JobRecord]
    computed: int
    skipped: int
    failed: int
    seconds: float


def _groups(specs: list[JobSpec]) -> list[list[JobSpec]]:
    out: dict[tuple, list[JobSpec]] = {}
    for i, s in enumerate(specs):
        g = (s.group, s.dataset, s.protocol, s.seed, json.dumps(s.tag, sort_keys=True, default=str)) if s.group else (i,)
        out.setdefault(g, []).append(s)
    return list(out.values())


def _reason_from_log(log_path: Path) -> str:
    try:
        lines = [l for l in log_path.read_text(errors="replace").splitlines() if l.strip()]
    except OSError:
        return ""
    for line in reversed(lines):
        if "Error" in line or "error" in line:
            return line.strip()[-300:]
    return lines[-1].strip()[-300:] if lines else ""


def _read_progress(path: Path) -> tuple[str, float] | None:
    try:
        doc = json.loads(path.read_text())
        return str(doc["key"]), float(doc["started"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _kill_group(proc: subprocess.Popen) -> None:
    """Kill a worker and every process it started (it leads its own session)."""
    import signal

    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        proc.kill()
    proc.wait()


def _run_group_subprocess(
    group: list[JobSpec], store: ResultStore, out_dir: Path, timeout: float | None, threads: int
) -> list[JobRecord]:
    """Run a group of jobs in a fresh process; a failure of the process fails its unfinished jobs."""
    failed_dir = out_dir / "failed"
    failed_dir.mkdir(parents=True, exist_ok=True)
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    keys = [job_key(s) for s in group]
    for k in keys:
        (failed_dir / f"{k}.json").unlink(missing_ok=True)
    fd, jobs_file = tempfile.mkstemp(prefix=".jobs-", suffix=".json", dir=out_dir)
    with os.fdopen(fd, "w") as fh:
        json.dump([s.to_dict() for s in group], fh, default=str)
    env = {**os.environ, "TRAJ_TORCH_THREADS": str(threads), "OMP_NUM_THREADS": str(threads),
           "MKL_NUM_THREADS": str(threads), "TRAJ_QUIET": "1"}
    log_path = logs / f"{keys[0]}.log"
    progress_file = failed_dir / f".{keys[0]}.progress.json"
    progress_file.unlink(missing_ok=True)
    reason = ""
    culprit_key: str | None = None
    t0 = time.perf_counter()
    try:
        with open(log_path, "ab") as log_fh:
            proc = subprocess.Popen(
                [sys.executable, "-m", "toolkit.runner", jobs_file, str(store.root), str(failed_dir),
                 str(progress_file)],
                stdout=log_fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
            )
            try:
                while True:
                    try:
                        code = proc.wait(timeout=0.2)
                        break
                    except subprocess.TimeoutExpired:
                        if timeout is None:
                            continue
                        current = _read_progress(progress_file)
                        if current is not None and time.time() - current[1] > timeout:
                            _kill_group(proc)
                            code, culprit_key = None, current[0]
                            reason = f"timed out after {timeout:g} s (killed)"
                            break
            except BaseException:
                _kill_group(proc)  # interrupted: leave no worker behind
                raise
    finally:
        os.unlink(jobs_file)
    if culprit_key is None:
        current = _read_progress(progress_file)
        culprit_key = current[0] if current is not None else None
    progress_file.unlink(missing_ok=True)
    if code is not None and code < 0:
        import signal

        name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
        reason = f"worker process killed by {name}" + (" (out of memory?)" if name == "SIGKILL" else "")
    elif code not in (0, None):
        reason = f"worker process exited with code {code}: {_reason_from_log(log_path)}"
    elapsed = time.perf_counter() - t0
    records: list[JobRecord] = []
    unfinished: list[JobSpec] = []
    for spec, k in zip(group, keys):
        rec = store.get(k)
        failed_file = failed_dir / f"{k}.json"
        if rec is not None:
            records.append(rec)
        elif failed_file.is_file():
            doc = json.loads(failed_file.read_text())
            records.append(JobRecord(k, spec.to_dict(), "failed", doc["error"], doc.get("row") or {}))
        else:
            unfinished.append(spec)
    if unfinished:
        # The job named in the progress file was running when the process died or
        # timed out; the others never started (or were cut short) and get a process each.
        culprit = next((s for s in unfinished if job_key(s) == culprit_key), unfinished[0])
        rest = [s for s in unfinished if s is not culprit]
        records.append(JobRecord(job_key(culprit), culprit.to_dict(), "failed",
                                 reason or "worker produced no result", seconds=elapsed))
        for spec in rest:
            records.extend(_run_group_subprocess([spec], store, out_dir, timeout, threads))
    order = {k: i for i, k in enumerate(keys)}
    records.sort(key=lambda r: order.get(r.key, len(order)))
    return records


def run_jobs(
    specs: Iterable[JobSpec],
    out_dir: str | Path,
    *,
    n_jobs: int | None = None,
    backend: str = "local",
    scheduler: str | None = None,
    timeout: float | None = None,
    fresh: bool = False,
    progress: bool = True,
    on_record: Callable[[JobRecord], None] | None = None,
) -> RunSummary:
    """Run a grid of jobs, skipping those already in the store under ``out_dir/store``.

    Parameters
    ----------
    specs : iterable of JobSpec
    out_dir : str or Path
        Holds ``store/``, ``logs/`` and ``failed/``.
    n_jobs : int, optional
        Parallel jobs (``local``); default: the number of cores.
    backend : str
        ``local``, ``dask`` or ``inline``.
    scheduler : str, optional
        Address of the Dask scheduler (``dask``).
    timeout : float, optional
        Seconds a job (a group of jobs sharing a model) may take (``local``:
        the process is killed; ``dask``: the job is given up).
    fresh : bool
        Ignore (and overwrite) stored records.
    progress : bool
        Show the progress display.
    on_record : callable, optional
        Called with each record as it arrives (stored or newly computed).

    Returns
    -------
    RunSummary
        Records in the order of ``specs``.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    specs = list({job_key(s): s for s in specs}.values())  # a job listed twice runs once
    out_dir = Path(out_dir)
    store = ResultStore(out_dir / "store")
    cores = os.cpu_count() or 1
    n_jobs = max(1, int(n_jobs or cores))
    t_start = time.perf_counter()
    by_key: dict[str, JobRecord] = {}
    todo: list[JobSpec] = []
    for s in specs:
        k = job_key(s)
        rec = None if fresh else store.get(k)
        if rec is not None:
            by_key[k] = rec
        else:
            if fresh:
                store.delete(k)  # an old record must never stand in for a job that now fails
            todo.append(s)
    skipped = len(by_key)
    if on_record:
        for rec in by_key.values():
            on_record(rec)
    groups = _groups(todo)
    from toolkit.progress import progress_bar

    lock = threading.Lock()
    counts = {"done": skipped, "failed": 0, "running": 0}
    bar = progress_bar(total=len(specs), desc="jobs", unit="job", disable=not progress)
    bar.update(skipped)

    def arrived(recs: list[JobRecord]) -> None:
        with lock:
            for rec in recs:
                by_key[rec.key] = rec
                counts["done"] += 1
                counts["failed"] += rec.status != "ok"
                if on_record:
                    on_record(rec)
            bar.update(len(recs))
            bar.set_postfix(done=counts["done"], running=counts["running"], failed=counts["failed"])

    if backend == "inline":
        for group in groups:
            recs: list[JobRecord] = []

            def keep(rec: JobRecord) -> None:
                if rec.status == "ok":
                    store.put(rec)
                recs.append(rec)

            execute_jobs(group, keep)
            arrived(recs)
    elif backend == "local":
        from joblib import Parallel, delayed

        threads = max(1, cores // min(n_jobs, max(1, len(groups))))

        def task(group: list[JobSpec]) -> None:
            with lock:
                counts["running"] += 1
            try:
                recs = _run_group_subprocess(group, store, out_dir, timeout, threads)
            finally:
                with lock:
                    counts["running"] -= 1
            arrived(recs)

        if groups:
            Parallel(n_jobs=min(n_jobs, len(groups)), backend="threading")(delayed(task)(g) for g in groups)
    else:
        _run_dask(groups, store, scheduler, timeout, arrived)
    bar.close()
    records = [by_key[job_key(s)] for s in specs]
    failed = sum(r.status != "ok" for r in records)
    return RunSummary(records, len(todo), skipped, failed, time.perf_counter() - t_start)


def _dask_task(spec_dicts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Run on a Dask worker: execute the jobs, return records as plain data."""
    out: list[dict[str, Any]] = []

    def keep(rec: JobRecord) -> None:
        out.append({"key": rec.key, "spec": rec.spec, "status": rec.status, "error": rec.error,
                    "row": rec.row, "arrays": rec.arrays, "seconds": rec.seconds})

    execute_jobs([JobSpec.from_dict(d) for d in spec_dicts], keep)
    return out


def _run_dask(groups: list[list[JobSpec]], store: ResultStore, scheduler: str | None, timeout: float | None,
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
                    arrived([JobRecord(job_key(s), s.to_dict(), "failed",
                                       f"dask worker failed: {type(exc).__name__}: {exc}") for s in group])
                    continue
                recs = []
                for d in docs:
                    rec = JobRecord(d["key"], d["spec"], d["status"], d["error"], d["row"],
                                    {k: np.asarray(v) for k, v in d["arrays"].items()}, d["seconds"])
                    if rec.status == "ok":
                        store.put(rec)
                    recs.append(rec)
                arrived(recs)
            if timeout is not None:
                t = time.monotonic()
                for fut in [f for f in pending if t > deadline[f]]:
                    pending.discard(fut)
                    fut.cancel()
                    arrived([JobRecord(job_key(s), s.to_dict(), "failed",
                                       f"timed out after {timeout:g} s on the Dask cluster") for s in futures[fut]])
    finally:
        client.close()


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
