"""Exits and interrupts raised by a predictor's code, told apart from the user's own Ctrl-C.

A plug-in that calls ``sys.exit(0)`` raises :class:`SystemExit`, which is no
:class:`Exception`: left alone it would end the whole run (or a ``check``)
with exit code 0 and no message. The toolkit treats it as a failure of the
job or check it happened in (:func:`escape_reason` words it).

:class:`KeyboardInterrupt` is the user's Ctrl-C when SIGINT raised it, and
then it stops the run (rows already written are kept). A plug-in may raise
it itself; then it is a failure of that job like any other. While
:func:`watch_user_interrupts` is active (in the main thread: around each
job the runner executes in this process, and around ``check``), SIGINT is
noted before the interrupt is raised, so :func:`interrupted_by_user` can
tell the two apart. Where nothing watches (another thread, a caller's own
loop), every ``KeyboardInterrupt`` counts as the user's: a real Ctrl-C is
never swallowed.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["watch_user_interrupts", "interrupted_by_user", "escape_reason", "ESCAPES"]

#: The exceptions outside :class:`Exception` that a predictor's code may raise: exits and interrupts.
ESCAPES = (SystemExit, KeyboardInterrupt)

_watching = 0
_pressed = False


@contextmanager
def watch_user_interrupts() -> Iterator[None]:
    """Note each SIGINT delivered while active (main thread only; elsewhere a no-op), then act as before."""
    global _watching, _pressed
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)

    def noted(signum: int, frame: Any) -> None:
        global _pressed
        _pressed = True
        if callable(previous) and previous is not signal.default_int_handler:
            previous(signum, frame)
        else:
            raise KeyboardInterrupt

    if _watching == 0:
        _pressed = False
    replaced = previous not in (signal.SIG_IGN, None)  # ignored: no Ctrl-C can come, any interrupt is raised
    if replaced:
        signal.signal(signal.SIGINT, noted)
    _watching += 1
    try:
        yield
    finally:
        _watching -= 1
        if replaced:
            signal.signal(signal.SIGINT, previous)


def interrupted_by_user(exc: BaseException) -> bool:
    """Whether ``exc`` is the user's interrupt: a ``KeyboardInterrupt`` that SIGINT raised, or one nobody watched."""
    if not isinstance(exc, KeyboardInterrupt):
        return False
    return _pressed or _watching == 0 or threading.current_thread() is not threading.main_thread()


def escape_reason(exc: BaseException) -> str:
    """How a predictor's exit or interrupt is reported: ``called sys.exit(3)``, ``raised KeyboardInterrupt``."""
    if isinstance(exc, SystemExit):
        return f"called sys.exit({exc.code!r})"
    return f"raised {type(exc).__name__} (not a Ctrl-C)"
