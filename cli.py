"""Command line of the trajectory-forecaster comparison toolkit.

Only option parsing lives here; every computation is a library call.
Run ``python cli.py --help``.
"""

from __future__ import annotations

import logging
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, List, Optional

import typer

from toolkit.errors import ToolkitError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Compare probabilistic pedestrian trajectory forecasters on ETH/UCY: one evaluator, one leaderboard.",
)
data_app = typer.Typer(no_args_is_help=True, help="Find, download and verify the ETH/UCY data.")
app.add_typer(data_app, name="data")


class _Failed(Exception):
    """Raised to exit non-zero after results were written (some predictors failed)."""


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
    from toolkit.predictors.registry import load_plugin
    from toolkit.progress import set_quiet

    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    set_quiet(quiet)
    for spec in plugins or []:
        load_plugin(spec)


PluginOpt = typer.Option(None, "--plugin", help="A module name or .py file registering predictors (repeatable).")


@app.command()
def compare(
    datasets: str = typer.Option("eth,zara1,zara2", help="Comma-separated scenes: eth, hotel, univ, zara1, zara2."),
    predictors: str = typer.Option("", help="Comma-separated predictor names (default: every registered one)."),
    protocol: str = typer.Option("within", help="within (default, leakage-free), loo (leave one scene out), random (the paper's leaky split)."),
    obs_len: int = typer.Option(8, help="Observed steps (0.4 s each)."),
    pred_len: int = typer.Option(12, help="Predicted steps (0.4 s each)."),
    stride: int = typer.Option(1, help="Steps between window starts."),
    seed: int = typer.Option(0, help="Seed of training, sampling and the random split (see also --seeds)."),
    seeds: Optional[str] = typer.Option(None, help="Comma-separated seeds: every stochastic job repeats per seed."),
    data_dir: Optional[Path] = typer.Option(None, help="ETH/UCY data directory (else $TRAJ_DATA_DIR, else the user cache)."),
    plugin: Optional[List[str]] = PluginOpt,
    out: Path = typer.Option(Path("results/leaderboard.csv"), help="Leaderboard CSV path (written atomically)."),
    quick: bool = typer.Option(False, "--quick", help="Small budgets for a fast look."),
    dropout: Optional[float] = typer.Option(None, help="Dropout p of the networks (default 0.2)."),
    mc_samples: Optional[int] = typer.Option(None, help="MC-dropout passes N (default 30)."),
    epochs: Optional[int] = typer.Option(None, help="Maximum training epochs of the networks."),
    retrain: bool = typer.Option(False, "--retrain", help="Train networks even when the model cache has them."),
    cache_dir: Optional[Path] = typer.Option(None, help="Model cache directory (else $TRAJ_CACHE_DIR, else the user cache)."),
    recalibrate: str = typer.Option("none", help="none, scale or conformal: also score every probabilistic predictor recalibrated on validation windows (as '<name>+scale' / '<name>+conformal')."),
    baseline: Optional[str] = typer.Option(None, help="Add paired differences of every predictor to this one, with bootstrap intervals."),
    bootstrap: int = typer.Option(1000, help="Bootstrap resamples (of pedestrians) per interval; 0 for none."),
    jobs: Optional[int] = typer.Option(None, "--jobs", help="Parallel jobs (default: the number of cores)."),
    backend: str = typer.Option("local", help="local (processes on this machine), dask (an existing cluster) or inline."),
    scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address, e.g. tcp://127.0.0.1:8786."),
    job_timeout: Optional[float] = typer.Option(None, help="Seconds a job may run before it is killed and marked failed."),
    fresh: bool = typer.Option(False, "--fresh", help="Ignore finished jobs in the results store and recompute them."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
    verbose: bool = typer.Option(False, "--verbose", help="Log progress messages."),
) -> None:
    """Evaluate predictors on datasets under one protocol; print tables and write the leaderboard CSV."""
    from toolkit.evaluation.aggregate import AggregateOptions
    from toolkit.evaluation.leaderboard import format_baseline, format_tables
    from toolkit.experiments.compare import (
        CompareConfig,
        parse_list,
        parse_seeds,
        run_compare,
        side_paths,
        with_recalibrated,
    )

    with _errors_as_one_line():
        _setup(verbose, quiet, plugin)
        seed_list = parse_seeds(seeds) if seeds else [seed]
        overrides = _network_overrides(dropout, mc_samples, epochs, retrain, cache_dir)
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
            overrides=overrides,
            plugins=list(plugin or []),
        )
        result = run_compare(
            config, out=out, n_jobs=jobs, backend=backend, scheduler=scheduler, timeout=job_timeout,
            fresh=fresh, baseline=baseline, aggregate=AggregateOptions(n_resamples=bootstrap, seed=seed_list[0]),
            progress=not quiet,
        )
        typer.echo(format_tables(result.rows))
        if baseline:
            typer.echo("")
            typer.echo(format_baseline(result.baseline))
        paths = side_paths(out)
        typer.echo(f"\nleaderboard written to {out} (per-step curves: {paths['steps']}"
                   + (f", differences to {baseline}: {paths['baseline']}" if baseline else "") + ")")
        s = result.summary
        typer.echo(f"{s.computed} job(s) computed, {s.skipped} taken from the results store, {s.failed} failed "
                   f"in {s.seconds:.1f} s")
        failed = [r for r in result.rows if r["status"] != "ok" and r["dataset"] != "mean"]
        if failed:
            for r in failed:
                typer.secho(f"failed: {r['predictor']} on {r['dataset']}: {r['error']}", fg=typer.colors.RED, err=True)
            raise typer.Exit(code=1)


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


@app.command()
def sweep(
    param: str = typer.Option(..., "--param", help="dropout, horizon (seconds), pred_len (steps), or any predictor parameter (e.g. mc_samples)."),
    values: Optional[str] = typer.Option(None, help="Comma-separated values (default for dropout: 0.2,0.3,0.4,0.5; horizon: 3.2,4.8,6.4,8.0)."),
    inference_only: bool = typer.Option(False, "--inference-only", help="Dropout sweep of the inference p over one trained model per network."),
    datasets: str = typer.Option("eth,zara1,zara2", help="Comma-separated scenes."),
    predictors: str = typer.Option("lstm,lstm-mc,cnn,cnn-mc,cnn-lstm,cnn-lstm-mc", help="Comma-separated predictor names."),
    protocol: str = typer.Option("within", help="within, loo or random."),
    obs_len: int = typer.Option(8, help="Observed steps."),
    pred_len: int = typer.Option(12, help="Predicted steps (unless swept)."),
    seeds: str = typer.Option("0", help="Comma-separated seeds."),
    data_dir: Optional[Path] = typer.Option(None, help="ETH/UCY data directory."),
    plugin: Optional[List[str]] = PluginOpt,
    out: Path = typer.Option(Path("results/sweep.csv"), help="Sweep CSV (leaderboard columns plus sweep_param, sweep_value)."),
    figures: bool = typer.Option(True, help="Draw the sweep's figures next to the CSV."),
    quick: bool = typer.Option(False, "--quick", help="Small budgets."),
    mc_samples: Optional[int] = typer.Option(None, help="MC-dropout passes N (unless swept)."),
    epochs: Optional[int] = typer.Option(None, help="Maximum training epochs."),
    retrain: bool = typer.Option(False, "--retrain", help="Ignore the model cache."),
    cache_dir: Optional[Path] = typer.Option(None, help="Model cache directory."),
    bootstrap: int = typer.Option(1000, help="Bootstrap resamples per interval; 0 for none."),
    jobs: Optional[int] = typer.Option(None, "--jobs", help="Parallel jobs (default: the number of cores)."),
    backend: str = typer.Option("local", help="local, dask or inline."),
    scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address."),
    job_timeout: Optional[float] = typer.Option(None, help="Seconds a job may run."),
    fresh: bool = typer.Option(False, "--fresh", help="Recompute finished points."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
    verbose: bool = typer.Option(False, "--verbose", help="Log progress messages."),
) -> None:
    """Sweep one parameter over values; write one CSV and its figures (interrupted sweeps resume)."""
    from toolkit.evaluation.aggregate import AggregateOptions
    from toolkit.evaluation.leaderboard import format_sweep_tables
    from toolkit.experiments.compare import CompareConfig, parse_list, parse_seeds
    from toolkit.experiments.figures import all_figures
    from toolkit.experiments.sweep import parse_values, run_sweep

    with _errors_as_one_line():
        _setup(verbose, quiet, plugin)
        seed_list = parse_seeds(seeds)
        vals = parse_values(param, values)
        base = CompareConfig(
            datasets=parse_list(datasets), predictors=parse_list(predictors), protocol=protocol, obs_len=obs_len,
            pred_len=pred_len, seeds=seed_list, data_dir=data_dir, quick=quick,
            overrides=_network_overrides(None, mc_samples, epochs, retrain, cache_dir), plugins=list(plugin or []),
        )
        result = run_sweep(base, param, vals, out=out, inference_only=inference_only, n_jobs=jobs, backend=backend,
                           scheduler=scheduler, timeout=job_timeout, fresh=fresh,
                           aggregate=AggregateOptions(n_resamples=bootstrap, seed=seed_list[0]), progress=not quiet)
        typer.echo(format_sweep_tables(result.rows, param, vals))
        typer.echo(f"\nsweep written to {out}")
        if figures:
            for path in all_figures(out):
                typer.echo(f"figure: {path}")
        s = result.summary
        typer.echo(f"{s.computed} job(s) computed, {s.skipped} taken from the results store, {s.failed} failed "
                   f"in {s.seconds:.1f} s")
        if s.failed:
            raise typer.Exit(code=1)


@app.command()
def plot(
    results: Path = typer.Argument(..., help="A leaderboard or sweep CSV written by compare, sweep or reproduce."),
    kind: str = typer.Option("all", help="all, window, covariance, reliability or sweep."),
    dataset: Optional[str] = typer.Option(None, help="Dataset (default: every one of the results)."),
    predictor: Optional[str] = typer.Option(None, help="Predictor(s), comma-separated (default: all)."),
    window: str = typer.Option("uncertain", help="For --kind window: uncertain, wrong, first, or a test-window index kept for figures."),
    out_dir: Optional[Path] = typer.Option(None, help="Where the PNG files go (default: <results stem>.figures/)."),
) -> None:
    """Draw figures from saved results, without retraining."""
    from toolkit.experiments.compare import parse_list
    from toolkit.experiments.figures import draw_figures

    with _errors_as_one_line():
        _setup(False, True, None)
        paths = draw_figures(results, kind, out_dir, datasets=[dataset] if dataset else None,
                             predictors=parse_list(predictor) or None, window=window)
        for path in paths:
            typer.echo(f"figure: {path}")


@app.command()
def reproduce(
    out_dir: Path = typer.Option(Path("results/reproduce"), help="Where the two leaderboards, figures and reports go."),
    datasets: str = typer.Option("eth,zara1,zara2", help="Comma-separated scenes (the paper's: eth,zara1,zara2)."),
    predictors: str = typer.Option("", help="Default: the paper's six variants and constant velocity."),
    seed: int = typer.Option(0, help="Seed of training, sampling and the random split."),
    data_dir: Optional[Path] = typer.Option(None, help="ETH/UCY data directory."),
    quick: bool = typer.Option(False, "--quick", help="Small budgets (not the paper's recipe)."),
    epochs: Optional[int] = typer.Option(None, help="Maximum training epochs."),
    retrain: bool = typer.Option(False, "--retrain", help="Ignore the model cache."),
    cache_dir: Optional[Path] = typer.Option(None, help="Model cache directory."),
    bootstrap: int = typer.Option(1000, help="Bootstrap resamples per interval; 0 for none."),
    jobs: Optional[int] = typer.Option(None, "--jobs", help="Parallel jobs (default: the number of cores)."),
    fresh: bool = typer.Option(False, "--fresh", help="Recompute finished jobs."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
    verbose: bool = typer.Option(False, "--verbose", help="Log progress messages."),
) -> None:
    """Re-run the paper's Table 1 setting under its random split and under within; print ours beside the paper's."""
    from toolkit.evaluation.aggregate import AggregateOptions
    from toolkit.experiments.compare import parse_list
    from toolkit.experiments.paper import PAPER_CITATION
    from toolkit.experiments.reproduce import format_comparison, run_reproduce

    with _errors_as_one_line():
        _setup(verbose, quiet, None)
        result = run_reproduce(
            out_dir, data_dir=data_dir, datasets=parse_list(datasets), predictors=parse_list(predictors) or None,
            seed=seed, quick=quick, overrides=_network_overrides(None, None, epochs, retrain, cache_dir),
            aggregate=AggregateOptions(n_resamples=bootstrap, seed=seed), n_jobs=jobs, fresh=fresh,
            progress=not quiet,
        )
        typer.echo(f"Paper: {PAPER_CITATION}")
        typer.echo(format_comparison(result.comparison))
        typer.echo("")
        for line in result.findings:
            typer.echo(line if line.startswith("  ") else f"- {line}")
        typer.echo(f"\nreport: {result.report_html} (self-contained), {result.report_md}")
        failed = [r for o in result.outputs.values() for r in o.rows if r["status"] != "ok" and r["dataset"] != "mean"]
        if failed:
            for r in failed:
                typer.secho(f"failed: {r['predictor']} on {r['dataset']} ({r['protocol']}): {r['error']}",
                            fg=typer.colors.RED, err=True)
            raise typer.Exit(code=1)


@app.command("predictors")
def list_predictors(plugin: Optional[List[str]] = PluginOpt) -> None:
    """List every registered predictor, whether it is probabilistic, and what it does."""
    from toolkit.predictors.registry import registered_predictors

    with _errors_as_one_line():
        _setup(False, True, plugin)
        infos = registered_predictors()
        width = max((len(n) for n in infos), default=4)
        for name, info in infos.items():
            kind = "probabilistic" if info.probabilistic else "deterministic"
            typer.echo(f"{name.ljust(width)}  {kind:<13}  {info.description}")


@data_app.command("download")
def data_download(
    data_dir: Optional[Path] = typer.Option(None, help="Where to put the data (else $TRAJ_DATA_DIR, else the user cache)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Download the public ETH/UCY copies and verify their SHA-256 checksums."""
    from toolkit.data.scenes import download_data

    with _errors_as_one_line():
        _setup(False, quiet, None)
        target = download_data(data_dir, progress=not quiet)
        typer.echo(f"ETH/UCY data ready in {target}")


@data_app.command("info")
def data_info(data_dir: Optional[Path] = typer.Option(None, help="Data directory to check.")) -> None:
    """Say where the data is and whether every file matches its checksum."""
    from toolkit.data.scenes import locate_data, verify_data

    with _errors_as_one_line():
        location = locate_data(data_dir)
        status = verify_data(location.path)
        bad = {k: v for k, v in status.items() if v != "ok"}
        typer.echo(f"data directory: {location.detail}")
        typer.echo(f"{len(status) - len(bad)} of {len(status)} files verified")
        for k, v in bad.items():
            typer.secho(f"  {k}: {v}", fg=typer.colors.YELLOW)


@data_app.command("synthetic")
def data_synthetic(
    out_dir: Path = typer.Argument(..., help="Directory to write (ETH/UCY layout and file names)."),
    agents: int = typer.Option(30, help="Walkers per file."),
    steps: int = typer.Option(60, help="Steps per walker."),
    seed: int = typer.Option(0, help="Seed."),
) -> None:
    """Write a seeded synthetic data directory of constant-velocity walkers (offline demos and tests)."""
    from toolkit.data.synthetic import write_synthetic_data

    with _errors_as_one_line():
        typer.echo(f"synthetic data written to {write_synthetic_data(out_dir, n_agents=agents, n_steps=steps, seed=seed)}")


def main() -> None:
    """Entry point of the ``traj`` console script."""
    app()


if __name__ == "__main__":
    main()
