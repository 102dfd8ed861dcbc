"""The local backend: groups of jobs in worker processes, with timeouts and fault isolation.

A worker is ``python -m toolkit.runs.local EXECUTOR JOBS.json STORE_DIR FAILED_DIR PROGRESS.json``,
where ``EXECUTOR`` is the dotted name of the job executor (:mod:`toolkit.runs.execute`),
for one group of jobs, or ``python -m toolkit.runs.local --serve EXECUTOR STORE_DIR DONE_FD``,
a slot's worker that runs group after group of jobs without plug-ins (:class:`WorkerSlot`);
it leads its own session, so that a timeout kills everything it started, and
whatever is left of its process group (children a plug-in forked) is killed
when the worker ends; so is every descendant that left the group (a child in
a session of its own): the worker is their subreaper, and the parent records
its process tree while it runs (:mod:`toolkit.runs.processes`).

A job's clock starts when the worker is ready to fit its predictor: the
worker's start-up and each job's set-up (imports of plug-ins, reading the
data) have their own, longer limit (:data:`SETUP_SECONDS`, or the job
timeout when that is longer).

The progress file
-----------------
The worker tells the parent what it is doing through one small JSON file,
replaced atomically at each change (written to a temporary file, then
renamed)::

    {"key": "<job>", "phase": "setup" | "running", "since": <time>, "seq": 7,
     "events": [{"seq": 6, "key": "<job>", "event": "phase", "phase": "training",
                 "step": 2, "total": 5, "loss": 0.41, "val_loss": 0.39, "at": <time>}, ...]}

``key``, ``phase`` and ``since`` are the job clock (the timeouts read them);
``events`` are the last :data:`KEPT_EVENTS` events, numbered by ``seq``:
``started``, each phase the job reports (:func:`toolkit.progress.report_phase`)
and ``ended`` with the job's ``status`` (and ``error``). The parent polls the
file and takes the events it has not seen, so a phase shorter than the
polling interval is still seen; a missing, partial or malformed file is no
news, never an error.
"""

from __future__ import annotations

import json
import logging
import os
import re
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from toolkit._io import atomic_write_text
from toolkit.names import check_within, file_part, named_file
from toolkit.progress import Phase, set_quiet
from toolkit.results.result import JobResult, failed_record, from_document, record_json
from toolkit.results.store import ResultStore
from toolkit.runs.display import JobEvent
from toolkit.runs.execute import THREADS_VARIABLE, KeptValues, execute_jobs
from toolkit.runs.handoff import HandOff
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.processes import SHARED_SECONDS, ProcessTree, become_subreaper, kill_descendants

__all__ = ["run_group_subprocess", "WorkerSlot", "SETUP_SECONDS", "SPLITS_KEPT", "MALLOC_SETTINGS", "read_progress",
           "KEPT_EVENTS"]

log = logging.getLogger(__name__)

#: Seconds a worker may take to start and to set up each job (when longer than the job timeout).
SETUP_SECONDS = 300.0
#: Environment variables telling a worker its slot's label and the Unix time it was launched (for its records).
WORKER_VARIABLE = "TRAJ_WORKER_LABEL"
LAUNCHED_VARIABLE = "TRAJ_WORKER_LAUNCHED"
#: Events a progress file keeps (the parent polls five times a second).
KEPT_EVENTS = 32
#: Seconds between two writes of the progress file for reports of the same phase (an epoch loop).
_SAME_PHASE_SECONDS = 0.05
#: Seconds between two polls of a worker.
POLL_SECONDS = 0.2
#: Splits a worker that runs group after group keeps for the next groups (:class:`WorkerSlot`).
SPLITS_KEPT = 5
#: The C allocator's settings of a worker (glibc; each unless the environment sets it): arrays up to 4 GiB come
#: from its heap, and up to 4 GiB freed at its top stay there, so that the next metric's arrays of the same size
#: reuse that memory instead of asking the kernel for new pages (which cost a job scoring 24 000 windows seconds
#: of system time). A worker's memory then stays near the peak of its largest job until it ends.
MALLOC_SETTINGS = {"MALLOC_MMAP_THRESHOLD_": str(4 << 30), "MALLOC_TRIM_THRESHOLD_": str(4 << 30)}


class _ProgressWriter:
    """The worker's side of the progress file (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = path
        self.key, self.clock_phase, self.since = "", "setup", time.time()
        self.seq = 0
        self.events: list[dict] = []
        self._written_at = 0.0
        self._last_phase = ""
        self._lock = threading.Lock()  # a job's end is told by the thread that keeps its record (HandOff)

    def _add(self, key: str, event: str, **fields) -> None:
        self.seq += 1
        self.events = (self.events + [{"seq": self.seq, "key": key, "event": event, **fields}])[-KEPT_EVENTS:]

    def _write(self) -> None:
        doc = {"key": self.key, "phase": self.clock_phase, "since": self.since, "seq": self.seq,
               "events": self.events}
        try:
            atomic_write_text(self.path, json.dumps(doc))
            self._written_at = time.monotonic()
        except OSError as exc:  # a full disk must not fail the job; the parent only loses news
            log.debug("could not write the progress file %s: %s", self.path, exc)

    def started(self, key: str) -> None:
        with self._lock:
            self.key, self.clock_phase, self.since = key, "setup", time.time()
            self._add(key, "started", at=self.since)
            self._last_phase = ""
            self._write()

    def ready(self, key: str) -> None:
        with self._lock:
            self.key, self.clock_phase, self.since = key, "running", time.time()
            self._write()

    def phase(self, key: str, phase: Phase) -> None:
        with self._lock:
            self._add(key, "phase", **phase.to_dict())
            same = phase.name == self._last_phase
            self._last_phase = phase.name
            if not same or time.monotonic() - self._written_at >= _SAME_PHASE_SECONDS:
                self._write()

    def ended(self, rec: JobResult) -> None:
        with self._lock:
            self._add(rec.key, "ended", status=rec.status, error=rec.error[:300], at=time.time())
            self._write()


#: The process that launched this worker (set when it starts: :func:`_exit_with_parent`).
_PARENT: int | None = None


def _exit_with_parent(poll_seconds: float = 0.5) -> None:
    """End this worker (and what it started) as soon as the process that launched it is gone.

    Workers lead their own session (so that a timeout can kill everything they
    started); without this, killing the runner with SIGKILL would leave them running.
    Besides the watch every ``poll_seconds``, a worker looks before each job
    and before keeping each record (:func:`_end_if_orphaned`), so that a slot's
    worker, which would otherwise go on to its next job, neither starts one
    nor writes one to the store once its runner is gone.
    """
    global _PARENT
    _PARENT = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(poll_seconds)
            _end_if_orphaned()

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _end_if_orphaned() -> None:
    """End this worker and what it started when the process that launched it is gone (else nothing)."""
    if _PARENT is None or os.getppid() == _PARENT:
        return
    try:
        kill_descendants(os.getpid())
        os.killpg(0, signal.SIGKILL)
    finally:
        os._exit(1)


def _run_group(executor: str, jobs_file: str, store: ResultStore, failed_dir: str, progress_file: str,
               launched: float | None, cache: dict | None = None) -> None:
    """Run the jobs of ``jobs_file`` in this process, keeping their records and telling ``progress_file``.

    Before each job the worker writes the job's key, its phase (``setup``,
    then ``running`` once the job is set up) and the time to the progress
    file, so that the parent can time each job on its own; the job's events
    (the phases it reports, its end) go to the same file. Whatever the jobs
    started is killed when they end.
    """
    specs = [JobSpec.from_dict(d) for d in json.loads(Path(jobs_file).read_text())]
    progress = _ProgressWriter(progress_file)

    def keep(rec: JobResult) -> None:
        _end_if_orphaned()
        if rec.status == "ok":
            store.put(rec)
        else:  # not a finished job (the next run retries it), but the parent reports it
            atomic_write_text(named_file(failed_dir, rec.key, suffix=".json"), record_json(rec))
        log.info("job %s: %s %s", rec.key, rec.status, rec.error)
        progress.ended(rec)

    def started(key: str) -> None:
        _end_if_orphaned()
        log.info("job %s%s", key, _STARTED)  # where the job's own lines begin (_reason_from_log)
        progress.started(key)

    # built-in jobs' records are written beside the next job; a plug-in's code may end the process, so the
    # records of a group with plug-ins are written before its next job starts
    try:
        with HandOff(keep, name="job-records", stop_after_error=True,
                     threaded=not any(s.plugins for s in specs)) as keeper:  # every record written at its end
            execute_jobs(specs, executor, keeper.put, on_start=started, on_ready=progress.ready,
                         on_phase=progress.phase, worker=os.environ.get(WORKER_VARIABLE, ""), launched=launched,
                         cache=cache)
    finally:
        kill_descendants(os.getpid())  # whatever its jobs started, in any session or process group


def _launched() -> float | None:
    try:
        return float(os.environ[LAUNCHED_VARIABLE])
    except (KeyError, ValueError):
        return None


def _start_worker() -> None:
    become_subreaper()  # orphaned descendants stay in this worker's process tree (toolkit.runs.processes)
    _exit_with_parent()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    set_quiet(True)


def _worker_main(argv: list[str]) -> int:
    """``python -m toolkit.runs.local EXECUTOR JOBS.json STORE_DIR FAILED_DIR PROGRESS.json``: run jobs, keep them."""
    executor, jobs_file, store_dir, failed_dir, progress_file = argv
    _start_worker()
    _run_group(executor, jobs_file, ResultStore(store_dir), failed_dir, progress_file, _launched())
    return 0


def _serve_main(argv: list[str]) -> int:
    """``python -m toolkit.runs.local --serve EXECUTOR STORE_DIR DONE_FD``: run group after group, as told.

    Each line of standard input is one group, a JSON object with the
    ``jobs`` file, the ``failed`` directory, the ``progress`` file and the
    ``log`` that receives the worker's output while it runs them (its
    standard output and error are pointed there). Once a group has ended,
    ``done`` and a newline are written to the file descriptor ``DONE_FD``.
    The splits the jobs read are kept for the next groups
    (:class:`~toolkit.runs.execute.KeptValues`). The worker ends when its
    standard input does.
    """
    executor, store_dir, done_fd = argv
    _start_worker()
    store = ResultStore(store_dir)
    done = os.fdopen(int(done_fd), "w", buffering=1)
    os.set_inheritable(done.fileno(), False)
    cache = KeptValues(SPLITS_KEPT)
    launched = _launched()
    for line in sys.stdin:
        if not line.strip():
            continue
        order = json.loads(line)
        _write_to(order["log"])
        _run_group(executor, order["jobs"], store, order["failed"], order["progress"], launched, cache)
        launched = None  # the process's start-up is the first job's
        done.write("done\n")
    return 0


def _write_to(log_path: str) -> None:
    """Point this process's standard output and error at ``log_path`` (appended to)."""
    sys.stdout.flush()
    sys.stderr.flush()
    fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.dup2(fd, 1)
        os.dup2(fd, 2)
    finally:
        os.close(fd)


_STARTED = ": started"  # the worker's log line "job KEY: started" (KEY then the marker)
_ENDED = re.compile(r"__main__: job (\S+): (?:ok|failed)\b")  # the worker's log line of a job's end


def _reason_from_log(log_path: Path, offset: int = 0, key: str | None = None) -> str:
    """The line of a dead worker's log that best says why it died: the last error line, else the last line, among
    those written by the job ``key`` (after its "started" line), else since ``offset`` (where this worker began);
    never a line of another job or of an earlier run of the same log. ``""`` when there is none."""
    try:
        with open(log_path, "rb") as fh:
            fh.seek(offset)
            text = fh.read().decode(errors="replace")
    except OSError:
        return ""
    lines = [line for line in text.splitlines() if line.strip()]
    if key is not None:
        marker = f"job {key}{_STARTED}"
        starts = [i for i, line in enumerate(lines) if line.endswith(marker)]
        if starts:
            lines = lines[starts[-1] + 1:]
            after = next((i for i, line in enumerate(lines) if line.endswith(_STARTED) and " job " in line), None)
            lines = lines[:after]  # up to the next job's start
        # without the end lines of other jobs (an earlier job's record is kept while this one runs)
        lines = [line for line in lines if (m := _ENDED.search(line)) is None or m.group(1) == key]
    for line in reversed(lines):
        if "Error" in line or "error" in line:
            return line.strip()[-300:]
    return lines[-1].strip()[-300:] if lines else ""


def _exit_reason(code: int, line: str) -> str:
    """Why a worker that exited by itself with ``code`` failed the job it was running (``line``: from its log)."""
    if line:
        return f"worker process exited with code {code}: {line}"
    return (f"worker process exited with code {code} during this job, leaving nothing in its log (the predictor's "
            f"code ended the process, e.g. with os._exit({code}), or crashed in native code)")


def _read_document(path: Path) -> dict | None:
    try:
        doc = json.loads(Path(path).read_text())
    except Exception:  # noqa: BLE001 - absent, being replaced, damaged: no news
        return None
    return doc if isinstance(doc, dict) else None


def _read_progress(path: Path) -> tuple[str, str, float] | None:
    """``(key, phase, since)`` of the job a worker is on: phase ``"setup"`` or ``"running"``."""
    doc = _read_document(path)
    try:
        return str(doc["key"]), str(doc["phase"]), float(doc["since"])
    except Exception:  # noqa: BLE001 - no document, or fields missing: no news
        return None


def read_progress(path: Path, after: int = 0) -> list[JobEvent]:
    """The events of a worker's progress file numbered above ``after``, oldest first (``[]`` when unreadable)."""
    doc = _read_document(path)
    events = doc.get("events") if doc is not None else None
    out: list[JobEvent] = []
    for e in events if isinstance(events, list) else []:
        try:
            seq, key, kind = int(e["seq"]), str(e["key"]), str(e["event"])
        except Exception:  # noqa: BLE001 - a malformed event is skipped
            continue
        if seq <= after:
            continue
        phase = Phase.from_dict(e) if kind == "phase" else None
        out.append(JobEvent(seq, key, kind, phase, str(e.get("status", "")), str(e.get("error", ""))))
    return sorted(out, key=lambda ev: ev.seq)


def _kill_group(proc: subprocess.Popen, tree: ProcessTree) -> None:
    """Kill a worker and every process it started (its process group, and each descendant recorded)."""
    tree.poll()
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        proc.kill()
    proc.wait()
    tree.kill()


def _kill_leftovers(proc: subprocess.Popen, tree: ProcessTree) -> None:
    """Kill what remains of an ended worker: its process group, and every descendant recorded while it ran
    (children a plug-in started in a session or process group of their own)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass  # nothing left
    tree.kill()


def _failed_file_record(path: Path, spec: JobSpec) -> JobResult:
    """The record a worker wrote for a failed job; a failure naming the file when it cannot be read."""
    try:
        return from_document(json.loads(path.read_text(encoding="utf-8")))
    except Exception as exc:  # noqa: BLE001 - any damage: report it, never crash the run
        return failed_record(spec, f"the worker's failure record {path} is unreadable ({type(exc).__name__})")


class WorkerSlot:
    """The worker process of one slot of the runner, kept from one group of jobs to the next.

    Groups whose jobs load no plug-in run one after the other in the same
    worker (``python -m toolkit.runs.local --serve``): its imports, the
    splits it read (:data:`SPLITS_KEPT` of them) and its memory are there
    for the next group, so that a grid of many cheap jobs (a rerun that
    only scores cached forecasts) does not start a process per group.
    Groups that load a plug-in get a fresh process each, as does every
    group once the slot's worker died, was killed (a timeout) or failed a
    job by dying: a new worker is started for the next group. :meth:`close`
    ends the worker and whatever is left of its processes.
    """

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self.tree: ProcessTree | None = None
        self._done: int | None = None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self, executor: str, store: ResultStore, env: dict[str, str], log_fh) -> None:
        """Launch the slot's worker (its output goes to ``log_fh`` until its first group points it elsewhere)."""
        self.close()
        read_end, write_end = os.pipe()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "toolkit.runs.local", "--serve", executor, str(store.root), str(write_end)],
                stdin=subprocess.PIPE, stdout=log_fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                pass_fds=(write_end,),
            )
        except BaseException:
            os.close(read_end)
            raise
        finally:
            os.close(write_end)
        self._done = read_end
        self.tree = ProcessTree(self.proc.pid, session=True)

    def send(self, order: dict) -> None:
        """Hand the worker a group (see :func:`_serve_main`); a worker that cannot take it is left to die."""
        assert self.proc is not None and self.proc.stdin is not None
        try:
            self.proc.stdin.write((json.dumps(order) + "\n").encode())
            self.proc.stdin.flush()
        except OSError:  # the worker is gone: the wait sees it end
            pass

    def wait_done(self, seconds: float) -> bool:
        """Whether the worker said within ``seconds`` that its group ended (``False`` too when it died)."""
        if self._done is None:
            return False
        ready, _, _ = select.select([self._done], [], [], seconds)
        if not ready:
            return False
        try:
            data = os.read(self._done, 64)
        except OSError:
            return False
        return b"done" in data

    def forget(self) -> None:
        """The worker is dead or killed: the next group starts a new one."""
        if self._done is not None:
            os.close(self._done)
            self._done = None
        if self.proc is not None and self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        self.proc, self.tree = None, None

    def close(self, seconds: float = 10.0) -> None:
        """End the worker (its standard input closed: it ends when the group it runs has), then its leftovers."""
        proc, tree = self.proc, self.tree
        if proc is None or tree is None:
            return
        self.forget()
        try:
            proc.wait(timeout=seconds)
        except subprocess.TimeoutExpired:
            pass
        _kill_group(proc, tree)

    def kill(self) -> None:
        """Kill the worker and what it started (a timeout, an interrupt); the next group starts a new one."""
        proc, tree = self.proc, self.tree
        if proc is not None and tree is not None:
            _kill_group(proc, tree)
        self.forget()


def run_group_subprocess(
    group: list[JobSpec], store: ResultStore, logs_dir: Path, failed_dir: Path, timeout: float | None, threads: int,
    on_event: Callable[[JobEvent], None] | None = None,
    worker: str = "",
    *,
    executor: str,
    slot: WorkerSlot | None = None,
) -> list[JobResult]:
    """Run a group of jobs in a worker process; a failure of the process fails its unfinished jobs.

    Parameters
    ----------
    group : list of JobSpec
        Jobs run one after the other in one process (a shared trained model).
    store : ResultStore
        Where the worker writes the records of jobs that succeed.
    logs_dir : Path
        Receives the worker's log, ``<key of the first job>.log``.
    failed_dir : Path
        Where the worker writes the records of jobs that fail (they are not
        finished jobs: the next run retries them), and its progress file.
    timeout : float, optional
        Seconds each job may take; the worker is killed when one takes longer.
    threads : int
        Torch (and BLAS) threads of the worker.
    on_event : callable, optional
        Called (in this thread) with each :class:`~toolkit.runs.display.JobEvent`:
        ``started`` for the first job when the worker is launched, then the
        worker's events as it reports them, ``ended`` for a job its dead
        worker fails and ``requeued`` for those it retries.
    worker : str
        Label of the slot that runs the worker (kept in the records' timings).
    executor : str
        Dotted name of the job executor the worker runs the jobs by
        (:func:`toolkit.runs.execute.resolve_executor`).
    slot : WorkerSlot, optional
        The slot whose worker runs the group when none of its jobs loads a
        plug-in (started when it has none; see :class:`WorkerSlot`); else,
        and without a slot, a fresh process runs it and ends with it.

    Returns
    -------
    list of JobResult
        One per job, in the order of ``group``; jobs left unfinished by a
        dead worker are retried in a process each, but the one it was
        running fails.
    """
    failed_dir = Path(failed_dir)
    failed_dir.mkdir(parents=True, exist_ok=True)
    logs_dir = Path(logs_dir)
    logs_dir.mkdir(parents=True, exist_ok=True)
    keys = [job_key(s) for s in group]
    fd, jobs_file = tempfile.mkstemp(prefix=".jobs-", suffix=".json", dir=failed_dir)
    with os.fdopen(fd, "w") as fh:
        json.dump([s.to_dict() for s in group], fh, default=str)
    env = {**MALLOC_SETTINGS, **os.environ, THREADS_VARIABLE: str(threads), "OMP_NUM_THREADS": str(threads),
           "MKL_NUM_THREADS": str(threads), "TRAJ_QUIET": "1", WORKER_VARIABLE: worker}
    kept = slot is not None and not any(s.plugins for s in group)
    log_path = named_file(logs_dir, keys[0], suffix=".log")
    progress_file = check_within(failed_dir, failed_dir / f".{file_part(keys[0])}.progress.json")
    progress_file.unlink(missing_ok=True)
    reason = ""
    culprit_key: str | None = None
    setup_limit = None if timeout is None else max(timeout, SETUP_SECONDS)
    seen = 0

    def tell(event: JobEvent) -> None:
        if on_event is not None:
            try:
                on_event(event)
            except Exception as exc:  # noqa: BLE001 - news of progress must never fail the jobs
                log.debug("progress event not delivered: %s", exc)

    def poll() -> None:
        nonlocal seen
        if on_event is None:
            return
        for event in read_progress(progress_file, seen):
            seen = event.seq
            tell(event)

    t0 = time.perf_counter()
    done = False
    try:
        with open(log_path, "ab") as log_fh:
            log_offset = os.fstat(log_fh.fileno()).st_size  # this worker's lines start here (the log is appended to)
            launched = time.time()
            env[LAUNCHED_VARIABLE] = repr(launched)
            if kept:
                assert slot is not None
                if not slot.alive():
                    slot.start(executor, store, env, log_fh)
                assert slot.proc is not None and slot.tree is not None
                proc, tree = slot.proc, slot.tree
                slot.send({"jobs": jobs_file, "failed": str(failed_dir), "progress": str(progress_file),
                           "log": str(log_path)})
            else:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "toolkit.runs.local", executor, jobs_file, str(store.root),
                     str(failed_dir), str(progress_file)],
                    stdout=log_fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                )
                tree = ProcessTree(proc.pid, session=True)  # the worker leads its own session
            # a timeout or an interrupt kills the worker and what it started (a slot's then starts a new one)
            kill = slot.kill if kept else partial(_kill_group, proc, tree)
            tell(JobEvent(0, keys[0], "started"))
            try:
                while True:
                    if kept:
                        assert slot is not None
                        if slot.wait_done(POLL_SECONDS):
                            done, code = True, None
                            tree.kill()  # what the group left (the worker itself stays)
                            break
                        code = proc.poll()
                        if code is not None:  # died during the group
                            _kill_leftovers(proc, tree)
                            slot.forget()
                            break
                    else:
                        try:
                            code = proc.wait(timeout=POLL_SECONDS)
                            _kill_leftovers(proc, tree)
                            break
                        except subprocess.TimeoutExpired:
                            pass
                    tree.poll(max_age=SHARED_SECONDS)
                    poll()
                    if timeout is None:
                        continue
                    current = _read_progress(progress_file)
                    key, phase, since = current if current is not None else (None, "setup", launched)
                    limit = timeout if phase == "running" else setup_limit
                    if time.time() - since > limit:
                        kill()
                        code, culprit_key = None, key
                        reason = (f"timed out after {timeout:g} s (killed)" if phase == "running" else
                                  f"set-up (start, imports, data) took longer than {limit:g} s (killed)")
                        break
            except BaseException:
                kill()  # interrupted: leave no worker behind
                raise
    finally:
        os.unlink(jobs_file)
    poll()  # the events written since the last poll
    if culprit_key is None:
        current = _read_progress(progress_file)
        culprit_key = current[0] if current is not None else None
    progress_file.unlink(missing_ok=True)
    if code is not None and code < 0:
        name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
        reason = f"worker process killed by {name}" + (" (out of memory?)" if name == "SIGKILL" else "")
    elif code is not None:  # 0 too: jobs the worker did not end are failed or retried below
        reason = _exit_reason(code, _reason_from_log(log_path, log_offset, culprit_key))
    elif done:
        reason = "the worker ended its group without a result for this job"
    elapsed = time.perf_counter() - t0
    records: list[JobResult] = []
    unfinished: list[JobSpec] = []
    for spec, k in zip(group, keys):
        rec = store.get(k, spec.to_dict())
        failed_file = named_file(failed_dir, k, suffix=".json")
        if rec is not None:
            records.append(rec)
        elif failed_file.is_file():
            records.append(_failed_file_record(failed_file, spec))
        else:
            unfinished.append(spec)
    if unfinished:
        # The job named in the progress file was running when the process died or
        # timed out; the others never started (or were cut short) and get a process each.
        culprit = next((s for s in unfinished if job_key(s) == culprit_key), unfinished[0])
        rest = [s for s in unfinished if s is not culprit]
        records.append(failed_record(culprit, reason or "worker produced no result", seconds=elapsed))
        tell(JobEvent(0, job_key(culprit), "ended", status="failed", error=records[-1].error))
        for spec in rest:
            tell(JobEvent(0, job_key(spec), "requeued"))
        for spec in rest:
            records.extend(run_group_subprocess([spec], store, logs_dir, failed_dir, timeout, threads, on_event,
                                                worker, executor=executor))
    order = {k: i for i, k in enumerate(keys)}
    records.sort(key=lambda r: order.get(r.key, len(order)))
    return records


if __name__ == "__main__":
    sys.exit(_serve_main(sys.argv[2:]) if sys.argv[1:2] == ["--serve"] else _worker_main(sys.argv[1:]))
