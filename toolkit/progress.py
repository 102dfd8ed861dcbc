"""Progress of the toolkit: the phase hook every predictor may report through, and quiet mode.

A job tells whoever runs it what it is doing through :func:`report_phase`:

```python
from toolkit.progress import report_phase

for epoch in range(1, epochs + 1):
    ...
    report_phase("training", step=epoch, total=epochs, loss=train_loss, val_loss=val_loss)
```

The runner installs a reporter (:func:`phase_reporter`) around each job (the
local backend's worker sends phases to the parent process, the inline
backend shows them directly, the Dask backend sends them as cluster
events); outside a run, :func:`report_phase` does nothing. It never raises,
and a reporter that fails is ignored, so reporting can never fail a job.

The run display itself (counts of jobs, one line per running job) is
:mod:`toolkit.runs.display`; :func:`progress_bar` is the plain tqdm bar of
one-off tasks (downloads).
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Phase", "report_phase", "phase_reporter", "describe_phase", "progress_bar", "set_quiet", "is_quiet"]

log = logging.getLogger(__name__)

_QUIET = os.environ.get("TRAJ_QUIET", "") not in ("", "0")


def set_quiet(quiet: bool) -> None:
    """Silence (or restore) every progress display and bar of the process."""
    global _QUIET
    _QUIET = bool(quiet)


def is_quiet() -> bool:
    """Whether :func:`set_quiet` (or ``TRAJ_QUIET=1``) silenced progress displays."""
    return _QUIET


def _number(value: Any) -> float | None:
    """A finite float, else ``None`` (a loss that is NaN or not a number is not shown)."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _count(value: Any) -> int | None:
    try:
        return None if value is None else int(value)
    except (TypeError, ValueError):
        return None


@dataclass(frozen=True)
class Phase:
    """What a job is doing now.

    Parameters
    ----------
    name : str
        ``loading`` (data, windows), ``fitting``, ``training``, ``predicting``,
        ``scoring``, or any short word of a predictor's own.
    step, total : int, optional
        Progress within the phase (e.g. epoch ``step`` of ``total``).
    loss, val_loss : float, optional
        Training and validation loss of the last step.
    at : float
        Wall-clock time (``time.time()``) of the report.
    """

    name: str
    step: int | None = None
    total: int | None = None
    loss: float | None = None
    val_loss: float | None = None
    at: float = field(default_factory=time.time)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (``None`` fields left out)."""
        d = {"phase": self.name, "step": self.step, "total": self.total, "loss": self.loss,
             "val_loss": self.val_loss, "at": self.at}
        return {k: v for k, v in d.items() if v is not None}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Phase:
        """The phase of :meth:`to_dict`'s data; tolerant of missing or malformed fields."""
        at = _number(d.get("at"))
        return Phase(str(d.get("phase", "")), _count(d.get("step")), _count(d.get("total")),
                     _number(d.get("loss")), _number(d.get("val_loss")), time.time() if at is None else at)


def describe_phase(phase: Phase) -> str:
    """One short line: ``training epoch 3/5  loss 0.412  val 0.398``, ``predicting``, ``step 2/9``..."""
    text = phase.name or "running"
    if phase.step is not None:
        unit = " epoch" if phase.name == "training" else ""
        text += f"{unit} {phase.step}" + (f"/{phase.total}" if phase.total is not None else "")
    if phase.loss is not None:
        text += f"  loss {phase.loss:.3f}"
    if phase.val_loss is not None:
        text += f"  val {phase.val_loss:.3f}"
    return text


Reporter = Callable[[Phase], None]
_REPORTER: ContextVar[Reporter | None] = ContextVar("traj_toolkit_phase_reporter", default=None)


def report_phase(name: str, *, step: int | None = None, total: int | None = None, loss: float | None = None,
                 val_loss: float | None = None) -> None:
    """Tell the run what the current job is doing (a no-op outside a run; never raises).

    Parameters
    ----------
    name : str
        The phase: ``loading``, ``fitting``, ``training``, ``predicting``,
        ``scoring``, or a short word of a predictor's own.
    step, total : int, optional
        Progress within the phase, e.g. the epoch and the number of epochs.
    loss, val_loss : float, optional
        Losses of the last step (non-finite values are not shown).
    """
    reporter = _REPORTER.get()
    if reporter is None:
        return
    try:
        reporter(Phase(str(name), _count(step), _count(total), _number(loss), _number(val_loss)))
    except Exception as exc:  # noqa: BLE001 - reporting progress must never fail a job
        log.debug("progress reporter failed: %s: %s", type(exc).__name__, exc)


@contextmanager
def phase_reporter(reporter: Reporter | None) -> Iterator[None]:
    """Send the :func:`report_phase` calls of this context (this thread or task) to ``reporter``.

    ``None`` silences reports within the context.
    """
    token = _REPORTER.set(reporter)
    try:
        yield
    finally:
        _REPORTER.reset(token)


def progress_bar(*, total: int | None = None, desc: str = "", disable: bool = False, **kwargs: Any):
    """A tqdm progress bar on standard error, silent when :func:`set_quiet` was called or ``disable`` is true.

    Returns
    -------
    tqdm.tqdm
        Use as a context manager; ``update`` and ``set_postfix`` as usual.
    """
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=disable or _QUIET, leave=False, dynamic_ncols=True, **kwargs)
