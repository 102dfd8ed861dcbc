"""The run display: counts of jobs and one line per running job, live on a terminal.

:class:`RunProgress` is the state, a plain object the backends feed
(``started``, ``phase``, ``finished``, ``failed``, ``requeued``) and that
counts jobs done, running, failed and queued from each job's own state, so
the counts are right at every moment whatever the order of events (two
workers, retries, a record arriving after the worker already said so).
:func:`render_progress` draws it as a rich renderable; :class:`ProgressDisplay`
shows it: live on a terminal (redrawn four times a second), a plain line per
finished or failed job elsewhere (CI logs, pipes), nothing when quiet. The
display never fails a run: an error while drawing turns it off.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from toolkit.names import terminal_text
from toolkit.progress import Phase, describe_phase, is_quiet
from toolkit.runs.jobs import JobSpec

__all__ = ["RunProgress", "JobProgress", "JobEvent", "PhaseEvent", "render_progress", "ProgressDisplay", "job_label",
           "DISPLAY_MODES"]

log = logging.getLogger(__name__)

#: ``auto`` (live on a terminal, else lines), ``live``, ``lines``, ``off``.
DISPLAY_MODES = ("auto", "live", "lines", "off")
#: Job lines shown at most (the rest are counted).
MAX_JOB_LINES = 12

QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"


def job_label(spec: JobSpec) -> str:
    """``predictor · dataset · protocol[/fold]``, with the seed (when not 0) and the tag's values; control
    characters shown as escapes (:func:`toolkit.names.terminal_text`)."""
    protocol = spec.protocol + (f"/{spec.fold}" if spec.fold else "")
    parts = [spec.predictor, spec.dataset, protocol]
    extra = [f"{k}={v}" for k, v in sorted(spec.tag.items())] + ([f"seed {spec.seed}"] if spec.seed else [])
    return terminal_text(" · ".join(parts + extra))


@dataclass
class JobProgress:
    """One job's state: ``queued``, ``running``, ``done`` or ``failed``."""

    key: str
    label: str
    state: str = QUEUED
    stored: bool = False
    started_at: float | None = None
    ended_at: float | None = None
    phase: Phase | None = None
    error: str = ""


@dataclass(frozen=True)
class JobEvent:
    """What a backend learnt about a job: ``started``, ``phase`` (with ``phase``), ``ended`` (``status``, ``error``)
    or ``requeued``; ``seq`` numbers a worker's events."""

    seq: int
    key: str
    event: str
    phase: Phase | None = None
    status: str = ""
    error: str = ""


@dataclass(frozen=True)
class PhaseEvent:
    """One entry of :attr:`RunProgress.history`: a job's state change or reported phase."""

    key: str
    event: str  # "started", "phase", "done", "failed", "requeued"
    phase: Phase | None = None


@dataclass
class RunProgress:
    """The state of a run's display (thread-safe, no terminal needed).

    Parameters
    ----------
    clock : callable
        Wall-clock time in seconds (``time.time``); tests pass their own.
    on_change : callable, optional
        Called with ``(event, job)`` after each job's change (``"done"``,
        ``"failed"``, ...); its errors are ignored.
    """

    clock: Callable[[], float] = time.time
    on_change: Callable[[str, JobProgress], None] | None = None
    jobs: dict[str, JobProgress] = field(default_factory=dict)
    history: list[PhaseEvent] = field(default_factory=list)
    started_at: float = field(default=0.0)

    def __post_init__(self) -> None:
        self._lock = threading.RLock()
        self.started_at = self.started_at or self.clock()
        self._parallel = 0  # the most jobs seen running at once

    # ------------------------------------------------------------ feeding
    def add(self, key: str, label: str, *, stored: bool = False) -> None:
        """A job of the grid: queued, or done already when taken from the results store."""
        with self._lock:
            self.jobs[key] = JobProgress(key, label, DONE if stored else QUEUED, stored=stored)

    def _job(self, key: str) -> JobProgress:
        job = self.jobs.get(key)
        if job is None:  # a job the grid did not announce: show it anyway
            job = self.jobs[key] = JobProgress(key, key)
        return job

    def _changed(self, event: str, job: JobProgress, phase: Phase | None = None) -> None:
        self.history.append(PhaseEvent(job.key, event, phase))
        if self.on_change is not None:
            try:
                self.on_change(event, job)
            except Exception as exc:  # noqa: BLE001 - a display's error never reaches the run
                log.debug("progress listener failed: %s", exc)

    def started(self, key: str) -> None:
        """A worker began the job (its set-up: imports, data); a job already running or ended ignores it."""
        with self._lock:
            job = self._job(key)
            if job.state != QUEUED:
                return
            job.state, job.started_at, job.ended_at, job.error = RUNNING, self.clock(), None, ""
            job.phase = Phase("starting", at=job.started_at)
            self._parallel = max(self._parallel, sum(j.state == RUNNING for j in self.jobs.values()))
            self._changed("started", job)

    def phase(self, key: str, phase: Phase) -> None:
        """The job reported a phase (a job not yet started starts; one already ended ignores it)."""
        with self._lock:
            job = self._job(key)
            if job.state in (DONE, FAILED):
                return
            if job.state != RUNNING:
                self.started(key)
            job.phase = phase
            self._changed("phase", job, phase)

    def finished(self, key: str) -> None:
        """The job succeeded."""
        self._end(key, DONE, "")

    def failed(self, key: str, reason: str = "") -> None:
        """The job failed (``reason`` in one line)."""
        self._end(key, FAILED, reason)

    def _end(self, key: str, state: str, reason: str) -> None:
        with self._lock:
            job = self._job(key)
            if job.state == state:  # told twice (the worker, then its record): the first one counts
                job.error = reason or job.error
                return
            job.state, job.error = state, reason
            job.ended_at = self.clock()
            self._changed(state, job)

    def requeued(self, key: str) -> None:
        """The job goes back to the queue (its worker died before reaching it: it is retried)."""
        with self._lock:
            job = self._job(key)
            if job.state == QUEUED:
                return
            job.state, job.started_at, job.ended_at, job.phase = QUEUED, None, None, None
            self._changed("requeued", job)

    def apply(self, event: JobEvent) -> None:
        """Feed one :class:`JobEvent` (of a worker's progress file, a Dask event, the runner)."""
        if event.event == "started":
            self.started(event.key)
        elif event.event == "phase" and event.phase is not None:
            self.phase(event.key, event.phase)
        elif event.event == "ended":
            if event.status == "ok":
                self.finished(event.key)
            else:
                self.failed(event.key, event.error)
        elif event.event == "requeued":
            self.requeued(event.key)

    # ------------------------------------------------------------ reading
    def counts(self) -> dict[str, int]:
        """``total``, ``done``, ``stored`` (done, from the store), ``running``, ``failed``, ``queued``."""
        with self._lock:
            states = [j.state for j in self.jobs.values()]
            return {"total": len(states), "done": states.count(DONE),
                    "stored": sum(j.stored and j.state == DONE for j in self.jobs.values()),
                    "running": states.count(RUNNING), "failed": states.count(FAILED),
                    "queued": states.count(QUEUED)}

    def running(self) -> list[JobProgress]:
        """The running jobs, the longest-running first."""
        with self._lock:
            return sorted((j for j in self.jobs.values() if j.state == RUNNING), key=lambda j: j.started_at or 0.0)

    def phases_of(self, key: str) -> list[Phase]:
        """Every phase ``key`` reported, in order."""
        with self._lock:
            return [e.phase for e in self.history if e.key == key and e.phase is not None]

    def ended(self) -> int:
        """Jobs done or failed."""
        c = self.counts()
        return c["done"] + c["failed"]

    def eta(self, now: float | None = None) -> float | None:
        """Seconds until the last queued or running job is expected to end, or ``None`` before any estimate.

        Each job is expected to take the mean duration of the jobs of the same
        predictor computed so far in this run (else the mean of every computed
        job; jobs from the results store do not count); a running job has that
        expectation minus its elapsed time left (at least none). The work left
        is shared by as many workers as have run at once so far.
        """
        now = self.clock() if now is None else now
        with self._lock:
            durations: dict[str, list[float]] = {}
            for j in self.jobs.values():
                if j.state == DONE and not j.stored and j.started_at is not None and j.ended_at is not None:
                    durations.setdefault(_predictor_of(j.label), []).append(max(j.ended_at - j.started_at, 0.0))
            if not durations:
                return None
            overall = sum(sum(d) for d in durations.values()) / sum(len(d) for d in durations.values())

            def expected(job: JobProgress) -> float:
                d = durations.get(_predictor_of(job.label))
                return sum(d) / len(d) if d else overall

            left = 0.0
            for j in self.jobs.values():
                if j.state == QUEUED:
                    left += expected(j)
                elif j.state == RUNNING:
                    left += max(expected(j) - (now - (j.started_at or now)), 0.0)
            return left / max(self._parallel, 1)


def _predictor_of(label: str) -> str:
    return label.split(" · ", 1)[0]


def _eta_text(state: RunProgress, now: float | None = None) -> str:
    eta = state.eta(now)
    return "" if eta is None or state.counts()["queued"] + state.counts()["running"] == 0 else f"eta {_clock(eta)}"


def _clock(seconds: float) -> str:
    seconds = max(0, int(seconds))
    h, rest = divmod(seconds, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


def render_progress(state: RunProgress, now: float | None = None, *, width: int | None = None) -> RenderableType:
    """The display of ``state``: a bar with the counts, then one line per running job.

    ::

        jobs ━━━━━━━━━━━━━━━━━━━━━━━━━━━━━━━ 31/33 done 31 (28 stored) · running 2 · failed 0 · queued 0
          lstm · zara1 · within       training epoch 3/5  loss 0.412  val 0.398   0:12
          kalman-cv · zara1 · within  predicting                                0:01
          elapsed 1:04 · eta 0:09

    The estimate of the time left (:meth:`RunProgress.eta`) appears once a
    job has been computed.

    Parameters
    ----------
    state : RunProgress
    now : float, optional
        The time of the frame (default: ``state.clock()``).
    width : int, optional
        Width of the bar (default 30).
    """
    now = state.clock() if now is None else now
    c = state.counts()
    header = Table.grid(padding=(0, 1))
    header.add_column()
    header.add_column(width=width or 30)
    header.add_column()
    header.add_column()
    counts = Text.assemble(
        ("done ", "bold"), (f"{c['done']}", "green"), (f" ({c['stored']} stored)" if c["stored"] else "", "dim"),
        " · ", ("running ", "bold"), (f"{c['running']}", "cyan"),
        " · ", ("failed ", "bold"), (f"{c['failed']}", "red" if c["failed"] else ""), " · ",
        ("queued ", "bold"), f"{c['queued']}",
    )
    header.add_row(Text("jobs", style="bold"), ProgressBar(total=max(c["total"], 1), completed=c["done"] + c["failed"]),
                   Text(f"{c['done'] + c['failed']}/{c['total']}"), counts)
    parts: list[RenderableType] = [header]
    lines = Table.grid(padding=(0, 2))
    lines.add_column(no_wrap=True, overflow="ellipsis")
    lines.add_column(no_wrap=True, overflow="ellipsis")
    lines.add_column(justify="right", no_wrap=True)
    running = state.running()
    for job in running[:MAX_JOB_LINES]:
        phase = describe_phase(job.phase) if job.phase is not None else "starting"
        lines.add_row(Text("  " + terminal_text(job.label)), Text(phase, style="cyan"),
                      _clock(now - (job.started_at or now)))
    if len(running) > MAX_JOB_LINES:
        lines.add_row(Text(f"  ... and {len(running) - MAX_JOB_LINES} more running"), "", "")
    if running:
        parts.append(lines)
    eta = _eta_text(state, now)
    parts.append(Text(f"  elapsed {_clock(now - state.started_at)}" + (f" · {eta}" if eta else ""), style="dim"))
    return Group(*parts)


def _end_line(state: RunProgress, event: str, job: JobProgress) -> str:
    seconds = (job.ended_at or 0.0) - (job.started_at or job.ended_at or 0.0)
    c = state.counts()
    head = f"[{c['done'] + c['failed']}/{c['total']}]"
    label = terminal_text(job.label)
    if event == DONE:
        eta = _eta_text(state)
        return f"{head} done    {label} ({seconds:.1f} s)" + (f", {eta}" if eta else "")
    return f"{head} FAILED  {label}: {terminal_text(job.error)}"


class ProgressDisplay:
    """Shows a :class:`RunProgress`: live on a terminal, a line per ended job elsewhere, or nothing.

    Parameters
    ----------
    state : RunProgress
        Its ``on_change`` is taken over by the display.
    mode : str
        One of :data:`DISPLAY_MODES`; ``auto`` is ``live`` when standard error
        is a terminal, else ``lines``; quiet mode (:func:`toolkit.progress.set_quiet`)
        is ``off``.
    console : rich.console.Console, optional
        Where to draw (default: standard error).

    Use as a context manager: the live display stops on leaving, also on
    errors and Ctrl-C.
    """

    def __init__(self, state: RunProgress, mode: str = "auto", console: Console | None = None) -> None:
        self.state = state
        self.console = console or Console(stderr=True)
        if is_quiet():
            mode = "off"
        if mode == "auto":
            mode = "live" if self.console.is_terminal and not self.console.is_dumb_terminal else "lines"
        self.mode = mode if mode in DISPLAY_MODES else "lines"
        self._live: Live | None = None
        if self.mode != "off":
            state.on_change = self._changed

    def _renderable(self) -> RenderableType:
        try:
            return render_progress(self.state)
        except Exception as exc:  # noqa: BLE001 - a frame that cannot be drawn is a short line, never a crash
            return Text(f"jobs: {self.state.ended()}/{len(self.state.jobs)} ended ({type(exc).__name__})")

    def _changed(self, event: str, job: JobProgress) -> None:
        if event == DONE and self.mode == "lines" or event == FAILED and self.mode in ("lines", "live"):
            self._safely(lambda: self.console.print(_end_line(self.state, event, job), markup=False,
                                                    highlight=False, soft_wrap=True))

    def _safely(self, action: Callable[[], Any]) -> None:
        try:
            action()
        except Exception as exc:  # noqa: BLE001 - the display turns itself off rather than fail the run
            log.debug("progress display disabled: %s: %s", type(exc).__name__, exc)
            self.mode = "off"
            self.state.on_change = None
            self._stop_live()

    def start(self) -> ProgressDisplay:
        """Start drawing (``live``: a thread redraws four times a second)."""
        if self.mode == "live":
            def begin() -> None:
                self._live = Live(get_renderable=self._renderable, console=self.console, refresh_per_second=4,
                                  transient=True, redirect_stdout=True, redirect_stderr=True)
                self._live.start()
            self._safely(begin)
        elif self.mode == "lines":
            c = self.state.counts()
            self._safely(lambda: self.console.print(
                f"{c['total']} job(s): {c['stored']} from the results store, {c['queued']} to run",
                markup=False, highlight=False))
        return self

    def _stop_live(self) -> None:
        live, self._live = self._live, None
        if live is not None:
            try:
                live.stop()
            except Exception as exc:  # noqa: BLE001
                log.debug("could not stop the live display: %s", exc)

    def stop(self) -> None:
        """Stop drawing (idempotent)."""
        self._stop_live()
        if self.state.on_change == self._changed:
            self.state.on_change = None

    def __enter__(self) -> ProgressDisplay:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
