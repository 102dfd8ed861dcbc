"""``compare``: every predictor on every dataset under one protocol, one leaderboard.

The grid of jobs runs through :mod:`toolkit.runs` (results store, resume,
parallel and Dask backends, fault isolation) and is summarised by
:mod:`toolkit.results.aggregate` (seeds, bootstrap intervals, means over datasets,
paired differences to a baseline, per-step curves, rows per stratum).

Every job's windows carry their neighbours (:func:`toolkit.scoring.job.job_split_settings`),
so the leaderboard has the scene metrics (collisions, joint errors) of every
predictor. With ``by`` (``category``, ``difficulty``), the strata of each
split's test windows are computed once here, in this process, from the same
split (:func:`toolkit.scoring.strata.window_strata`), and every
predictor's per-window values are cut by them.

Every split (planning, prediction files, strata, and the jobs of the
``inline`` backend) comes from :func:`toolkit.data.splits.build_split`, so
that this process builds each one once.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import exclusive_lock
from toolkit.data.datasets import MEAN_DATASET
from toolkit.data.protocols import CARD_PROTOCOL, PROTOCOLS
from toolkit.data.scenes import resolve_data_dir
from toolkit.data.splits import SplitSettings, build_split
from toolkit.errors import ConfigError, DataError, did_you_mean
from toolkit.experiments.config import CompareConfig
from toolkit.experiments.dataset_choices import choice_settings, dataset_choices, job_dt, source_inputs
from toolkit.experiments.prediction_jobs import prediction_jobs
from toolkit.experiments.reference import ReferenceRows, reference_rows
from toolkit.experiments.validation import check_spares_inputs
from toolkit.plugin_code import plugin_code
from toolkit.predictors.recalibration import METHODS
from toolkit.predictors.registry import check_installed, get_predictor, load_plugin
from toolkit.predictors.sets import resolve_predictors
from toolkit.results.aggregate import (
    STRATUM,
    AggregateOptions,
    GroupsAsTheyComplete,
    aggregate_jobs,
    baseline_columns,
    baseline_rows,
    step_table,
    step_table_columns,
)
from toolkit.results.layout import RunDirectory
from toolkit.results.leaderboard import leaderboard_columns, write_csv
from toolkit.results.reference import ReferenceBundle
from toolkit.results.result import JobResult
from toolkit.results.store import ResultStore
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.runner import RunOptions, RunSummary, run_jobs
from toolkit.scoring.job import EXECUTOR, job_split_settings
from toolkit.scoring.strata import check_by, window_strata

__all__ = [
    "CompareConfig", "CompareOutput", "build_jobs", "run_compare", "run_grid", "parse_list", "parse_seeds",
    "with_recalibrated", "failed_rows", "stratified_jobs", "check_rows_kept", "GridPlan", "plan_grid",
    "run_inputs",
]

log = logging.getLogger(__name__)


def parse_list(text: str | None) -> list[str]:
    """Split a comma-separated option into stripped, non-empty items."""
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def with_recalibrated(names: list[str], method: str) -> list[str]:
    """The predictor names plus ``<name>+<method>`` for each probabilistic one (``method="none"``: unchanged).

    ``names`` may hold set names (:mod:`toolkit.predictors.sets`); an empty
    ``names`` means every registered predictor.
    """
    if method not in METHODS:
        raise ConfigError(f"unknown --recalibrate {method!r}; known: {', '.join(METHODS)}")
    if method == "none":
        return names
    base = resolve_predictors(names)
    out = list(base)
    for n in base:
        if "+" not in n and get_predictor(n).probabilistic:
            out.append(f"{n}+{method}")
    return list(dict.fromkeys(out))


def parse_seeds(text: str | None) -> list[int]:
    """``"0,1,2"`` to ``[0, 1, 2]`` (``ConfigError`` for anything else)."""
    try:
        seeds = [int(t) for t in parse_list(text)]
    except ValueError:
        raise ConfigError(f"--seeds must be comma-separated integers, got {text!r}") from None
    if not seeds:
        raise ConfigError("--seeds needs at least one seed")
    return seeds


@dataclass
class CompareOutput:
    """Rows of the leaderboard, of the per-step curves and of the baseline differences, and where they went.

    ``seconds`` is the wall time of each stage of the run in this process:
    ``plan`` (building the grid: imports, reading and checking the data),
    ``jobs`` (running them) and ``aggregate`` (leaderboard rows, bootstrap
    intervals and the files written).
    """

    rows: list[dict[str, Any]]
    steps: list[dict[str, Any]]
    baseline: list[dict[str, Any]]
    summary: RunSummary
    columns: list[str]
    paths: RunDirectory
    seconds: dict[str, float] = field(default_factory=dict)
    reference: ReferenceRows | None = None


def failed_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of failed jobs (not the means over datasets)."""
    return [r for r in rows if r["status"] != "ok" and r["dataset"] != "mean"]


def build_jobs(config: CompareConfig, *, neighbours: bool = False) -> list[JobSpec]:
    """The grid of jobs: datasets x predictors x seeds (names and data checked first).

    Parameters
    ----------
    config : CompareConfig
    neighbours : bool
        Plan on the splits with neighbours, the jobs' own: when this process
        runs the jobs too (``inline``), so that it builds each split once.
    """
    known = (*PROTOCOLS, CARD_PROTOCOL)
    if config.protocol not in known:
        raise ConfigError(f"unknown protocol {config.protocol!r}{did_you_mean(config.protocol, known)}; "
                          f"known: {', '.join(known)}")
    choices = dataset_choices(config)
    for p in config.plugins:
        load_plugin(p)
    names = [] if not config.predictors and config.predictions else resolve_predictors(config.predictors)
    explicit = [n for n in names if n in config.predictors]
    if explicit:
        check_installed(explicit)
    infos = {n: get_predictor(n) for n in names}
    data_dir = str(resolve_data_dir(config.data_dir).resolve())
    window_counts: dict[str, dict[str, int]] = {}
    for c in choices:
        # Read every file now, so that bad data stops the run before any job starts; the window
        # counts go with the jobs (the runner starts the costliest first).
        split = build_split(choice_settings(c, config, neighbours=neighbours))
        window_counts[c.label] = split.counts()
        if len(split.test) == 0 or len(split.train) == 0:
            where = data_dir if c.source is None else (c.source.get("source") or c.label)
            raise DataError(f"{c.label} under {config.protocol} has {split.counts()} windows of "
                            f"{config.obs_len} + {config.pred_len} steps in {where}: nothing to train or test on")
        for n in names:  # an online predictor's parameters and stream, before any job is built or fitted
            check_stream = getattr(infos[n].factory, "check_stream", None)
            if getattr(infos[n].factory, "online", False) and callable(check_stream):
                try:
                    check_stream(split.test, **config.overrides)
                except ConfigError as exc:
                    raise ConfigError(f"{c.label} under {config.protocol}: {exc}") from None
    plugins = tuple(str(Path(p).resolve()) if p.endswith(".py") or Path(p).is_file() else p for p in config.plugins)
    code = plugin_code(plugins) if plugins else None  # read once: every process keys the jobs alike
    seeded_protocol = config.protocol == "random"
    specs = []
    for c in choices:
        for n in names:
            stochastic = infos[n].stochastic or seeded_protocol
            group = infos[n].model_group or "classical"
            seeds = list(dict.fromkeys(config.seeds))
            for seed in (seeds if stochastic else seeds[:1]):
                overrides = dict(config.overrides)
                overrides.setdefault("seed", seed)
                specs.append(JobSpec(
                    dataset=c.label, protocol=config.protocol, predictor=n, seed=seed,
                    obs_len=config.obs_len, pred_len=config.pred_len, stride=config.stride, quick=config.quick,
                    overrides=overrides, plugins=plugins, data_dir=data_dir, tag=dict(config.tags), group=group,
                    source=c.source, dt=job_dt(c, config.dt), fps=c.fps, fold=c.fold,
                    window_counts=dict(window_counts[c.label]), windows=config.windows, plugin_code=code,
                ))
    return specs + prediction_jobs(config, choices)


def stratified_jobs(records: list[JobResult], by: tuple[str, ...]) -> list[JobResult]:
    """The results, each successful one with the strata of its test windows.

    The strata of a split are computed once (per dataset, protocol, lengths
    and, under ``random``, seed) from the split the jobs ran on
    (:func:`toolkit.scoring.job.job_split_settings`). A job whose test windows are not that split's
    (same pedestrians in the same order) gets no strata, with a warning.

    Parameters
    ----------
    records : list of JobResult
    by : tuple of str
        Among :data:`toolkit.scoring.strata.STRATIFICATIONS`; empty: no strata.
    """
    jobs = list(records)
    if not by:
        return jobs
    known: dict[SplitSettings, tuple[np.ndarray, dict[str, np.ndarray]]] = {}
    out = []
    for record, job in zip(records, jobs):
        if job.status != "ok":
            out.append(job)
            continue
        key = job_split_settings(JobSpec.from_dict(record.spec))  # the seed counts under random only
        if key not in known:
            split = build_split(key)
            known[key] = (split.test.agent.astype(str), window_strata(split, by))
        agents, masks = known[key]
        if not np.array_equal(agents, np.asarray(job.agents).astype(str)):
            log.warning("%s on %s: its test windows are not those of the split; no rows per stratum",
                        job.predictor, job.dataset)
            out.append(job)
            continue
        out.append(replace(job, strata=masks))
    return out


def _row_identity(spec: dict[str, Any]) -> tuple[str, str, str, str]:
    """What names a job's rows in a leaderboard: dataset, protocol, predictor and tags (not the seed, the
    budgets or the toolkit's version, which change the values of a row, not which rows there are)."""
    tag = json.dumps(spec.get("tag") or {}, sort_keys=True, default=str)
    return str(spec.get("dataset")), str(spec.get("protocol")), str(spec.get("predictor")), tag


def check_rows_kept(paths: RunDirectory, specs: list[JobSpec], *, force: bool = False) -> None:
    """Refuse, in one line, a run that would replace a leaderboard holding rows it does not compute.

    The rows of the leaderboard already at ``paths.leaderboard`` are those of
    the jobs its manifest names (their records are in the results store). A
    run computing every one of them again (the same command, a superset, or
    ``--fresh``) goes ahead; so does any run with ``force``.

    Raises
    ------
    ConfigError
        The leaderboard exists and this run would drop some of its rows (they
        are named), or it exists without the manifest of the run that wrote it.
    """
    if force or not paths.leaderboard.is_file():
        return
    hint = "add --force to replace it, or give another --out"
    if not paths.manifest.is_file():
        raise ConfigError(f"{paths.leaderboard} exists and no run of this toolkit recorded its rows "
                          f"(no {paths.manifest}); {hint}")
    store = ResultStore(paths.store)
    ours = {_row_identity(s.to_dict()) for s in specs}
    earlier = [store.spec(k) for k in paths.read_manifest()]
    dropped = sorted({_row_identity(s) for s in earlier if s is not None} - ours)
    if not dropped:
        return
    predictors = list(dict.fromkeys(d[2] for d in dropped))
    datasets = list(dict.fromkeys(d[0] for d in dropped))
    raise ConfigError(
        f"{paths.leaderboard} holds {len(dropped)} row(s) of another run that this run would drop "
        f"({', '.join(predictors)} on {', '.join(datasets)}); {hint}, or name those predictors and datasets too "
        f"(finished jobs are reused)"
    )


def _planned_jobs(configs: list[CompareConfig], run: RunOptions, aggregate: AggregateOptions | None,
                  baseline: str | None, reference: ReferenceBundle | None = None,
                  ) -> tuple[list[JobSpec], ReferenceRows | None]:
    """The jobs of a grid, every name, option and data file checked (what a run does before any job starts),
    and, with a reference bundle, the bundle's rows it shows (checked against the run's windows)."""
    specs = [s for c in configs for s in build_jobs(c, neighbours=run.backend == "inline")]
    if aggregate is not None and aggregate.n_resamples < 0:
        raise ConfigError(f"--bootstrap must be >= 0, got {aggregate.n_resamples}")
    run.check()
    kept = None
    if reference is not None:
        if len(configs) != 1:
            raise ConfigError("--reference places the rows of one protocol: give one configuration")
        kept = reference_rows(configs[0], reference, aggregate, {s.predictor for s in specs})
    known = {s.predictor for s in specs} | {k.row.labels["predictor"] for k in (kept.kept if kept else [])}
    if baseline is not None and baseline not in known:
        raise ConfigError(f"--baseline {baseline!r} is not among the predictors compared"
                          + (" nor in the reference bundle" if kept else ""))
    return specs, kept


@dataclass(frozen=True)
class GridPlan:
    """What a run would do (``--dry-run``): its jobs, how many the results store already holds, and where.

    Parameters
    ----------
    specs : list of JobSpec
    finished : int
        Jobs whose records the results store of ``out`` holds (a run takes them from it).
    out : Path
        The leaderboard CSV.
    """

    specs: list[JobSpec]
    finished: int
    out: Path

    def describe(self) -> str:
        """One line: the jobs planned, over which predictors and datasets, and how many are finished."""
        predictors = list(dict.fromkeys(s.predictor for s in self.specs))
        datasets = list(dict.fromkeys(s.dataset for s in self.specs))
        return (f"dry run: {len(self.specs)} job(s) planned ({len(predictors)} predictor(s): {', '.join(predictors)}; "
                f"{len(datasets)} dataset(s): {', '.join(datasets)}), {self.finished} already in the results store "
                f"of {self.out}; nothing was run or written")


def plan_grid(
    configs: list[CompareConfig], *, out: str | Path, run: RunOptions | None = None,
    aggregate: AggregateOptions | None = None, baseline: str | None = None, by: tuple[str, ...] | str = (),
    force: bool = False, reference: ReferenceBundle | None = None,
) -> GridPlan:
    """Check a grid as :func:`run_grid` would, up to the moment its first job would start, and run nothing.

    Every name, option and data file is checked and the jobs are planned
    (the data is read); a leaderboard at ``out`` that the run would refuse to
    replace is refused the same way (:func:`check_rows_kept`), and so is a
    reference bundle whose windows are not the run's. Nothing is written.
    The parameters are those of :func:`run_grid`.

    Raises
    ------
    ConfigError, RegistryError, DataError
        As :func:`run_grid` would, before any job.
    """
    check_by(by)
    if reference is not None and by:
        raise ConfigError("--by cannot be used with --reference: the bundle holds rows over all test windows, "
                          "not per stratum")
    specs, _ = _planned_jobs(configs, run or RunOptions(), aggregate, baseline, reference)
    paths = RunDirectory(out)
    check_rows_kept(paths, specs, force=force)
    store = ResultStore(paths.store)
    finished = sum(store.has(job_key(s)) for s in specs) if paths.store.is_dir() else 0
    return GridPlan(specs, finished, Path(out))


def run_inputs(specs: list[JobSpec]) -> list[tuple[str, str]]:
    """The files the jobs read that are the user's own (datasets' files and cards, prediction files)."""
    inputs: dict[str, str] = {}
    for s in specs:
        for what, path in source_inputs(s.source):
            inputs.setdefault(path, what)
        if s.prediction_file is not None:
            inputs.setdefault(s.prediction_file.path, f"the prediction file of {s.predictor!r}")
    return [(what, path) for path, what in inputs.items()]


def run_compare(
    config: CompareConfig, *, out: str | Path, run: RunOptions | None = None,
    aggregate: AggregateOptions | None = None, baseline: str | None = None, by: tuple[str, ...] | str = (),
    force: bool = False, on_table: Callable[[list[dict[str, Any]]], None] | None = None,
    reference: ReferenceBundle | None = None,
) -> CompareOutput:
    """Run the grid of one configuration; see :func:`run_grid` for the options and files written."""
    return run_grid([config], out=out, run=run, aggregate=aggregate, baseline=baseline, by=by, force=force,
                    on_table=on_table, reference=reference)


def _spec_groups(specs: list[JobSpec]) -> list[list[str]]:
    """The job keys of each row's group (its seeds), in grid order."""
    groups: dict[tuple[str, str, str, str], list[str]] = {}
    for s in specs:
        keys = groups.setdefault((s.dataset, s.protocol, s.predictor, json.dumps(dict(s.tag), sort_keys=True,
                                                                                    default=str)), [])
        if job_key(s) not in keys:
            keys.append(job_key(s))
    return list(groups.values())


def _also_on_record(run: RunOptions, also: Callable[[JobResult], None]) -> RunOptions:
    """``run`` whose ``on_record`` also calls ``also`` (after the one it had)."""
    earlier = run.on_record

    def on_record(rec: JobResult) -> None:
        if earlier is not None:
            earlier(rec)
        also(rec)

    return replace(run, on_record=on_record)


def _table_key(dataset: str, protocol: str, tags: dict[str, Any]) -> tuple[str, str, str]:
    return dataset, protocol, json.dumps(tags, sort_keys=True, default=str)


def _tables_as_they_complete(
    specs: list[JobSpec], run: RunOptions, by: tuple[str, ...], aggregate: AggregateOptions | None,
    on_table: Callable[[list[dict[str, Any]]], None],
) -> RunOptions:
    """``run`` with an ``on_record`` that hands ``on_table`` each table's rows once all its jobs have a result.

    A table is one dataset under one protocol and tags (as the printed
    leaderboard groups rows); its rows are those :func:`aggregate_jobs` gives
    for its jobs alone (the means over datasets left out), without bootstrap
    intervals, so this costs means only. The values are the final
    leaderboard's: a row depends on its own jobs only, and intervals are the
    one thing left out. A failing ``on_table`` is logged, never the run's
    failure.
    """
    tables: dict[tuple[str, str, str], list[str]] = {}
    for s in specs:
        keys = tables.setdefault(_table_key(s.dataset, s.protocol, dict(s.tag)), [])
        if job_key(s) not in keys:
            keys.append(job_key(s))
    arrived: dict[str, JobResult] = {}
    shown: set[tuple[str, str, str]] = set()
    quick = AggregateOptions(n_resamples=0, level=(aggregate or AggregateOptions()).level)

    def on_record(rec: JobResult) -> None:
        arrived[rec.key] = rec
        for table, keys in tables.items():
            if table in shown or not all(k in arrived for k in keys):
                continue
            shown.add(table)
            try:
                rows, _ = aggregate_jobs(stratified_jobs([arrived[k] for k in keys], by), quick)
                on_table([r for r in rows if r["dataset"] != MEAN_DATASET])
            except Exception as exc:  # noqa: BLE001 - an early table is a courtesy; the run goes on
                log.warning("could not show the table of %s before the end of the run: %s", table[0], exc)

    return _also_on_record(run, on_record)


def run_grid(
    configs: list[CompareConfig],
    *,
    out: str | Path,
    run: RunOptions | None = None,
    aggregate: AggregateOptions | None = None,
    baseline: str | None = None,
    by: tuple[str, ...] | str = (),
    force: bool = False,
    on_table: Callable[[list[dict[str, Any]]], None] | None = None,
    reference: ReferenceBundle | None = None,
) -> CompareOutput:
    """Run the jobs of one or more configurations as one grid, then write the leaderboard files.

    Writes the leaderboard CSV ``out``, ``<out>.steps.csv`` (per-step curves)
    and, with ``baseline``, ``<out>.baseline.csv`` (paired differences).
    Finished jobs are kept in ``<out dir>/<out stem>.runs/store`` and skipped
    when the same command runs again (``run.fresh`` recomputes them). All
    files are written atomically; their paths are
    :class:`toolkit.results.layout.RunDirectory`. One run at a time
    uses a run directory: a second run on the same ``out`` is refused in one
    line (:class:`toolkit.errors.BusyError`) while the first holds its lock;
    at start, the debris of killed earlier runs is swept. A leaderboard
    already at ``out`` holding rows this run would not compute again is never
    replaced silently: the run is refused in one line before any job starts
    (:func:`check_rows_kept`), unless ``force``.

    Parameters
    ----------
    configs : list of CompareConfig
    out : str or Path
        The leaderboard CSV.
    run : RunOptions, optional
        How the jobs run (parallelism, backend, timeout, ``fresh``, progress).
    aggregate : AggregateOptions, optional
        Bootstrap resamples, level and seed.
    baseline : str, optional
        A predictor among those compared: adds the paired differences to it.
    by : tuple of str, or str
        ``category`` and/or ``difficulty``: adds rows per stratum of the test
        windows (column ``stratum``; ``all`` for the rows over every window),
        see :mod:`toolkit.scoring.strata`.
    force : bool
        Replace a leaderboard at ``out`` even when it holds rows of another
        run (their records stay in the results store).
    on_table : callable, optional
        Called with the rows of each table (one dataset under one protocol
        and tags) as soon as all its jobs have a result, while the others
        run: the final rows' values without their bootstrap intervals (see
        :func:`_tables_as_they_complete`).
    reference : ReferenceBundle, optional
        Show the bundle's rows of every predictor this run does not compute
        (protocol and datasets of the one configuration), marked
        ``source=reference``, with their means over datasets and paired
        differences; refused in one line before any job runs when the
        bundle's windows, data or bootstrap settings are not the run's
        (:mod:`toolkit.experiments.reference`).
    """
    by = check_by(by)
    if reference is not None and by:
        raise ConfigError("--by cannot be used with --reference: the bundle holds rows over all test windows, "
                          "not per stratum")
    cut = sorted({c.windows for c in configs if c.windows == "cvm"})
    if by and cut:
        raise ConfigError(f"--by needs whole test futures; the {cut[0]!r} windows cut some short "
                          "(use the sgan or trajectron window rule)")
    run = run or RunOptions()
    run.check()  # before any work (planning the jobs reads the data)
    if aggregate is not None and aggregate.n_resamples < 0:
        raise ConfigError(f"--bootstrap must be >= 0, got {aggregate.n_resamples}")
    t0 = time.perf_counter()
    specs, kept = _planned_jobs(configs, run, aggregate, baseline, reference)
    if on_table is not None:
        run = _tables_as_they_complete(specs, run, by, aggregate, on_table)
    early = None
    if not by:  # rows per stratum are cut from records made at the end: those are summarised there
        early = GroupsAsTheyComplete(_spec_groups(specs), aggregate)
        run = _also_on_record(run, early.add)
    seconds = {"plan": time.perf_counter() - t0}
    paths = RunDirectory(out).for_new_run()
    outputs = [("--out", paths.leaderboard), ("--out's per-step CSV", paths.steps)]
    outputs += [("--out's baseline CSV", paths.baseline)] if baseline is not None else []
    check_spares_inputs(outputs, run_inputs(specs))
    started = time.time()
    with exclusive_lock(paths.lock, what=f"the run directory {paths.run_dir}"):
        check_rows_kept(paths, specs, force=force)
        removed = paths.sweep_debris(started)
        if removed:
            log.info("removed %d file(s) left by killed runs under %s", len(removed), paths.run_dir)
        t0 = time.perf_counter()
        summary = run_jobs(specs, paths, run, executor=EXECUTOR)
        t1 = time.perf_counter()
        earlier = kept.kept if kept is not None else []
        rows, values = aggregate_jobs(stratified_jobs(summary.records, by), aggregate, kept=earlier,
                                      kept_means=kept.means if kept is not None else (), early=early)
        paths.write_manifest([job_key(s) for s in specs])
        tags = list(dict.fromkeys(k for c in configs for k in c.tags))
        columns = leaderboard_columns(tags + ([STRATUM] if by else []))
        write_csv(rows, paths.leaderboard, columns)
        steps = [r for k in earlier for r in k.steps] + step_table(values, aggregate)
        write_csv(steps, paths.steps, step_table_columns(tags))
        base: list[dict[str, Any]] = []
        if baseline is not None:
            base = baseline_rows(values, baseline, options=aggregate)
            write_csv(base, paths.baseline, baseline_columns(tags))
        seconds.update(jobs=t1 - t0, aggregate=time.perf_counter() - t1)
    return CompareOutput(rows, steps, base, summary, columns, paths, seconds, kept)
