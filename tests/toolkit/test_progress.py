"""The phase hook, the run display's state, its rendering and the worker's progress file (no terminal needed)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest
from rich.console import Console

import toolkit.progress
from toolkit.progress import Phase, describe_phase, phase_reporter, report_phase
from toolkit.results.result import failed_record
from toolkit.runs.display import JobEvent, ProgressDisplay, RunProgress, job_label, render_progress
from toolkit.runs.jobs import JobSpec
from toolkit.runs.local import KEPT_EVENTS, _ProgressWriter, read_progress


@pytest.fixture
def loud(monkeypatch):
    """Progress displays on (the test suite runs quiet)."""
    monkeypatch.setattr(toolkit.progress, "_QUIET", False)


class Clock:
    """A clock the test moves by hand."""

    def __init__(self, now: float = 1000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def test_report_phase_reaches_the_installed_reporter_only_and_never_raises() -> None:
    seen: list[Phase] = []
    report_phase("ignored")  # no reporter: nothing happens
    with phase_reporter(seen.append):
        report_phase("training", step=2, total=5, loss=0.5, val_loss=float("nan"))
        with phase_reporter(None):
            report_phase("silenced")
        report_phase("predicting")
    report_phase("after")
    assert [p.name for p in seen] == ["training", "predicting"]
    assert (seen[0].step, seen[0].total, seen[0].loss, seen[0].val_loss) == (2, 5, 0.5, None)

    def broken(phase: Phase) -> None:
        raise RuntimeError("display is gone")

    with phase_reporter(broken):
        report_phase("training", step=1)  # must not raise


def test_describe_phase() -> None:
    assert describe_phase(Phase("training", 3, 5, 0.4123, 0.398)) == "training epoch 3/5  loss 0.412  val 0.398"
    assert describe_phase(Phase("training", total=5)) == "training"
    assert describe_phase(Phase("predicting")) == "predicting"
    assert describe_phase(Phase("sampling", 2, 9)) == "sampling 2/9"


def test_job_label_names_predictor_dataset_protocol_fold_tag_and_seed() -> None:
    assert job_label(JobSpec("zara1", "within", "lstm")) == "lstm · zara1 · within"
    assert job_label(JobSpec("mine", "loo", "cv", seed=2, fold="b.txt", tag={"sweep_value": 0.3})) == \
        "cv · mine · loo/b.txt · sweep_value=0.3 · seed 2"


def test_counts_are_right_at_every_step_with_two_concurrent_jobs_a_failure_and_a_retry() -> None:
    clock = Clock()
    state = RunProgress(clock=clock)
    for key in "abcde":
        state.add(key, f"job {key}", stored=key == "e")

    def counts() -> tuple[int, int, int, int]:
        c = state.counts()
        assert c["done"] + c["running"] + c["failed"] + c["queued"] == c["total"] == 5
        return c["done"], c["running"], c["failed"], c["queued"]

    assert counts() == (1, 0, 0, 4) and state.counts()["stored"] == 1
    state.started("a")
    state.started("b")  # two workers at once
    assert counts() == (1, 2, 0, 2)
    state.phase("a", Phase("training", 1, 2, loss=0.9))
    state.phase("b", Phase("loading"))
    state.started("a")  # told twice (the parent at launch, then the worker)
    assert counts() == (1, 2, 0, 2)
    state.finished("a")
    state.phase("a", Phase("scoring"))  # late news of an ended job changes nothing
    assert counts() == (2, 1, 0, 2) and [j.key for j in state.running()] == ["b"]
    state.failed("b", "predictor 'b' raised in fit")
    state.failed("b")  # its record arrives later: still one failure, the reason kept
    assert counts() == (2, 0, 1, 2) and state.jobs["b"].error == "predictor 'b' raised in fit"
    # c's worker dies before d starts: c fails, d goes back to the queue and is retried
    state.phase("c", Phase("fitting"))  # a phase of a queued job starts it
    state.started("d")
    assert counts() == (2, 2, 1, 0)
    state.apply(JobEvent(0, "c", "ended", status="failed", error="worker process killed by SIGKILL"))
    state.apply(JobEvent(0, "d", "requeued"))
    assert counts() == (2, 0, 2, 1)
    state.apply(JobEvent(0, "d", "started"))
    assert counts() == (2, 1, 2, 0)
    state.apply(JobEvent(0, "d", "ended", status="ok"))
    assert counts() == (3, 0, 2, 0)
    # a worker that said "ok" is overruled by the record: the record is the final word
    state.apply(JobEvent(0, "d", "ended", status="failed", error="record unreadable"))
    assert counts() == (2, 0, 3, 0)
    assert [p.name for p in state.phases_of("a")] == ["training"]
    assert [e.event for e in state.history if e.key == "d"] == ["started", "requeued", "started", "done", "failed"]


def _rendered(state: RunProgress, now: float) -> str:
    console = Console(record=True, width=110, file=io.StringIO(), color_system=None)
    console.print(render_progress(state, now=now))
    return console.export_text()


def test_rendering_shows_the_counts_and_one_line_per_running_job_with_its_phase_and_time() -> None:
    clock = Clock()
    state = RunProgress(clock=clock)
    for key, label in [("l", "lstm · zara1 · within"), ("k", "kalman-cv · zara1 · within"),
                       ("c", "cv · zara1 · within"), ("g", "gp-time · zara1 · within"), ("s", "stored")]:
        state.add(key, label, stored=key == "s")
    state.started("l")
    clock.now += 5
    state.started("k")
    state.phase("l", Phase("training", 3, 5, loss=0.4123, val_loss=0.398))
    state.phase("k", Phase("predicting"))
    state.started("c")
    state.failed("c", "boom")
    text = _rendered(state, now=clock.now + 7)
    assert "2/5" in text and "done 1 (1 stored) · running 2 · failed 1 · queued 1" in text
    lines = text.splitlines()
    lstm = next(line for line in lines if "lstm · zara1 · within" in line)
    assert "training epoch 3/5  loss 0.412  val 0.398" in lstm and lstm.rstrip().endswith("0:12")
    kalman = next(line for line in lines if "kalman-cv · zara1 · within" in line)
    assert "predicting" in kalman and kalman.rstrip().endswith("0:07")
    assert lines.index(lstm) < lines.index(kalman)  # the longest-running first
    assert "gp-time" not in text and "cv · zara1 · within" not in text.replace("kalman-cv · zara1 · within", "")
    assert "elapsed 0:12" in text


def test_the_eta_expects_each_job_to_take_as_long_as_its_predictors_computed_jobs_shared_by_the_workers() -> None:
    clock = Clock()
    state = RunProgress(clock=clock)
    for key, label in [("s", "lstm · eth · within"), ("l1", "lstm · zara1 · within"), ("l2", "lstm · zara2 · within"),
                       ("l3", "lstm · hotel · within"), ("c1", "cv · zara1 · within"), ("c2", "cv · zara2 · within")]:
        state.add(key, label, stored=key == "s")
    assert state.eta() is None  # nothing computed yet: no estimate, and none shown
    state.started("l1")
    state.started("c1")  # two workers
    clock.now += 2
    state.finished("c1")
    # no lstm computed yet: the overall mean (2 s) stands in; l2, l3, c2 queued, l1 running 2 s of 2
    assert state.eta() == pytest.approx((2 + 2 + 2 + 0) / 2)
    assert "elapsed 0:02 · eta 0:03" in _rendered(state, now=clock.now)
    state.started("c2")
    clock.now += 98
    state.finished("l1")  # lstm: 100 s (the stored lstm job does not count)
    state.finished("c2")  # cv: 2 s and 98 s, mean 50 s
    assert state.eta() == pytest.approx((100 + 100) / 2)
    state.started("l2")
    clock.now += 30
    assert state.eta() == pytest.approx((70 + 100) / 2)
    assert "eta 1:25" in _rendered(state, now=clock.now)
    state.started("l3")
    clock.now += 200  # both overdue: expected to end any moment, never a negative time
    assert state.eta() == 0.0
    state.finished("l2")
    state.finished("l3")
    assert "eta" not in _rendered(state, now=clock.now)  # nothing left: no eta


def test_lines_mode_prints_one_line_per_ended_job_and_nothing_per_phase(loud) -> None:
    buffer = io.StringIO()
    state = RunProgress(clock=Clock())
    state.add("a", "cv · eth · within")
    state.add("b", "lstm · eth · within")
    with ProgressDisplay(state, "lines", console=Console(file=buffer, width=120, color_system=None)) as display:
        assert display.mode == "lines"
        state.started("a")
        state.phase("a", Phase("training", 1, 2, loss=0.5))
        state.finished("a")
        state.started("b")
        state.failed("b", "predictor 'lstm' raised in fit: ValueError: bad")
    lines = buffer.getvalue().splitlines()
    assert lines == ["2 job(s): 0 from the results store, 2 to run",
                     "[1/2] done    cv · eth · within (0.0 s), eta 0:00",
                     "[2/2] FAILED  lstm · eth · within: predictor 'lstm' raised in fit: ValueError: bad"]


def test_off_mode_and_quiet_print_nothing(monkeypatch) -> None:
    buffer = io.StringIO()
    state = RunProgress()
    state.add("a", "cv · eth · within")
    monkeypatch.setattr(toolkit.progress, "_QUIET", True)
    with ProgressDisplay(state, "lines", console=Console(file=buffer)) as display:
        assert display.mode == "off"
        state.started("a")
        state.finished("a")
    assert buffer.getvalue() == ""


class BrokenFile(io.StringIO):
    def write(self, text: str) -> int:
        raise OSError("terminal gone")


def test_a_display_that_cannot_draw_turns_itself_off_and_the_state_keeps_counting(loud) -> None:
    state = RunProgress()
    state.add("a", "cv · eth · within")
    state.add("b", "cv · hotel · within")
    display = ProgressDisplay(state, "lines", console=Console(file=BrokenFile()))
    assert display.mode == "lines"
    with display:
        state.started("a")
        state.finished("a")  # printing fails here
        state.started("b")
        state.failed("b", "x")
    assert display.mode == "off"
    assert state.counts()["done"] == 1 and state.counts()["failed"] == 1


def test_the_progress_file_carries_phases_and_is_read_tolerantly(tmp_path: Path) -> None:
    path = tmp_path / ".k.progress.json"
    assert read_progress(path) == []  # missing
    writer = _ProgressWriter(path)
    writer.started("k")
    writer.ready("k")
    for epoch in (1, 2):
        writer.phase("k", Phase("training", epoch, 2, loss=1.0 / epoch, val_loss=float("nan")))
    writer.ended(failed_record(JobSpec("eth", "within", "cv"), "boom"))
    doc = json.loads(path.read_text())
    assert (doc["key"], doc["phase"]) == ("k", "running")  # the job clock the timeouts read
    events = read_progress(path)
    assert [e.event for e in events] == ["started", "phase", "phase", "ended"]
    assert [(e.phase.step, e.phase.total, e.phase.loss, e.phase.val_loss) for e in events[1:3]] == \
        [(1, 2, 1.0, None), (2, 2, 0.5, None)]
    assert events[-1].status == "failed" and events[-1].error == "boom"
    assert [e.seq for e in read_progress(path, after=events[1].seq)] == [e.seq for e in events[2:]]
    # only the last events are kept, and a burst of reports of one phase is written at most every 0.05 s
    for step in range(3 * KEPT_EVENTS):
        writer.phase("k", Phase("sampling", step))
    writer.ended(failed_record(JobSpec("eth", "within", "cv"), "boom"))
    kept = read_progress(path)  # none is lost by the next write
    assert len(kept) == KEPT_EVENTS and len(path.read_bytes()) < 8000
    assert kept[-1].event == "ended" and kept[-2].phase.step == 3 * KEPT_EVENTS - 1
    for damage in ('{"key": "k", "events": [{"seq": ', "[1, 2]", '{"events": [{"seq": "x"}, 3, {"seq": 9}]}', ""):
        path.write_text(damage)
        assert read_progress(path) == []
    path.write_text(json.dumps({"events": [{"seq": 4, "key": "k", "event": "phase", "phase": "training",
                                            "step": "two", "loss": "nan", "at": "later"}]}))
    (event,) = read_progress(path)
    assert event.phase.name == "training" and event.phase.step is None and event.phase.loss is None
    assert math.isfinite(event.phase.at)
