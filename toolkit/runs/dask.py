"""The Dask backend: the same jobs on an existing ``dask.distributed`` cluster; this process writes the store.

Progress travels as cluster events: the task on a worker logs each job's
start, reported phases and end under a topic of this run
(``Worker.log_event``), to which this process subscribes
(``Client.subscribe_topic``); a worker that cannot send them only costs the
display its news.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from toolkit.errors import ConfigError
from toolkit.progress import Phase
from toolkit.results.result import JobResult, failed_record, from_document, to_document
from toolkit.results.store import ResultStore
from toolkit.runs.display import JobEvent
from toolkit.runs.execute import execute_jobs
from toolkit.runs.jobs import JobSpec, job_key

__all__ = ["run_dask", "check_scheduler_address"]

log = logging.getLogger(__name__)


def check_scheduler_address(address: str | None) -> str:
    """A Dask scheduler address ``tcp://HOST:PORT`` (or ``tls://``; ``HOST:PORT`` means tcp), checked by its form.

    ``inproc://...`` addresses (a cluster inside this process, as
    ``LocalCluster(processes=False)`` makes) are passed through unchanged.

    Raises
    ------
    ConfigError
        When it is missing or not of that form (nothing is contacted here).
    """
    if not address:
        raise ConfigError("the dask backend needs --scheduler tcp://HOST:PORT (the address of a running scheduler)")
    if address.startswith("inproc://") and len(address) > len("inproc://"):
        return address
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or not port or parts.path not in ("", "/"):
        raise ConfigError(f"--scheduler {address!r} is not an address like tcp://127.0.0.1:8786")
    return f"{parts.scheme}://{parts.hostname}:{port}"


def _event_sender(topic: str | None) -> Callable[[dict[str, Any]], None]:
    """Send plain-data events to the client under ``topic`` from the Dask worker running this task."""
    worker = None
    if topic:
        try:
            from dask.distributed import get_worker

            worker = get_worker()
        except Exception:  # noqa: BLE001 - not on a worker (or an old dask): no events
            worker = None

    def send(msg: dict[str, Any]) -> None:
        if worker is not None:
            try:
                worker.log_event(topic, msg)
            except Exception as exc:  # noqa: BLE001 - progress never fails a job
                log.debug("progress event not sent: %s", exc)
    return send


def _dask_task(spec_dicts: list[dict[str, Any]], executor: str, topic: str | None = None, attempt: str = ""
               ) -> list[tuple[dict[str, Any], dict[str, np.ndarray]]]:
    """Run on a Dask worker: execute the jobs, return each record as plain data (document, arrays).

    With a ``topic``, each job's start, phases and end are sent as events,
    labelled with ``attempt`` (so that the client tells which task ran what).
    """
    out: list[tuple[dict[str, Any], dict[str, np.ndarray]]] = []
    raw = _event_sender(topic)

    def send(msg: dict[str, Any]) -> None:
        raw({**msg, "attempt": attempt})

    def keep(rec: JobResult) -> None:
        send({"key": rec.key, "event": "ended", "status": rec.status, "error": rec.error[:300]})
        out.append((to_document(rec), rec.arrays))

    try:
        from distributed import get_worker  # on a worker, dask is there

        worker = str(get_worker().address)
    except (ImportError, ValueError):  # not on a worker (called directly)
        worker = ""
    execute_jobs([JobSpec.from_dict(d) for d in spec_dicts], executor, keep,
                 on_start=lambda key: send({"key": key, "event": "started"}),
                 on_phase=lambda key, phase: send({"key": key, "event": "phase", **phase.to_dict()}),
                 worker=worker)
    return out


def _event_of(message: Any) -> JobEvent | None:
    """The :class:`JobEvent` of a cluster event ``(time, msg)``; ``None`` when malformed."""
    try:
        msg = message[1] if isinstance(message, (tuple, list)) else message
        kind = str(msg["event"])
        return JobEvent(0, str(msg["key"]), kind, Phase.from_dict(msg) if kind == "phase" else None,
                        str(msg.get("status", "")), str(msg.get("error", "")))
    except Exception:  # noqa: BLE001
        return None


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:200]}".rstrip(": ")


#: Seconds a run waits for a worker when the cluster has none (all lost, restarting) before the jobs left fail.
NO_WORKER_PATIENCE = 120.0

#: Seconds a nanny is given to restart the worker of a job that timed out.
RESTART_TIMEOUT = 60.0


@dataclass
class _Task:
    """A group of jobs submitted to one thread of one worker, and what the worker's events said of it."""

    group: list[JobSpec]
    worker: str
    attempt: str
    since: float  # monotonic time the job running (or about to run) began: the clock of its timeout
    running: str | None = None  # key of the job started and not ended
    ended: set[str] = field(default_factory=set)


def run_dask(groups: list[list[JobSpec]], store: ResultStore, scheduler: str | None, timeout: float | None,
             arrived: Callable[[list[JobResult]], None],
             on_event: Callable[[JobEvent], None] | None = None, *, executor: str) -> tuple[str, ...]:
    """Run each group on a thread of a cluster worker chosen here; the timeout counts per job, from its start.

    Groups start in their order (the runner's: longest first), each pinned
    to a free worker thread, so that no job waits on a worker behind another
    one and each job's clock starts when it does. The workers report each
    job's start, phases and end as events; ``on_event`` receives them as
    :class:`~toolkit.runs.display.JobEvent` s (on the client's event thread).
    Workers run the jobs by the job executor of the dotted name ``executor``
    (:func:`toolkit.runs.execute.resolve_executor`; the toolkit must be
    importable on them). Returns the addresses of the cluster's workers.

    One job cannot take others down with it:

    * A worker that dies (the job ended its process, crashed it, ran it out
      of memory) charges the job it was running; that job is retried once,
      alone, on another worker, and fails when its worker dies again, naming
      both. The other jobs of its group run again (their records were lost
      with the worker), uncharged.
    * A job running longer than ``timeout`` fails alone; its worker is
      restarted through its nanny (a cancelled Dask task keeps running in its
      thread), or closed when it has none (no more jobs are placed on it),
      and the other jobs of its group, and of other groups on that worker,
      run again.
    * A job whose task raises fails with its group.

    When the cluster itself is lost (the scheduler closes, every future is
    cancelled, no worker is left for :data:`NO_WORKER_PATIENCE` seconds),
    every unfinished job fails with that reason and the function returns, so
    that the caller still writes the leaderboard of the jobs that finished.

    Raises
    ------
    ConfigError
        The dask extra is missing, or the scheduler address is missing,
        malformed or unreachable (one line).
    """
    try:
        from dask.distributed import Client, wait
    except ImportError:
        raise ConfigError("the dask backend needs the 'dask' extra: pip install 'traj-toolkit[dask]'") from None
    scheduler = check_scheduler_address(scheduler)
    failure = ""
    try:
        client = Client(scheduler, timeout=30)
    except (OSError, TimeoutError) as exc:
        failure = f"cannot reach the Dask scheduler at {scheduler}: {_one_line(exc)}"
    except Exception as exc:  # noqa: BLE001 - a malformed address raises ValueError, TypeError, ...
        failure = f"bad --scheduler {scheduler!r}: {_one_line(exc)}"
    if failure:
        # A half-made Client closes itself when it is collected; let that happen now, outside the
        # lock of the next Client's start (collected there, it deadlocks the event loop runner).
        gc.collect()
        raise ConfigError(failure)
    queue: deque[list[JobSpec]] = deque(groups)
    tasks: dict[Any, _Task] = {}  # future -> its task
    by_attempt: dict[str, _Task] = {}
    lock = threading.Lock()
    keys: dict[int, str] = {}
    lost_on: dict[str, list[str]] = {}  # job key -> the workers that died while it ran
    avoid_for: dict[str, set[str]] = {}  # job key -> those workers' addresses and names (a nanny keeps its name)
    names: dict[str, str] = {}  # worker address -> its name
    blocked: set[str] = set()  # workers that could not be restarted: a timed-out job may still hold a thread
    workers: tuple[str, ...] = ()

    def key(spec: JobSpec) -> str:
        if id(spec) not in keys:
            keys[id(spec)] = job_key(spec)
        return keys[id(spec)]

    def handle(message: Any) -> None:
        event = _event_of(message)
        if event is None:
            return
        msg = message[1] if isinstance(message, (tuple, list)) else message
        with lock:
            task = by_attempt.get(str(msg.get("attempt", ""))) if isinstance(msg, dict) else None
            if task is not None:
                if event.event == "started":
                    task.running, task.since = event.key, time.monotonic()
                elif event.event == "ended":
                    task.ended.add(event.key)
                    if task.running == event.key:
                        task.running, task.since = None, time.monotonic()
        if task is not None and on_event is not None:  # a task given up on says nothing more
            try:
                on_event(event)
            except Exception as exc:  # noqa: BLE001
                log.debug("progress event not delivered: %s", exc)

    def tell(specs: list[JobSpec], kind: str) -> None:
        if on_event is not None:
            for s in specs:
                try:
                    on_event(JobEvent(0, key(s), kind))
                except Exception as exc:  # noqa: BLE001
                    log.debug("progress event not delivered: %s", exc)

    topic = None
    try:
        topic = f"traj-toolkit-progress-{uuid.uuid4().hex}"
        client.subscribe_topic(topic, handle)
    except Exception as exc:  # noqa: BLE001 - without events, a lost group blames its first job
        log.debug("no progress events from the cluster: %s", exc)
        topic = None

    def drop(fut: Any) -> _Task:
        with lock:
            task = tasks.pop(fut)
            by_attempt.pop(task.attempt, None)
        try:
            fut.cancel()
        except Exception:  # noqa: BLE001 - a lost cluster
            pass
        return task

    def culprit_of(task: _Task) -> JobSpec | None:
        """The job the task was running: the one started and not ended, else the first not ended (if any)."""
        with lock:
            running, ended = task.running, set(task.ended)
        return next((s for s in task.group if key(s) == running), None) or next(
            (s for s in task.group if key(s) not in ended), None)

    def requeue(specs: list[JobSpec]) -> None:
        if specs:
            tell(specs, "requeued")
            queue.appendleft(specs)

    def worker_lost(fut: Any) -> None:
        """The task's worker died: charge the job it ran (retried once, alone), run the others again."""
        task = drop(fut)
        culprit = culprit_of(task)
        requeue([s for s in task.group if s is not culprit])
        if culprit is None:  # every job had ended: the records were lost with the worker, no job is to blame
            return
        where = lost_on.setdefault(key(culprit), [])
        where.append(task.worker)
        avoid_for.setdefault(key(culprit), set()).update({task.worker, names.get(task.worker, task.worker)})
        if len(where) < 2:
            tell([culprit], "requeued")
            queue.append([culprit])  # after the others: what it takes down next is as little as can be
        else:
            arrived([failed_record(culprit, f"the Dask worker running it died, on {where[0]} and again on "
                                            f"{where[1]} (the job ends or crashes its process); not retried again")])

    def timed_out(fut: Any) -> None:
        """The task's running job exceeded the timeout: it fails; its worker is restarted; the others run again."""
        task = drop(fut)
        culprit = culprit_of(task)
        for other in [f for f, t in tasks.items() if t.worker == task.worker]:  # the restart ends them too
            requeue(drop(other).group)
        requeue([s for s in task.group if s is not culprit])
        after, restarted = _restart(client, task.worker)
        if not restarted:
            blocked.add(task.worker)
        if culprit is not None:
            arrived([failed_record(culprit, f"timed out after {timeout:g} s on the Dask cluster; {after}")])

    def lose_the_rest(exc: BaseException | str) -> None:
        """Fail every job not finished: those submitted and pending, and those never submitted."""
        lost = [s for t in tasks.values() for s in t.group] + [s for g in queue for s in g]
        why = exc if isinstance(exc, str) else _one_line(exc)
        arrived([failed_record(s, f"the Dask cluster was lost before the job finished ({why})") for s in lost])
        with lock:
            tasks.clear()
        queue.clear()

    def place(alive: dict[str, int]) -> None:
        """Submit queued groups to free worker threads, in queue order; a retried job avoids where it was lost."""
        free = {w: n - sum(t.worker == w for t in tasks.values()) for w, n in alive.items()}
        for group in list(queue):
            if not any(k > 0 for k in free.values()):
                return
            avoid = {w for s in group for w in avoid_for.get(key(s), ())}
            shunned = {w for w in alive if w in avoid or names.get(w, w) in avoid}
            options = [w for w, k in free.items() if k > 0 and w not in shunned]
            if not options and len(shunned) == len(alive):  # nowhere else to go
                options = [w for w, k in free.items() if k > 0]
            if not options:
                continue
            w = max(options, key=lambda a: free[a])
            attempt = uuid.uuid4().hex
            task = _Task(group, w, attempt, time.monotonic())
            with lock:
                by_attempt[attempt] = task
            fut = client.submit(_dask_task, [s.to_dict() for s in group], executor, topic, attempt, pure=False,
                                workers=[w], allow_other_workers=False)
            with lock:
                tasks[fut] = task
            queue.remove(group)
            free[w] -= 1

    try:
        last_seen = time.monotonic()
        while queue or tasks:
            if client.status != "running" or any(f.status == "cancelled" for f in tasks):
                # the connection to the scheduler dropped (a reconnection cancels every future)
                _collect({f for f in tasks if f.status in ("finished", "error")}, tasks, drop, store, arrived,
                         worker_lost)
                lose_the_rest(RuntimeError("the connection to its scheduler was lost"))
                return workers
            try:
                info = client.scheduler_info()["workers"]
                alive = {str(w): int(d.get("nthreads", 1)) for w, d in info.items() if str(w) not in blocked}
                names.update({str(w): str(d.get("name", w)) for w, d in info.items()})
                if not workers:
                    workers = tuple(sorted(alive))
                now = time.monotonic()
                if alive:
                    last_seen = now
                elif now - last_seen > NO_WORKER_PATIENCE:
                    closed = (f"; {len(blocked)} closed by this run after a job timed out, with no nanny to restart "
                              "them" if blocked else "")
                    lose_the_rest(f"no worker left in it for {NO_WORKER_PATIENCE:g} s{closed}")
                    return workers
                for fut in [f for f, t in tasks.items() if t.worker not in alive]:
                    worker_lost(fut)
                if timeout is not None:
                    for fut in [f for f, t in tasks.items() if now - t.since > timeout]:
                        if fut in tasks:  # not ended by another's restart
                            timed_out(fut)
                place(alive)
            except Exception as exc:  # noqa: BLE001 - the cluster went away while jobs were placed
                lose_the_rest(exc)
                return workers
            if not tasks:
                time.sleep(0.25)
                continue
            try:
                done, _ = wait(list(tasks), timeout=0.5, return_when="FIRST_COMPLETED")
            except (TimeoutError, asyncio.TimeoutError):  # nothing finished within the poll interval
                done = set()
            except Exception as exc:  # noqa: BLE001 - futures cancelled, connection closed: the cluster is gone
                _collect({f for f in tasks if f.status in ("finished", "error")}, tasks, drop, store, arrived,
                         worker_lost)
                lose_the_rest(exc)
                return workers
            if any(f.status == "cancelled" for f in done if f in tasks):
                _collect({f for f in done if f.status != "cancelled"}, tasks, drop, store, arrived, worker_lost)
                lose_the_rest(RuntimeError("its futures were cancelled"))
                return workers
            _collect(done, tasks, drop, store, arrived, worker_lost)
    finally:
        if topic is not None:
            try:
                client.unsubscribe_topic(topic)
            except Exception:  # noqa: BLE001 - a lost cluster
                pass
        _close_quietly(client)
    return workers


def _restart(client: Any, worker: str) -> tuple[str, bool]:
    """Restart ``worker`` through its nanny (a thread cannot be stopped otherwise).

    A worker without a nanny is closed instead. Returns what became of it, in
    words, and whether it was restarted (else the run places no more jobs on it).
    """
    try:
        status = client.restart_workers([worker], timeout=RESTART_TIMEOUT, raise_for_error=False).get(worker, "")
    except Exception as exc:  # noqa: BLE001 - no nanny (ValueError), an old dask, a lost cluster
        status = _one_line(exc)
    if status == "OK":
        return f"its worker {worker} was restarted", True
    try:
        client.retire_workers([worker], close_workers=True)
    except Exception as exc:  # noqa: BLE001
        return f"its worker {worker} could not be restarted ({status}) nor closed ({_one_line(exc)})", False
    if status == "removed" or "nanny" in status:
        return f"its worker {worker} has no nanny to restart it and was closed", False
    return f"its worker {worker} could not be restarted ({status}) and was closed", False


def _close_quietly(client: Any) -> None:
    """Close a client; of a lost cluster, without the tracebacks dask logs for its cancelled reconnection."""
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        client.close()
    except Exception:  # noqa: BLE001 - closing a client of a lost cluster may fail too
        pass
    finally:
        quiet.setLevel(level)


def _collect(done: set, tasks: dict, drop: Callable[[Any], Any], store: ResultStore,
             arrived: Callable[[list[JobResult]], None], worker_lost: Callable[[Any], None]) -> None:
    """Records of finished futures: stored when they succeeded, failed when their task raised.

    A task the scheduler gave up because its workers died (``KilledWorker``) is a lost worker.
    """
    for fut in done:
        if fut not in tasks:
            continue
        try:
            docs = fut.result()
        except Exception as exc:  # noqa: BLE001 - a worker's failure fails only its jobs
            if type(exc).__name__ == "KilledWorker":
                worker_lost(fut)
                continue
            group = drop(fut).group
            arrived([failed_record(s, f"dask worker failed: {_one_line(exc)}") for s in group])
            continue
        drop(fut)
        recs = []
        for doc, arrays in docs:
            rec = from_document(doc, {k: np.asarray(v) for k, v in arrays.items()})
            if rec.status == "ok":
                store.put(rec)
            recs.append(rec)
        arrived(recs)
