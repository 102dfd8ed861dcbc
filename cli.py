"""Command line of the trajectory-forecaster comparison toolkit.

Only option parsing lives here; every computation is a library call. Each
option is declared once below (name and help text) and reused by every
command that takes it; a command gives only its default. Run
``python cli.py --help``.
"""

from __future__ import annotations

import logging
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Iterator, List, Optional

import typer

from toolkit.data.scenes import download_data, resolve_data_dir, verify_data
from toolkit.data.synthetic import write_synthetic_data
from toolkit.errors import ToolkitError
from toolkit.evaluation.aggregate import AggregateOptions
from toolkit.evaluation.leaderboard import (
    format_baseline,
    format_sweep_tables,
    format_tables,
)
from toolkit.experiments.compare import (
    CompareConfig,
    failed_rows,
    parse_list,
    parse_seeds,
    run_compare,
    with_recalibrated,
)
from toolkit.experiments.figures import all_figures, draw_figures
from toolkit.experiments.paper import PAPER_CITATION
from toolkit.experiments.reproduce import format_comparison, run_reproduce
from toolkit.experiments.sweep import parse_values, run_sweep
from toolkit.predictors.registry import load_plugin, registered_predictors
from toolkit.progress import set_quiet
from toolkit.runs.runner import RunOptions

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Compare probabilistic pedestrian trajectory forecasters on ETH/UCY: one evaluator, one leaderboard.",
)
data_app = typer.Typer(no_args_is_help=True, help="Find, download and verify the ETH/UCY data.")
app.add_typer(data_app, name="data")

# ------------------------------------------------------------------ options, each declared once
# What the grid runs on
Datasets = Annotated[str, typer.Option(help="Comma-separated scenes: eth, hotel, univ, zara1, zara2.")]
Predictors = Annotated[str, typer.Option(
    help="Comma-separated predictor names (empty: every registered one; for reproduce, the paper's six variants "
         "and constant velocity).")]
Protocol = Annotated[str, typer.Option(
    help="within (default, leakage-free), loo (leave one scene out), random (the paper's leaky split).")]
ObsLen = Annotated[int, typer.Option(help="Observed steps (0.4 s each).")]
PredLen = Annotated[int, typer.Option(help="Predicted steps (0.4 s each), unless a sweep sets them.")]
Stride = Annotated[int, typer.Option(help="Steps between window starts.")]
Seed = Annotated[int, typer.Option(
    help="Seed of training, sampling and the random split (see also --seeds); for data synthetic, of the walkers.")]
Seeds = Annotated[Optional[str], typer.Option(help="Comma-separated seeds: every stochastic job repeats per seed.")]
DataDir = Annotated[Optional[Path], typer.Option(
    help="ETH/UCY data directory (else $TRAJ_DATA_DIR, else the user cache).")]
Plugin = Annotated[Optional[List[str]], typer.Option(
    "--plugin", help="A module name or .py file registering predictors (repeatable).")]
# The predictors' budgets and the model cache
Quick = Annotated[bool, typer.Option("--quick", help="Small budgets for a fast look (not the paper's recipe).")]
Dropout = Annotated[Optional[float], typer.Option(help="Dropout p of the networks (default 0.2).")]
McSamples = Annotated[Optional[int], typer.Option(help="MC-dropout passes N (default 30), unless swept.")]
Epochs = Annotated[Optional[int], typer.Option(help="Maximum training epochs of the networks.")]
Retrain = Annotated[bool, typer.Option("--retrain", help="Train networks even when the model cache has them.")]
CacheDir = Annotated[Optional[Path], typer.Option(
    help="Model cache directory (else $TRAJ_CACHE_DIR, else the user cache).")]
Recalibrate = Annotated[str, typer.Option(
    help="none, scale or conformal: also score every probabilistic predictor recalibrated on validation windows "
         "(as '<name>+scale' / '<name>+conformal').")]
# What is written
Out = Annotated[Path, typer.Option(
    help="Leaderboard CSV, written atomically (a sweep's adds sweep_param and sweep_value); its side files and "
         "results store go next to it.")]
OutDir = Annotated[Optional[Path], typer.Option(
    help="Where the files go (plot: the PNG files, default <results stem>.figures/; reproduce: the two "
         "leaderboards, figures and reports).")]
Baseline = Annotated[Optional[str], typer.Option(
    help="Add paired differences of every predictor to this one, with bootstrap intervals.")]
Bootstrap = Annotated[int, typer.Option(help="Bootstrap resamples (of pedestrians) per interval; 0 for none.")]
Figures = Annotated[bool, typer.Option(help="Draw the sweep's figures next to the CSV.")]
# How the jobs run
Jobs = Annotated[Optional[int], typer.Option("--jobs", help="Parallel jobs (default: the number of cores).")]
Backend = Annotated[str, typer.Option(
    help="local (processes on this machine), dask (an existing cluster) or inline.")]
Scheduler = Annotated[Optional[str], typer.Option(help="Dask scheduler address, e.g. tcp://127.0.0.1:8786.")]
JobTimeout = Annotated[Optional[float], typer.Option(
    help="Seconds a job may run before it is killed and marked failed.")]
Fresh = Annotated[bool, typer.Option("--fresh", help="Ignore finished jobs in the results store and recompute them.")]
Quiet = Annotated[bool, typer.Option("--quiet", help="No progress bars.")]
Verbose = Annotated[bool, typer.Option("--verbose", help="Log progress messages.")]
# Sweeps
Param = Annotated[str, typer.Option(
    "--param", help="dropout, horizon (seconds), pred_len (steps), or any predictor parameter (e.g. mc_samples).")]
Values = Annotated[Optional[str], typer.Option(
    help="Comma-separated values (default for dropout: 0.2,0.3,0.4,0.5; horizon: 3.2,4.8,6.4,8.0).")]
InferenceOnly = Annotated[bool, typer.Option(
    "--inference-only", help="Dropout sweep of the inference p over one trained model per network.")]
# Figures
Results = Annotated[Path, typer.Argument(help="A leaderboard or sweep CSV written by compare, sweep or reproduce.")]
Kind = Annotated[str, typer.Option(help="all, window, covariance, reliability or sweep.")]
Dataset = Annotated[Optional[str], typer.Option(help="Dataset (default: every one of the results).")]
Predictor = Annotated[Optional[str], typer.Option(help="Predictor(s), comma-separated (default: all).")]
Window = Annotated[str, typer.Option(
    help="For --kind window: uncertain, wrong, first, or a test-window index kept for figures.")]
# Synthetic data
SyntheticDir = Annotated[Path, typer.Argument(help="Directory to write (ETH/UCY layout and file names).")]
Agents = Annotated[int, typer.Option(help="Walkers per file.")]
Steps = Annotated[int, typer.Option(help="Steps per walker.")]


@contextmanager
def _errors_as_one_line() -> Iterator[None]:
    try:
        yield
    except ToolkitError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt:
        typer.secho("interrupted: rows already written are kept", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=130) from None


def _setup(verbose: bool, quiet: bool, plugins: list[str] | None) -> None:
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    set_quiet(quiet)
    for spec in plugins or []:
        load_plugin(spec)


def _network_overrides(dropout, mc_samples, epochs, retrain, cache_dir) -> dict:
    return {
        k: v
        for k, v in {
            "dropout": dropout,
            "mc_samples": mc_samples,
            "epochs": epochs,
            "retrain": retrain or None,
            "cache_dir": str(cache_dir.resolve()) if cache_dir else None,
        }.items()
        if v is not None
    }


def _report_failures(rows: list[dict], *, with_protocol: bool = False) -> None:
    """One red line per failed row, then exit non-zero (the results are already written)."""
    failed = failed_rows(rows)
    for r in failed:
        where = f"{r['dataset']} ({r['protocol']})" if with_protocol else r["dataset"]
        typer.secho(f"failed: {r['predictor']} on {where}: {r['error']}", fg=typer.colors.RED, err=True)
    if failed:
        raise typer.Exit(code=1)


@app.command()
def compare(
    datasets: Datasets = "eth,zara1,zara2",
    predictors: Predictors = "",
    protocol: Protocol = "within",
    obs_len: ObsLen = 8,
    pred_len: PredLen = 12,
    stride: Stride = 1,
    seed: Seed = 0,
    seeds: Seeds = None,
    data_dir: DataDir = None,
    plugin: Plugin = None,
    out: Out = Path("results/leaderboard.csv"),
    quick: Quick = False,
    dropout: Dropout = None,
    mc_samples: McSamples = None,
    epochs: Epochs = None,
    retrain: Retrain = False,
    cache_dir: CacheDir = None,
    recalibrate: Recalibrate = "none",
    baseline: Baseline = None,
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    backend: Backend = "local",
    scheduler: Scheduler = None,
    job_timeout: JobTimeout = None,
    fresh: Fresh = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Evaluate predictors on datasets under one protocol; print tables and write the leaderboard CSV."""
    with _errors_as_one_line():
        _setup(verbose, quiet, plugin)
        seed_list = parse_seeds(seeds) if seeds else [seed]
        config = CompareConfig(
            datasets=parse_list(datasets),
            predictors=with_recalibrated(parse_list(predictors), recalibrate),
            protocol=protocol,
            obs_len=obs_len,
            pred_len=pred_len,
            stride=stride,
            seeds=seed_list,
            data_dir=data_dir,
            quick=quick,
            overrides=_network_overrides(dropout, mc_samples, epochs, retrain, cache_dir),
            plugins=list(plugin or []),
        )
        result = run_compare(
            config, out=out, baseline=baseline, aggregate=AggregateOptions(n_resamples=bootstrap, seed=seed_list[0]),
            run=RunOptions(n_jobs=jobs, backend=backend, scheduler=scheduler, timeout=job_timeout, fresh=fresh,
                           progress=not quiet),
        )
        typer.echo(format_tables(result.rows))
        if baseline:
            typer.echo("")
            typer.echo(format_baseline(result.baseline))
        paths = result.paths
        typer.echo(f"\nleaderboard written to {out} (per-step curves: {paths.steps}"
                   + (f", differences to {baseline}: {paths.baseline}" if baseline else "") + ")")
        typer.echo(result.summary.describe())
        _report_failures(result.rows)


@app.command()
def sweep(
    param: Param,
    values: Values = None,
    inference_only: InferenceOnly = False,
    datasets: Datasets = "eth,zara1,zara2",
    predictors: Predictors = "lstm,lstm-mc,cnn,cnn-mc,cnn-lstm,cnn-lstm-mc",
    protocol: Protocol = "within",
    obs_len: ObsLen = 8,
    pred_len: PredLen = 12,
    seeds: Seeds = "0",
    data_dir: DataDir = None,
    plugin: Plugin = None,
    out: Out = Path("results/sweep.csv"),
    figures: Figures = True,
    quick: Quick = False,
    mc_samples: McSamples = None,
    epochs: Epochs = None,
    retrain: Retrain = False,
    cache_dir: CacheDir = None,
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    backend: Backend = "local",
    scheduler: Scheduler = None,
    job_timeout: JobTimeout = None,
    fresh: Fresh = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Sweep one parameter over values; write one CSV and its figures (interrupted sweeps resume)."""
    with _errors_as_one_line():
        _setup(verbose, quiet, plugin)
        seed_list = parse_seeds(seeds)
        vals = parse_values(param, values)
        base = CompareConfig(
            datasets=parse_list(datasets), predictors=parse_list(predictors), protocol=protocol, obs_len=obs_len,
            pred_len=pred_len, seeds=seed_list, data_dir=data_dir, quick=quick,
            overrides=_network_overrides(None, mc_samples, epochs, retrain, cache_dir), plugins=list(plugin or []),
        )
        result = run_sweep(
            base, param, vals, out=out, inference_only=inference_only,
            aggregate=AggregateOptions(n_resamples=bootstrap, seed=seed_list[0]),
            run=RunOptions(n_jobs=jobs, backend=backend, scheduler=scheduler, timeout=job_timeout, fresh=fresh,
                           progress=not quiet),
        )
        typer.echo(format_sweep_tables(result.rows, param, vals))
        typer.echo(f"\nsweep written to {out}")
        if figures:
            for path in all_figures(out):
                typer.echo(f"figure: {path}")
        typer.echo(result.summary.describe())
        if result.summary.failed:
            raise typer.Exit(code=1)


@app.command()
def plot(
    results: Results,
    kind: Kind = "all",
    dataset: Dataset = None,
    predictor: Predictor = None,
    window: Window = "uncertain",
    out_dir: OutDir = None,
) -> None:
    """Draw figures from saved results, without retraining."""
    with _errors_as_one_line():
        _setup(False, True, None)
        paths = draw_figures(results, kind, out_dir, datasets=[dataset] if dataset else None,
                             predictors=parse_list(predictor) or None, window=window)
        for path in paths:
            typer.echo(f"figure: {path}")


@app.command()
def reproduce(
    out_dir: OutDir = Path("results/reproduce"),
    datasets: Datasets = "eth,zara1,zara2",
    predictors: Predictors = "",
    seed: Seed = 0,
    data_dir: DataDir = None,
    quick: Quick = False,
    epochs: Epochs = None,
    retrain: Retrain = False,
    cache_dir: CacheDir = None,
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    fresh: Fresh = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Re-run the paper's Table 1 setting under its random split and under within; print ours beside the paper's."""
    with _errors_as_one_line():
        _setup(verbose, quiet, None)
        result = run_reproduce(
            out_dir, data_dir=data_dir, datasets=parse_list(datasets), predictors=parse_list(predictors) or None,
            seed=seed, quick=quick, overrides=_network_overrides(None, None, epochs, retrain, cache_dir),
            aggregate=AggregateOptions(n_resamples=bootstrap, seed=seed),
            run=RunOptions(n_jobs=jobs, fresh=fresh, progress=not quiet),
        )
        typer.echo(f"Paper: {PAPER_CITATION}")
        typer.echo(format_comparison(result.comparison))
        typer.echo("")
        for line in result.findings:
            typer.echo(line if line.startswith("  ") else f"- {line}")
        typer.echo(f"\nreport: {result.report_html} (self-contained), {result.report_md}")
        _report_failures([r for o in result.outputs.values() for r in o.rows], with_protocol=True)


@app.command("predictors")
def list_predictors(plugin: Plugin = None) -> None:
    """List every registered predictor, whether it is probabilistic, and what it does."""
    with _errors_as_one_line():
        _setup(False, True, plugin)
        infos = registered_predictors()
        width = max((len(n) for n in infos), default=4)
        for name, info in infos.items():
            kind = "probabilistic" if info.probabilistic else "deterministic"
            typer.echo(f"{name.ljust(width)}  {kind:<13}  {info.description}")


@data_app.command("download")
def data_download(data_dir: DataDir = None, quiet: Quiet = False) -> None:
    """Download the public ETH/UCY copies and verify their SHA-256 checksums."""
    with _errors_as_one_line():
        _setup(False, quiet, None)
        target = download_data(data_dir, progress=not quiet)
        typer.echo(f"ETH/UCY data ready in {target}")


@data_app.command("info")
def data_info(data_dir: DataDir = None) -> None:
    """Say where the data is and whether every file matches its checksum."""
    with _errors_as_one_line():
        root = resolve_data_dir(data_dir)
        status = verify_data(root)
        bad = {k: v for k, v in status.items() if v != "ok"}
        typer.echo(f"data directory: {root}")
        typer.echo(f"{len(status) - len(bad)} of {len(status)} files verified")
        for k, v in bad.items():
            typer.secho(f"  {k}: {v}", fg=typer.colors.YELLOW)


@data_app.command("synthetic")
def data_synthetic(out_dir: SyntheticDir, agents: Agents = 30, steps: Steps = 60, seed: Seed = 0) -> None:
    """Write a seeded synthetic data directory of constant-velocity walkers (offline demos and tests)."""
    with _errors_as_one_line():
        typer.echo(f"synthetic data written to {write_synthetic_data(out_dir, n_agents=agents, n_steps=steps, seed=seed)}")


def main() -> None:
    """Entry point of the ``traj`` console script."""
    app()


if __name__ == "__main__":
    main()
