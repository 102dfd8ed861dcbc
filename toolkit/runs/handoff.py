"""Handing items to a callback in a thread of its own, in order: what the runner and its workers do beside a job.

A worker writes each job's record (tens of megabytes for a large scene,
synced to disk) while it runs the next job; the runner hands the records it
read to ``on_record`` while the slot's next group runs. Both are a
:class:`HandOff`.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from types import TracebackType
from typing import Any

__all__ = ["HandOff"]


class HandOff:
    """Calls ``fn`` on each item :meth:`put`, in a thread of its own, in the order put.

    :meth:`close` (or leaving the ``with`` block) waits until every item put
    has been handed on, then raises the first exception of ``fn``; leaving
    the block by an exception does not raise ``fn``'s (the block's own wins).

    Parameters
    ----------
    fn : callable
        Called with each item.
    name : str
        The thread's name.
    stop_after_error : bool
        After an exception of ``fn``, hand nothing more on and raise it from
        the next :meth:`put` (as when the caller called ``fn`` itself); else
        every item is still handed on (a failing callback loses none).
    threaded : bool
        ``False``: :meth:`put` calls ``fn`` at once, in the caller's thread.
    """

    def __init__(self, fn: Callable[[Any], None], *, name: str, stop_after_error: bool = False,
                 threaded: bool = True) -> None:
        self._fn = fn
        self._stop = stop_after_error
        self._error: BaseException | None = None
        self._queue: queue.SimpleQueue[tuple[Any] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True) if threaded else None
        if self._thread is not None:
            self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._stop and self._error is not None:
                continue
            try:
                self._fn(item[0])
            except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread
                if self._error is None:
                    self._error = exc

    def put(self, item: Any) -> None:
        """Hand ``item`` on (at once when not threaded); with ``stop_after_error``, raise an earlier item's error."""
        if self._thread is None:
            self._fn(item)
            return
        if self._stop and self._error is not None:
            raise self._error
        self._queue.put((item,))

    def close(self, *, reraise: bool = True) -> None:
        """Wait until every item put has been handed on; then raise the first error of ``fn`` (with ``reraise``)."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
        if reraise and self._error is not None:
            raise self._error

    def __enter__(self) -> HandOff:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(reraise=exc is None)
