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

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import exclusive_lock
from toolkit.data.protocols import CARD_PROTOCOL, PROTOCOLS
from toolkit.data.scenes import resolve_data_dir
from toolkit.data.splits import SplitSettings, build_split
from toolkit.errors import ConfigError, DataError, did_you_mean
from toolkit.experiments.config import CompareConfig
from toolkit.experiments.dataset_choices import choice_settings, dataset_choices, job_dt, source_inputs
from toolkit.experiments.prediction_jobs import prediction_jobs
from toolkit.experiments.validation import check_spares_inputs
from toolkit.plugin_code import plugin_code
from toolkit.predictors.recalibration import METHODS
from toolkit.predictors.registry import (
    check_installed,
    get_predictor,
    installed_predictors,
    load_plugin,
    registered_predictors,
)
from toolkit.results.aggregate import (
    STRATUM,
    AggregateOptions,
    aggregate_jobs,
    baseline_columns,
    baseline_rows,
    step_table,
    step_table_columns,
)
from toolkit.results.layout import RunDirectory
from toolkit.results.leaderboard import leaderboard_columns, write_csv
from toolkit.results.result import JobResult
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.runs.runner import RunOptions, RunSummary, run_jobs
from toolkit.scoring.job import EXECUTOR, job_split_settings
from toolkit.scoring.strata import check_by, window_strata

__all__ = [
    "CompareConfig", "CompareOutput", "build_jobs", "run_compare", "run_grid", "parse_list", "parse_seeds",
    "with_recalibrated", "failed_rows", "stratified_jobs", "run_inputs",
]

log = logging.getLogger(__name__)


def parse_list(text: str | None) -> list[str]:
    """Split a comma-separated option into stripped, non-empty items."""
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def with_recalibrated(names: list[str], method: str) -> list[str]:
    """The predictor names plus ``<name>+<method>`` for each probabilistic one (``method="none"``: unchanged).

    An empty ``names`` means every registered predictor.
    """
    if method not in METHODS:
        raise ConfigError(f"unknown --recalibrate {method!r}; known: {', '.join(METHODS)}")
    if method == "none":
        return names
    base = names or installed_predictors(list(registered_predictors()))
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
    names = list(dict.fromkeys(config.predictors))
    if names:
        check_installed(names)
    elif not config.predictions:
        names = installed_predictors(list(registered_predictors()))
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
                    window_counts=dict(window_counts[c.label]), plugin_code=code,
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
) -> CompareOutput:
    """Run the grid of one configuration; see :func:`run_grid` for the options and files written."""
    return run_grid([config], out=out, run=run, aggregate=aggregate, baseline=baseline, by=by)


def run_grid(
    configs: list[CompareConfig],
    *,
    out: str | Path,
    run: RunOptions | None = None,
    aggregate: AggregateOptions | None = None,
    baseline: str | None = None,
    by: tuple[str, ...] | str = (),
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
    at start, the debris of killed earlier runs is swept.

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
    """
    by = check_by(by)
    run = run or RunOptions()
    t0 = time.perf_counter()
    specs = [s for c in configs for s in build_jobs(c, neighbours=run.backend == "inline")]
    seconds = {"plan": time.perf_counter() - t0}
    if aggregate is not None and aggregate.n_resamples < 0:
        raise ConfigError(f"--bootstrap must be >= 0, got {aggregate.n_resamples}")
    run.check()
    if baseline is not None and baseline not in {s.predictor for s in specs}:
        raise ConfigError(f"--baseline {baseline!r} is not among the predictors compared")
    paths = RunDirectory(out).for_new_run()
    outputs = [("--out", paths.leaderboard), ("--out's per-step CSV", paths.steps)]
    outputs += [("--out's baseline CSV", paths.baseline)] if baseline is not None else []
    check_spares_inputs(outputs, run_inputs(specs))
    started = time.time()
    with exclusive_lock(paths.lock, what=f"the run directory {paths.run_dir}"):
        removed = paths.sweep_debris(started)
        if removed:
            log.info("removed %d file(s) left by killed runs under %s", len(removed), paths.run_dir)
        t0 = time.perf_counter()
        summary = run_jobs(specs, paths, run, executor=EXECUTOR)
        t1 = time.perf_counter()
        rows, values = aggregate_jobs(stratified_jobs(summary.records, by), aggregate)
        paths.write_manifest([job_key(s) for s in specs])
        tags = list(dict.fromkeys(k for c in configs for k in c.tags))
        columns = leaderboard_columns(tags + ([STRATUM] if by else []))
        write_csv(rows, paths.leaderboard, columns)
        steps = step_table(values, aggregate)
        write_csv(steps, paths.steps, step_table_columns(tags))
        base: list[dict[str, Any]] = []
        if baseline is not None:
            base = baseline_rows(values, baseline, options=aggregate)
            write_csv(base, paths.baseline, baseline_columns(tags))
        seconds.update(jobs=t1 - t0, aggregate=time.perf_counter() - t1)
    return CompareOutput(rows, steps, base, summary, columns, paths, seconds)
