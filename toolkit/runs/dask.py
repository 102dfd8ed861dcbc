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
import time
import uuid
from collections.abc import Callable
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from toolkit.errors import ConfigError
from toolkit.progress import Phase
from toolkit.results.result import JobResult, failed_record, from_document, to_document
from toolkit.results.store import ResultStore
from toolkit.runs.display import JobEvent
from toolkit.runs.execute import execute_jobs
from toolkit.runs.jobs import JobSpec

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


def _dask_task(spec_dicts: list[dict[str, Any]], executor: str, topic: str | None = None
               ) -> list[tuple[dict[str, Any], dict[str, np.ndarray]]]:
    """Run on a Dask worker: execute the jobs, return each record as plain data (document, arrays).

    With a ``topic``, each job's start, phases and end are sent as events.
    """
    out: list[tuple[dict[str, Any], dict[str, np.ndarray]]] = []
    send = _event_sender(topic)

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


def run_dask(groups: list[list[JobSpec]], store: ResultStore, scheduler: str | None, timeout: float | None,
             arrived: Callable[[list[JobResult]], None],
             on_event: Callable[[JobEvent], None] | None = None, *, executor: str) -> tuple[str, ...]:
    """Submit each group to the cluster; the timeout counts from submission, per round of workers.

    Groups are given priorities in their order (the first runs first), so
    that the scheduler starts them in the runner's order (longest first).
    ``on_event`` receives the jobs' :class:`~toolkit.runs.display.JobEvent` s
    (start, phases, end) from the workers, on the client's event thread.
    Workers run the jobs by the job executor of the dotted name ``executor``
    (:func:`toolkit.runs.execute.resolve_executor`; the toolkit must be
    importable on them). Returns the addresses of the cluster's workers.

    A job whose task raises fails alone. When the cluster itself is lost (the
    scheduler closes, every future is cancelled), every unfinished job fails
    with that reason and the function returns, so that the caller still
    writes the leaderboard of the jobs that finished.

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
    futures: dict[Any, list[JobSpec]] = {}
    pending: set = set()
    workers: tuple[str, ...] = ()
    topic = None
    if on_event is not None:
        def handle(message: Any) -> None:
            event = _event_of(message)
            if event is not None:
                try:
                    on_event(event)
                except Exception as exc:  # noqa: BLE001
                    log.debug("progress event not delivered: %s", exc)

        try:
            topic = f"traj-toolkit-progress-{uuid.uuid4().hex}"
            client.subscribe_topic(topic, handle)
        except Exception as exc:  # noqa: BLE001 - without events, counts still come from the records
            log.debug("no progress events from the cluster: %s", exc)
            topic = None

    def lose_the_rest(exc: BaseException) -> None:
        """Fail every job not finished: those submitted and pending, and those never submitted."""
        lost = [s for f in pending for s in futures[f]] + [s for g in groups[len(futures):] for s in g]
        reason = f"the Dask cluster was lost before the job finished ({_one_line(exc)})"
        arrived([failed_record(s, reason) for s in lost])
        pending.clear()

    try:
        try:
            nthreads = client.nthreads()
            workers = tuple(sorted(str(w) for w in nthreads))
            slots = max(1, sum(nthreads.values()))
            deadline = {}
            now = time.monotonic()
            for i, g in enumerate(groups):
                f = client.submit(_dask_task, [s.to_dict() for s in g], executor, topic, pure=False,
                                  priority=len(groups) - i)
                futures[f] = g
                pending.add(f)
                if timeout is not None:
                    deadline[f] = now + timeout * (i // slots + 1)
        except Exception as exc:  # noqa: BLE001 - the cluster went away while jobs were submitted
            lose_the_rest(exc)
            return workers
        while pending:
            try:
                done, _ = wait(list(pending), timeout=0.5, return_when="FIRST_COMPLETED")
            except (TimeoutError, asyncio.TimeoutError):  # nothing finished within the poll interval
                done = set()
            except Exception as exc:  # noqa: BLE001 - futures cancelled, connection closed: the cluster is gone
                done = {f for f in pending if f.status in ("finished", "error")}
                _collect(done, futures, pending, store, arrived)
                lose_the_rest(exc)
                return workers
            if any(f.status == "cancelled" for f in done):
                _collect({f for f in done if f.status != "cancelled"}, futures, pending, store, arrived)
                lose_the_rest(RuntimeError("its futures were cancelled"))
                return workers
            _collect(done, futures, pending, store, arrived)
            if timeout is not None:
                t = time.monotonic()
                for fut in [f for f in pending if t > deadline[f]]:
                    pending.discard(fut)
                    fut.cancel()
                    arrived([failed_record(s, f"timed out after {timeout:g} s on the Dask cluster")
                             for s in futures[fut]])
    finally:
        if topic is not None:
            try:
                client.unsubscribe_topic(topic)
            except Exception:  # noqa: BLE001 - a lost cluster
                pass
        _close_quietly(client)
    return workers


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


def _collect(done: set, futures: dict, pending: set, store: ResultStore,
             arrived: Callable[[list[JobResult]], None]) -> None:
    """Records of finished futures: stored when they succeeded, failed when their task raised."""
    for fut in done:
        pending.discard(fut)
        group = futures[fut]
        try:
            docs = fut.result()
        except Exception as exc:  # noqa: BLE001 - a worker's failure fails only its jobs
            arrived([failed_record(s, f"dask worker failed: {_one_line(exc)}") for s in group])
            continue
        recs = []
        for doc, arrays in docs:
            rec = from_document(doc, {k: np.asarray(v) for k, v in arrays.items()})
            if rec.status == "ok":
                store.put(rec)
            recs.append(rec)
        arrived(recs)
