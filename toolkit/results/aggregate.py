"""From job results to leaderboard rows: seeds, bootstrap intervals, means, baselines, per-step curves.

A :class:`~toolkit.results.result.JobResult` is one finished job: its
labels (from its configuration), its facts and its per-window values by
metric key. The facts of a row are combined as :data:`toolkit.results.result.FACTS`
declares (``over_seeds``, ``over_datasets``).

Jobs are grouped by (dataset, protocol, predictor, tags) over seeds. Each
metric is the mean over seeds of the per-seed value over test windows (a
mean of per-window values, or a summary of the mean calibration curve);
``<metric>_seed_std`` is the standard deviation across seeds (empty with one
seed) and ``n_seeds`` counts them. ``<metric>_lo`` / ``<metric>_hi`` bound a
bootstrap interval that resamples pedestrians, not windows (windows of one
pedestrian overlap and are correlated), computed on the per-window values
averaged over seeds (pooled when the seeds' windows differ, as under
``random``). ``dataset="mean"`` rows average over datasets; their intervals
resample each dataset's pedestrians independently. The row summaries
(``coverage_95_worst``, ``coverage_95_rolling_min``, ``coverage_95_rolling_max``)
are made as :mod:`toolkit.results.shift` says, without intervals. Every row is built by
:func:`toolkit.results.leaderboard.leaderboard_row`; :func:`job_row` is the
row of one job alone.

Strata
------
Jobs that carry :attr:`~toolkit.results.result.JobResult.strata` (masks of their test windows per
stratum, :mod:`toolkit.scoring.strata`) add, after the rows over all
windows, one row per (group, stratum) with the label ``stratum``: the same
summary computed on the stratum's windows alone (per seed, then over
seeds), its interval resampling the pedestrians of those windows only. The
rows over all windows then say ``stratum="all"``. A stratum without windows
gets no row; ``dataset="mean"`` rows of a stratum need it on every dataset.
For a partition of the windows the strata's ``n_windows`` sum to the whole
and their means, weighted by ``n_windows``, give the whole's mean (for the
metrics that are means of per-window values).

Rows kept from earlier
----------------------
Rows computed by an earlier run (the reference bundle,
:mod:`toolkit.results.reference`) join a leaderboard as :class:`KeptRow`:
the row as it was made, the seeds' values and, instead of per-window
values, each metric's :class:`~toolkit.results.bootstrap.PedestrianSums`.
:func:`kept_rows` makes them from scored jobs; :func:`aggregate_jobs` places
them before the rows it computes, and their means over datasets, intervals
and paired differences are exactly those of the per-window values.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolkit.data.datasets import MEAN_DATASET
from toolkit.metrics.table import HEADLINE_KEYS, LEADERBOARD_METRICS, MetricSpec, metric_spec
from toolkit.results.bootstrap import (
    PedestrianSums,
    bootstrap_interval,
    check_resamples,
    mean_over_parts_interval,
    paired_difference,
    pedestrian_sums,
)
from toolkit.results.leaderboard import MetricSummary, RowValues, leaderboard_row
from toolkit.results.result import FACTS, JobResult
from toolkit.results.shift import ROLLING_METRIC, job_rolling, worst
from toolkit.results.step_rows import step_columns, step_rows

log = logging.getLogger(__name__)

__all__ = [
    "AggregateOptions", "GroupValues", "aggregate_jobs", "job_row", "step_table", "baseline_rows",
    "step_table_columns", "baseline_columns", "KeptRow", "KeptRows", "kept_rows", "metric_value", "PAIRED_KEYS",
    "SUMMED_KEYS", "GroupsAsTheyComplete",
]

#: The metrics of paired differences to a baseline (:func:`baseline_rows`): ADE, FDE, CS_x, CS_y and the other
#: headline metrics.
PAIRED_KEYS = ["ade", "fde", "cs_x", "cs_y"] + [k for k in HEADLINE_KEYS if k not in ("ade", "fde")]
#: The metrics whose pedestrian sums a kept row holds: those of the paired differences and the path coverage.
SUMMED_KEYS = PAIRED_KEYS + ["coverage_path_95"]


@dataclass
class AggregateOptions:
    """How rows are summarised.

    Parameters
    ----------
    n_resamples : int
        Bootstrap resamples: 0 (no intervals) or at least
        :func:`~toolkit.results.bootstrap.min_resamples` of ``level``
        (checked here, before any work).
    level : float
        Interval level.
    seed : int
        Bootstrap seed.
    """

    n_resamples: int = 1000
    level: float = 0.95
    seed: int = 0

    def __post_init__(self) -> None:
        check_resamples(self.n_resamples, self.level)


#: The label of stratified rows (and of the rows over all windows when there are any).
STRATUM = "stratum"
#: The stratum of the rows over all windows.
ALL_WINDOWS = "all"


@dataclass
class GroupValues:
    """Per-window values of one leaderboard row, averaged over seeds (pooled when their windows differ).

    Attributes
    ----------
    agents : ndarray of str, shape (n,)
    values : dict
        Metric key to per-window values ``(n,)`` or curves ``(n, n_levels)``.
    step_curves : dict
        Step-curve key to ``(n, horizon)``.
    dt : float
        Seconds per step.
    """

    agents: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)
    step_curves: dict[str, np.ndarray] = field(default_factory=dict)
    dt: float = 0.4


@dataclass
class _Group:
    """A row in the making: its values, its arrays and each seed's metric values."""

    key: tuple
    row: RowValues
    values: GroupValues | None
    per_seed: dict[int, dict[str, float | None]]


@dataclass
class KeptRow:
    """A row of one dataset made by an earlier run, with what its means, intervals and differences need.

    Attributes
    ----------
    row : RowValues
        The row as :func:`aggregate_jobs` made it.
    values : GroupValues
        ``agents``: the pedestrians, sorted; ``values``: metric key (of
        :data:`SUMMED_KEYS`) to its :class:`~toolkit.results.bootstrap.PedestrianSums`;
        no step curves.
    per_seed : dict
        Seed to the metric values of that seed's job.
    steps : list of dict
        Its per-step rows (:func:`step_table`).
    """

    row: RowValues
    values: GroupValues
    per_seed: dict[int, dict[str, float | None]]
    steps: list[dict[str, Any]] = field(default_factory=list)

    @property
    def key(self) -> tuple:
        labels = self.row.labels
        return (labels["dataset"], labels["protocol"], labels["predictor"], _tag_json(_row_tags(self.row)))


def metric_value(spec: MetricSpec, values: np.ndarray | PedestrianSums) -> float:
    """The metric over windows from per-window values or their pedestrian sums (:meth:`MetricSpec.aggregate`)."""
    if isinstance(values, PedestrianSums):
        return float(spec.reduce(values.mean)) if spec.reduce is not None else float(values.mean)
    return spec.aggregate(values)


def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _tag_json(tags: dict[str, Any]) -> str:
    return json.dumps(tags, sort_keys=True)


def _group_key(job: JobResult) -> tuple:
    return (job.dataset, job.protocol, job.predictor, _tag_json(job.tags))


def _job_value(spec: MetricSpec, job: JobResult) -> float | None:
    """The metric of one job: its mean (or curve summary) over the job's test windows."""
    values = job.values.get(spec.key)
    return spec.aggregate(values) if values is not None and len(values) else None


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _seed_mean(arrs: list[np.ndarray]) -> np.ndarray:
    """``np.mean(arrs, axis=0)``, a new array; of one array, without stacking it and dividing by one: the array
    plus zero, in the type mean gives (float64 for ints and bools; the sum's zero start turns -0.0 into 0.0)."""
    if len(arrs) != 1:
        return np.mean(arrs, axis=0)
    a = np.asarray(arrs[0])
    return np.add(a, 0.0, dtype=np.float64 if a.dtype.kind in "biu" else a.dtype)


def _pool(jobs: list[JobResult], arrays_of: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A group's arrays: averaged over seeds when their windows align, else pooled (concatenated).

    Arrays that several keys share (one coverage curve behind several
    calibration summaries) are pooled once. Every array returned is a new,
    read-only one, so that the bootstrap shares what its metrics have in
    common (:mod:`toolkit.results.bootstrap`: pedestrians' codes, resampled
    means of a shared curve).
    """
    peds = [j.agents for j in jobs]
    aligned = all(p.shape == peds[0].shape and np.array_equal(p, peds[0]) for p in peds)
    per_job = [getattr(j, arrays_of) for j in jobs]
    keys = set.intersection(*[set(d) for d in per_job])
    pooled: dict[tuple[int, ...], np.ndarray] = {}
    out: dict[str, np.ndarray] = {}
    for k in sorted(keys):
        arrs = [d[k] for d in per_job]
        ident = tuple(id(a) for a in arrs)
        if ident not in pooled:
            pooled[ident] = _frozen(_seed_mean(arrs) if aligned else np.concatenate(arrs))
        out[k] = pooled[ident]
    return _frozen(np.array(peds[0]) if aligned else np.concatenate(peds)), out


_ROW_FACTS = [f for f in FACTS if f.column]


def _seed_facts(jobs: list[JobResult], status: str, error: str, *, averaged: bool) -> dict[str, Any]:
    """The facts of a row over seeds: of ``jobs[0]``, or averaged over ``jobs`` where the fact says ``mean``."""
    out: dict[str, Any] = {}
    for f in _ROW_FACTS:
        if f.over_seeds == "status":
            out[f.name] = status
        elif f.over_seeds == "errors":
            out[f.name] = error
        elif f.over_seeds == "all":
            out[f.name] = all(bool(j.fact(f.name)) for j in jobs)
        elif f.over_seeds == "mean" and averaged:
            out[f.name] = float(np.mean([_or_nan(j.fact(f.name)) for j in jobs]))
        else:
            out[f.name] = jobs[0].fact(f.name)
    return out


def _summarise(jobs: list[JobResult], options: AggregateOptions) -> _Group:
    """The row of one group of jobs (the seeds of one dataset, protocol, predictor and tags)."""
    first = jobs[0]
    labels = {"dataset": first.dataset, "protocol": first.protocol, "predictor": first.predictor, **first.tags}
    ok = [j for j in jobs if j.status == "ok"]
    errors = sorted({j.error for j in jobs if j.status != "ok"})
    status = "ok" if len(ok) == len(jobs) else "failed"
    if not ok:
        # what the failed jobs ran on, when one of them knew
        known = next((j for j in jobs if j.n_windows is not None), first)
        row = RowValues(labels, facts=_seed_facts([known], status, "; ".join(errors), averaged=False))
        return _Group(_group_key(first), row, None, {})
    job_values = [{m.key: _job_value(m, j) for m in LEADERBOARD_METRICS} for j in ok]
    per_seed = {j.seed: v for j, v in zip(ok, job_values)}
    agents, values = _pool(ok, "values")
    _, curves = _pool(ok, "step_curves")
    group_values = GroupValues(agents, values, curves, dt=ok[0].fact("dt"))
    metrics: dict[str, MetricSummary] = {}
    for m in LEADERBOARD_METRICS:
        seed_values = [v[m.key] for v in job_values]
        value = seed_std = None
        if not any(_missing(v) for v in seed_values):
            value = float(np.mean(seed_values))
            seed_std = float(np.std(seed_values, ddof=1)) if len(seed_values) > 1 else None
        v = values.get(m.key)
        if m.reduce is not None and v is not None and len(v) and value is not None:
            # a summary of the curve: the summary of the seed-averaged curve, like its interval
            value = m.aggregate(v)
        lo = hi = None
        if v is not None and options.n_resamples > 0 and value is not None and len(v):
            lo, hi = bootstrap_interval(v, agents, options.n_resamples, options.level, options.seed, m.reduce,
                                        estimate=value)
        metrics[m.key] = MetricSummary(value, lo, hi, seed_std)
    row = RowValues(labels, metrics, seeds=[j.seed for j in ok],
                    facts=_seed_facts(ok, status, "; ".join(errors), averaged=True),
                    summaries=_seed_summaries(ok, metrics[ROLLING_METRIC].value))
    return _Group(_group_key(first), row, group_values, per_seed)


_WORST, _ROLL_MIN, _ROLL_MAX = (f"{ROLLING_METRIC}_{s}" for s in ("worst", "rolling_min", "rolling_max"))


def _seed_summaries(jobs: list[JobResult], coverage: float | None) -> dict[str, float | None]:
    """The row summaries of one dataset's row: its own coverage as the worst, the seeds' mean rolling extremes."""
    rolled = [job_rolling(j) for j in jobs]
    out: dict[str, float | None] = {_WORST: coverage, _ROLL_MIN: None, _ROLL_MAX: None}
    if coverage is not None and rolled and all(r is not None for r in rolled):
        out[_ROLL_MIN] = float(np.mean([r[0] for r in rolled]))
        out[_ROLL_MAX] = float(np.mean([r[1] for r in rolled]))
    return out


def _summarise_or_fail(jobs: list[JobResult], options: AggregateOptions) -> _Group:
    """:func:`_summarise`, but a group whose values cannot be summarised becomes a failed row, not an error.

    One bad record must not cost the leaderboard of every other row.
    """
    try:
        return _summarise(jobs, options)
    except Exception as exc:  # noqa: BLE001 - any failure fails this row only
        first = jobs[0]
        reason = f"{first.predictor} on {first.dataset}: its values cannot be aggregated ({type(exc).__name__}: " \
                 f"{(str(exc).splitlines() or [''])[0]})"
        log.warning("%s", reason)
        failed = [j.failed(reason) for j in jobs]
        return _summarise(failed, options)


def _or_nan(v: float | None) -> float:
    return float("nan") if v is None else v


def job_row(job: JobResult) -> dict[str, Any]:
    """The leaderboard row of one job alone (no intervals)."""
    return leaderboard_row(_summarise([job], AggregateOptions(n_resamples=0)).row)


@dataclass
class KeptRows:
    """The rows of an earlier run to keep: per dataset (:class:`KeptRow`) and their means over datasets.

    Attributes
    ----------
    cells : list of KeptRow
    means : list of (list of str, RowValues)
        Each ``dataset="mean"`` row with the datasets it averages, in order.
    """

    cells: list[KeptRow] = field(default_factory=list)
    means: list[tuple[list[str], RowValues]] = field(default_factory=list)


def kept_rows(jobs: list[JobResult], options: AggregateOptions | None = None) -> KeptRows:
    """The rows of scored jobs (per dataset, over seeds, no strata) as :class:`KeptRow`, and their means.

    Means over datasets are formed per protocol, over the datasets of that
    protocol's jobs (in their order). Groups without a successful job are
    left out of the cells. Only the metrics of :data:`SUMMED_KEYS` keep
    their pedestrian sums (the others: their rows' values and intervals);
    arrays several metrics share (one coverage curve) give one shared
    :class:`PedestrianSums`.
    """
    options = options or AggregateOptions()
    by_protocol: dict[str, dict[tuple, list[JobResult]]] = {}
    for job in jobs:
        by_protocol.setdefault(job.protocol, {}).setdefault(_group_key(job), []).append(job)
    out = KeptRows()
    for members in by_protocol.values():
        groups = [_summarise_or_fail(m, options) for m in members.values()]
        datasets = list(dict.fromkeys(g.row.labels["dataset"] for g in groups))
        out.means += [(datasets, r) for r in _mean_rows(groups, options)]
        out.cells += [_kept(g, options) for g in groups if g.values is not None]
    return out


def _kept(g: _Group, options: AggregateOptions) -> KeptRow:
    shared: dict[int, PedestrianSums] = {}
    sums = {}
    for k, v in g.values.values.items():
        if k in SUMMED_KEYS and id(v) not in shared and len(v):
            shared[id(v)] = pedestrian_sums(v, g.values.agents)
        if id(v) in shared:
            sums[k] = shared[id(v)]
    labels = np.unique(g.values.agents)
    steps = step_table({g.key: g.values}, options)
    return KeptRow(g.row, GroupValues(labels, sums, {}, dt=g.values.dt), g.per_seed, steps)


class GroupsAsTheyComplete:
    """The rows of a grid's groups, each summarised as soon as the last of its jobs has a record.

    :meth:`add` is an ``on_record`` of the runner (it runs in the runner's
    hand-off thread while other jobs run): once every job of a group has
    arrived, the group is summarised as :func:`aggregate_jobs` summarises it
    (its bootstrap intervals included), and :func:`aggregate_jobs` given
    this takes that row instead of computing it again at the end of the run.
    A row depends on its group's records and the options only, so it is the
    same row; it is taken only when the group's records are the very objects
    :func:`aggregate_jobs` is given, in the same order, with the same options
    (else the group is summarised again there).

    Parameters
    ----------
    groups : list of list of str
        The job keys of each group (the seeds of one dataset, protocol,
        predictor and tags), in grid order.
    options : AggregateOptions, optional
    """

    def __init__(self, groups: list[list[str]], options: AggregateOptions | None = None) -> None:
        self.options = options or AggregateOptions()
        self._groups = [list(g) for g in groups]
        self._group_of = {k: i for i, keys in enumerate(self._groups) for k in keys}
        self._arrived: dict[str, JobResult] = {}
        self._done: dict[tuple, tuple[list[JobResult], _Group]] = {}

    def add(self, record: JobResult) -> None:
        """Keep ``record``; summarise its group when it was the group's last job."""
        at = self._group_of.get(record.key)
        if at is None:
            return
        self._arrived[record.key] = record
        keys = self._groups[at]
        if all(k in self._arrived for k in keys):
            members = [self._arrived[k] for k in keys]
            try:
                self._done[_group_key(members[0])] = (members, _summarise_or_fail(members, self.options))
            except Exception as exc:  # noqa: BLE001 - an early row is a head start; the end summarises it again
                log.debug("group of %s left to the end of the run: %s", record.key, exc)

    def take(self, key: tuple, members: list[JobResult], options: AggregateOptions) -> _Group | None:
        """The group summarised from exactly ``members`` with ``options``, else ``None``."""
        found = self._done.get(key)
        if found is None or options != self.options or len(found[0]) != len(members):
            return None
        return found[1] if all(a is b for a, b in zip(found[0], members)) else None


def aggregate_jobs(
    jobs: list[JobResult], options: AggregateOptions | None = None, kept: list[KeptRow] | tuple = (),
    kept_means: list[tuple[list[str], RowValues]] | tuple = (), early: GroupsAsTheyComplete | None = None,
) -> tuple[list[dict[str, Any]], dict[tuple, GroupValues]]:
    """Leaderboard rows (per dataset, then ``dataset="mean"``) from scored jobs and rows kept from earlier.

    Parameters
    ----------
    jobs : list of JobResult
        Every job of the grid, in grid order (rows follow the order of each
        group's first job).
    options : AggregateOptions, optional
    kept : list of KeptRow
        Rows of an earlier run (made with the same ``options``), placed before
        the rows computed here; a kept row of a group computed here is left
        out. Means over datasets take kept and computed rows alike.
    kept_means : list of (datasets, RowValues)
        The means over datasets of the earlier run: a mean formed here of kept
        rows only, over the same datasets in the same order, is that row
        (the same numbers, and the intervals of the metrics whose sums are
        not kept); over other datasets, those intervals are empty.
    early : GroupsAsTheyComplete, optional
        Groups already summarised during the run (taken where they are
        summaries of these very records with these options).

    Returns
    -------
    rows : list of dict
        See :func:`toolkit.results.leaderboard.leaderboard_row`.
    values : dict
        ``(dataset, protocol, predictor, tags as JSON)`` to :class:`GroupValues`
        of every group with a successful job, for paired differences,
        per-step curves and figures.
    """
    options = options or AggregateOptions()
    members: dict[tuple, list[JobResult]] = {}
    for job in jobs:
        members.setdefault(_group_key(job), []).append(job)
    computed = [(early.take(key, g, options) if early is not None else None) or _summarise_or_fail(g, options)
                for key, g in members.items()]
    earlier = [_Group(k.key, k.row, k.values, k.per_seed) for k in kept if k.key not in members]
    groups = earlier + computed
    strata = [_summarise_or_fail(s, options) for g in members.values() for s in _stratum_members(g)]
    if strata:
        for g in groups:
            g.row.labels[STRATUM] = ALL_WINDOWS
    everything = groups + strata
    means = _mean_rows(everything, options)
    if kept_means:
        datasets = list(dict.fromkeys(g.row.labels["dataset"] for g in everything))
        only_kept = {g.key[1:] for g in earlier} - {g.key[1:] for g in computed}
        stored = {(r.labels["protocol"], r.labels["predictor"]): r for d, r in kept_means if d == datasets}
        means = [stored.get((r.labels["protocol"], r.labels["predictor"]), r)
                 if (r.labels["protocol"], r.labels["predictor"], _tag_json(_row_tags(r))) in only_kept else r
                 for r in means]
    rows = [leaderboard_row(g.row) for g in everything] + [leaderboard_row(r) for r in means]
    values = {g.key: g.values for g in groups if g.values is not None}
    return rows, values


def _row_tags(row: RowValues) -> dict[str, Any]:
    return {k: v for k, v in row.labels.items() if k not in ("dataset", "protocol", "predictor")}


def _stratum_job(job: JobResult, name: str) -> JobResult:
    """One job cut down to the test windows of one stratum (a failed job stays failed, relabelled)."""
    tags = {STRATUM: name}
    if job.status != "ok":
        return job.relabelled(tags)
    mask = None if name not in job.strata else np.asarray(job.strata[name], dtype=bool)
    if mask is None or mask.shape != job.agents.shape:
        why = "no such stratum" if mask is None else f"its mask covers {mask.shape} windows of {job.agents.shape}"
        return job.relabelled(tags).failed(f"stratum {name!r} of {job.predictor} on {job.dataset}: {why}")
    return job.windows(mask, tags)


def _stratum_members(jobs: list[JobResult]) -> list[list[JobResult]]:
    """The jobs of one group cut per stratum: one list per stratum with windows in some successful job."""
    ok = [j for j in jobs if j.status == "ok" and j.strata]
    names = list(dict.fromkeys(name for j in ok for name in j.strata))
    return [[_stratum_job(j, name) for j in jobs] for name in names
            if any(np.any(j.strata.get(name, False)) for j in ok)]


def _mean_seed_std(members: list[_Group], key: str) -> float | None:
    """Standard deviation across seeds of the mean over datasets (seeds common to all datasets)."""
    per_seed = [m.per_seed for m in members]
    seeds = set.intersection(*[set(p) for p in per_seed]) if per_seed else set()
    if len(seeds) < 2:
        return None
    means = []
    for seed in sorted(seeds):
        vals = [p[seed].get(key) for p in per_seed]
        if any(_missing(v) for v in vals):
            return None
        means.append(float(np.mean(vals)))
    return float(np.std(means, ddof=1))


def _mean_rows(groups: list[_Group], options: AggregateOptions) -> list[RowValues]:
    """Rows with ``dataset="mean"``: predictors (and tags) that succeeded on every dataset of their protocol and
    tags in the run (a grid of ``loo`` on five scenes and ``within`` on three has means over five and over three)."""
    datasets: dict[tuple, dict[str, None]] = {}
    by: dict[tuple, list[_Group]] = {}
    for g in groups:
        _, protocol, predictor, tag = g.key
        datasets.setdefault((protocol, tag), {})[g.row.labels["dataset"]] = None
        by.setdefault((protocol, predictor, tag), []).append(g)
    out = []
    for (protocol, _, tag), members in by.items():
        if (len(members) != len(datasets[(protocol, tag)])
                or any(m.row.facts["status"] != "ok" for m in members)):
            continue
        try:
            out.append(_mean_row(members, options))
        except Exception as exc:  # noqa: BLE001 - a mean that cannot be formed is left out, not fatal
            log.warning("no mean row for %s: %s: %s", members[0].row.labels["predictor"], type(exc).__name__, exc)
    return out


def _mean_row(members: list[_Group], options: AggregateOptions) -> RowValues:
    """The ``dataset="mean"`` row of one predictor (and tags) over the datasets of ``members``."""
    first = members[0].row
    metrics: dict[str, MetricSummary] = {}
    for m in LEADERBOARD_METRICS:
        k = m.key
        vals = [g.row.metrics[k].value for g in members]
        value = None if any(_missing(v) for v in vals) else float(np.mean(vals))
        parts = [(g.values.values.get(k), g.values.agents) for g in members]
        lo = hi = None
        if value is not None and options.n_resamples > 0 and not any(p[0] is None or len(p[0]) == 0
                                                                     for p in parts):
            lo, hi = mean_over_parts_interval(parts, options.n_resamples, options.level, options.seed, m.reduce,
                                              estimate=value)
        metrics[k] = MetricSummary(value, lo, hi, _mean_seed_std(members, k))
    return RowValues({**first.labels, "dataset": MEAN_DATASET}, metrics, seeds=first.seeds,
                     facts=_dataset_facts(members), summaries=_dataset_summaries(members))


def _dataset_summaries(members: list[_Group]) -> dict[str, float | None]:
    """The row summaries of a ``dataset="mean"`` row: the worst dataset, the lowest minimum, the highest maximum."""
    def of(key: str) -> list[float | None]:
        return [m.row.summaries.get(key) for m in members]

    lows, highs = of(_ROLL_MIN), of(_ROLL_MAX)
    return {
        _WORST: worst([m.row.metrics[ROLLING_METRIC].value for m in members]),
        _ROLL_MIN: worst(lows),
        _ROLL_MAX: None if any(v is None for v in highs) else float(max(highs)),
    }


def _dataset_facts(members: list[_Group]) -> dict[str, Any]:
    """The facts of a ``dataset="mean"`` row from its datasets' rows, as each fact's ``over_datasets`` says."""
    out: dict[str, Any] = {}
    for f in _ROW_FACTS:
        values = [g.row.facts.get(f.name) for g in members]
        if f.over_datasets == "sum":
            out[f.name] = int(sum(values)) if f.kind == "int" else float(sum(values))
        elif f.over_datasets == "any":
            out[f.name] = any(bool(v) for v in values)
        elif f.over_datasets == "all":
            out[f.name] = all(bool(v) for v in values)
        elif f.over_datasets == "by_dataset":
            out[f.name] = {g.row.labels["dataset"]: v or {} for g, v in zip(members, values)}
        elif f.over_datasets == "latest":
            out[f.name] = max(str(v or "") for v in values)
        else:
            out[f.name] = values[0]
    return out


def step_table_columns(tags: list[str] | tuple[str, ...] = ()) -> list[str]:
    """Columns of :func:`step_table`: labels, tag columns, then :func:`toolkit.results.step_rows.step_columns`."""
    return ["dataset", "protocol", "predictor", *tags] + step_columns()


def step_table(values: dict[tuple, GroupValues], options: AggregateOptions | None = None) -> list[dict[str, Any]]:
    """Per-step curves of every row: ADE, 95 % coverage, CS_x, CS_y and NLL per horizon step, with intervals.

    Returns
    -------
    list of dict
        Columns of :func:`step_table_columns`.
    """
    options = options or AggregateOptions()
    out = []
    for (dataset, protocol, predictor, tag), gv in values.items():
        if not gv.step_curves:
            continue
        for r in step_rows(gv.step_curves, gv.agents, dt=gv.dt, n_resamples=options.n_resamples,
                           level=options.level, seed=options.seed):
            out.append({"dataset": dataset, "protocol": protocol, "predictor": predictor, **json.loads(tag), **r})
    return out


def _pedestrians(gv: GroupValues) -> tuple[np.ndarray, np.ndarray]:
    """The sorted pedestrians of a row and their window counts (from its sums when it has them)."""
    for v in gv.values.values():
        if isinstance(v, PedestrianSums):
            return v.labels, v.sizes
    labels, sizes = np.unique(gv.agents, return_counts=True)
    return labels, sizes


def _same_windows(a: GroupValues, b: GroupValues) -> bool:
    """Whether two rows can be paired: the same windows, or (a row given by sums) the same pedestrians' counts."""
    if not any(isinstance(v, PedestrianSums) for gv in (a, b) for v in gv.values.values()):
        return bool(np.array_equal(a.agents, b.agents))
    (la, sa), (lb, sb) = _pedestrians(a), _pedestrians(b)
    return bool(np.array_equal(la, lb) and np.array_equal(sa, sb))


_BASELINE_VALUES = ["metric", "value", "baseline_value", "difference", "lo", "hi", "excludes_zero", "better"]


def baseline_columns(tags: list[str] | tuple[str, ...] = ()) -> list[str]:
    """Columns of :func:`baseline_rows`: labels, tag columns, then the difference and its interval."""
    return ["dataset", "protocol", "predictor", *tags, "baseline"] + _BASELINE_VALUES


def baseline_rows(
    values: dict[tuple, GroupValues], baseline: str,
    metrics: list[str] | None = None, options: AggregateOptions | None = None,
) -> list[dict[str, Any]]:
    """Paired differences ``predictor - baseline`` per dataset and headline metric, with bootstrap intervals.

    The same test windows of both predictors are paired and whole
    pedestrians resampled. ``excludes_zero`` marks differences whose interval
    does not contain zero; ``better`` says whether the predictor's value is
    better than the baseline's by the direction of the metric table
    (:meth:`toolkit.metrics.table.MetricSpec.is_better`: lower errors and
    scores, coverage and CS nearer their nominal level, calibration error
    nearer zero), ``None`` for a metric without a better side.

    Parameters
    ----------
    values : dict
        The group values of :func:`aggregate_jobs`.
    baseline : str
        Predictor name.
    metrics : list of str, optional
        Metric keys; default ADE, FDE, CS_x, CS_y and the other headline metrics.
    options : AggregateOptions, optional

    Returns
    -------
    list of dict
        Columns of :func:`baseline_columns`; predictors whose test windows
        differ from the baseline's are left out (with a warning).
    """
    options = options or AggregateOptions()
    metrics = metrics or PAIRED_KEYS
    out = []
    for (dataset, protocol, predictor, tag), gv in values.items():
        if predictor == baseline or (dataset, protocol, baseline, tag) not in values:
            continue
        bv = values[(dataset, protocol, baseline, tag)]
        if not _same_windows(gv, bv):
            log.warning("no paired differences of %s to %s on %s: their test windows differ", predictor,
                        baseline, dataset)
            continue
        for k in metrics:
            spec = metric_spec(k)
            a, b = gv.values.get(k), bv.values.get(k)
            if a is None or b is None:
                continue
            value, base_value = metric_value(spec, a), metric_value(spec, b)
            if options.n_resamples > 0:
                # the pedestrians of the side given by per-window values (a kept row's are its sorted labels)
                groups = bv.agents if isinstance(a, PedestrianSums) else gv.agents
                pd = paired_difference(a, b, groups, options.n_resamples, options.level, options.seed,
                                       spec.reduce)
                diff, lo, hi, excludes = pd.diff, pd.lo, pd.hi, bool(pd.excludes_zero)
            else:  # no resamples: the difference without an interval
                diff, lo, hi, excludes = value - base_value, None, None, None
            better = spec.is_better(value, base_value)
            out.append({
                "dataset": dataset, "protocol": protocol, "predictor": predictor, "baseline": baseline,
                **json.loads(tag), "metric": k, "value": value, "baseline_value": base_value, "difference": diff,
                "lo": lo, "hi": hi, "excludes_zero": excludes, "better": better,
            })
    return out
