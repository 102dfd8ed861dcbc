"""The order in which the runner starts jobs, and how busy its workers were.

Longest jobs first
------------------
With a few workers and jobs of very different lengths (a network trained on
every other scene beside a constant-velocity baseline), the order of the
grid decides when the last worker finishes: the longest job started last
keeps one worker busy while the others idle. The runner therefore starts
the groups of jobs (:func:`toolkit.runs.runner.run_jobs`: jobs of one
process) in order of an estimated cost, largest first (the LPT rule of
scheduling).

The estimate of a job is ``cost * (train + test) + score * test``:
the predictor's declared cost weight (:class:`toolkit.predictors.base.Capabilities`,
``light`` 1, ``medium`` 10 -- the default of a plug-in that does not say --,
``heavy`` 100) times the windows it fits on and forecasts (a GP over time
fits one process per test window; MC dropout runs 30 passes over each),
plus the scoring of its test windows: :data:`SCORE_WEIGHT` per window of a
deterministic forecast, :data:`PROBABILISTIC_SCORE_WEIGHT` of a
probabilistic one (its sample metrics), in the same units (measured on the
paper's grid: fitting costs about 0.02 ms per unit, scoring 0.03 ms per
deterministic and 0.3 ms per probabilistic window). Without the second, a
rerun that only scores cached forecasts started the light probabilistic
baselines on the largest scene last, and one worker scored them alone.
The window counts are those of :attr:`JobSpec.window_counts`,
counted when the grid was planned (the data is read then to check it), so no
window is cut twice; a job without them counts one window of each. Jobs of a
group that share a trained model (``model_group``) count its training once.
The order changes when jobs run, never what they compute: every job's
result depends on its configuration only, and records are returned in the
order of the grid.

Worker use
----------
:func:`worker_use` reads the timings each record keeps
(:func:`toolkit.results.result.job_timings`: worker, start and end) and gives,
per worker, its busy time (a worker process's start-up included) and its
idle share of the run's wall time.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from toolkit.errors import ToolkitError
from toolkit.predictors.base import COST_HINTS
from toolkit.predictors.registry import get_predictor
from toolkit.results.result import JobResult, job_timings
from toolkit.runs.jobs import JobSpec

__all__ = ["SCORE_WEIGHT", "PROBABILISTIC_SCORE_WEIGHT", "score_weight",
           "fit_cost", "forecast_cost", "job_cost", "group_cost", "longest_first", "WorkerUse",
           "worker_use"]

#: Estimated cost of scoring one test window of a deterministic forecast (every metric), in the units of the
#: cost weights.
SCORE_WEIGHT = 2.0
#: Estimated cost of scoring one test window of a probabilistic forecast (the sample metrics too).
PROBABILISTIC_SCORE_WEIGHT = 16.0


def _weight(predictor: str) -> float:
    """The predictor's declared cost weight; the plug-in default when it is not known in this process."""
    try:
        return float(get_predictor(predictor).cost)
    except (ToolkitError, ImportError):
        return COST_HINTS["medium"]


def score_weight(predictor: str) -> float:
    """Estimated cost of scoring one of the predictor's test windows: more for a probabilistic one (a plug-in
    unknown in this process counts as probabilistic, the registry's default)."""
    try:
        probabilistic = bool(get_predictor(predictor).probabilistic)
    except (ToolkitError, ImportError):
        probabilistic = True
    return PROBABILISTIC_SCORE_WEIGHT if probabilistic else SCORE_WEIGHT


def _counts(spec: JobSpec) -> tuple[int, int]:
    counts = spec.window_counts or {}
    return max(1, int(counts.get("train", 1))), max(1, int(counts.get("test", 1)))


def fit_cost(spec: JobSpec) -> float:
    """Estimated cost of fitting the job's predictor: its cost weight times its training windows."""
    return _weight(spec.predictor) * _counts(spec)[0]


def forecast_cost(spec: JobSpec) -> float:
    """Estimated cost of forecasting and scoring the job's test windows."""
    return (_weight(spec.predictor) + score_weight(spec.predictor)) * _counts(spec)[1]


def job_cost(spec: JobSpec) -> float:
    """Estimated cost of one job: :func:`fit_cost` plus :func:`forecast_cost`."""
    return fit_cost(spec) + forecast_cost(spec)


def _model_of(spec: JobSpec) -> str:
    """What a job trains: predictors of one model group share it (the group's name is the job's ``group``)."""
    try:
        group = get_predictor(spec.predictor).model_group
    except (ToolkitError, ImportError):
        group = None
    return f"group:{group}" if group else f"predictor:{spec.predictor}"


def group_cost(group: Sequence[JobSpec]) -> float:
    """Estimated cost of a group of jobs run in one process: a shared trained model counts once."""
    fits: dict[str, float] = {}
    for spec in group:
        model = _model_of(spec)
        fits[model] = max(fits.get(model, 0.0), fit_cost(spec))
    return sum(fits.values()) + sum(forecast_cost(s) for s in group)


def longest_first(groups: Iterable[Sequence[JobSpec]]) -> list[Sequence[JobSpec]]:
    """The groups ordered by :func:`group_cost`, largest first; equal costs keep their order."""
    groups = list(groups)
    costs = [group_cost(g) for g in groups]
    return [groups[i] for i in sorted(range(len(groups)), key=lambda i: -costs[i])]


@dataclass(frozen=True)
class WorkerUse:
    """How one worker spent a run.

    Attributes
    ----------
    worker : str
        The label of the worker slot (``local-<slot>``) or Dask worker.
    jobs : int
        Jobs it ran in the run.
    busy : float
        Seconds it ran jobs (the union of the jobs' spans, each process's start-up included).
    idle_share : float
        ``1 - busy / wall``, the share of the run's wall time it had nothing to do.
    """

    worker: str
    jobs: int
    busy: float
    idle_share: float


def worker_use(records: Iterable[JobResult], started: float, ended: float,
               workers: Iterable[str] = ()) -> list[WorkerUse]:
    """Busy time and idle share per worker of the jobs computed between ``started`` and ``ended`` (Unix times).

    Records without timings, or computed in an earlier run (taken from the
    store), are left out. ``workers`` names workers to report even when
    they ran nothing (their idle share is 1).
    """
    wall = max(ended - started, 1e-9)
    spans: dict[str, list[tuple[float, float]]] = {w: [] for w in workers}
    for rec in records:
        t = job_timings(rec)
        try:
            begin = float(t["started"]) - float(t.get("process_start", 0.0))
            end = float(t["ended"])
        except (KeyError, TypeError, ValueError):
            continue
        if float(t["started"]) < started or end > ended + 1.0:
            continue
        spans.setdefault(str(t.get("worker", "?")), []).append((max(begin, started), min(end, ended)))
    out = []
    for worker in sorted(spans):
        busy, reach = 0.0, started
        for begin, end in sorted(spans[worker]):
            if end > reach:
                busy += end - max(begin, reach)
                reach = end
        out.append(WorkerUse(worker, len(spans[worker]), busy, max(0.0, 1.0 - busy / wall)))
    return out
