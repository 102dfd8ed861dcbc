"""Command line of the trajectory-forecaster comparison toolkit.

Only option parsing lives here; every computation is a library call. Each
option is declared once below (name and help text) and reused by every
command that takes it; a command gives only its default, except for the
option blocks that several commands take together, which are declared once
with their defaults. Run ``python cli.py --help``.
"""

from __future__ import annotations

import functools
import inspect
import logging
import shutil
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from toolkit._version import __version__
from toolkit.data.protocols import CARD_PROTOCOL, PROTOCOLS
from toolkit.data.scenes import download_data, locate_data, verify_data
from toolkit.data.synthetic import write_synthetic_data
from toolkit.errors import ConfigError, RegistryError, ToolkitError
from toolkit.evaluation.predictions import parse_prediction_options
from toolkit.experiments.compare import (
    CompareConfig,
    failed_rows,
    parse_list,
    parse_seeds,
    run_compare,
    with_recalibrated,
)
from toolkit.experiments.paper import PAPER_CITATION
from toolkit.experiments.predictions import export_config_windows
from toolkit.experiments.reproduce import format_comparison, run_reproduce
from toolkit.experiments.sweep import parse_values, run_sweep
from toolkit.experiments.validation import (
    check_choice,
    check_device,
    check_dropout,
    check_int,
    check_out_dir,
    check_out_file,
    check_seeds,
    check_window,
)
from toolkit.predictors.conformance import check_predictor
from toolkit.predictors.declared import predictor_listing
from toolkit.predictors.recalibration import METHODS
from toolkit.predictors.registry import create_predictor, get_predictor, load_plugin
from toolkit.progress import set_quiet
from toolkit.reporting.figures import FIGURE_KINDS, all_figures, draw_figures, strata_figures
from toolkit.reporting.plots import FigureOptions
from toolkit.reporting.report import write_leaderboard_report
from toolkit.reporting.show import show_results
from toolkit.reporting.view import (
    FORMATS,
    ViewOptions,
    render_baseline,
    render_leaderboard,
)
from toolkit.results.aggregate import AggregateOptions
from toolkit.results.layout import RunDirectory
from toolkit.runs.runner import BACKENDS, RunOptions
from toolkit.scoring.strata import check_by


def _click_error(name: str) -> type:
    """Click's exception class ``name`` (Typer vendors Click; reached through a public Typer class)."""
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == name)


class _OneLineErrors(TyperGroup):
    """Usage errors as one line (``error: ... (see 'cli.py compare -h')``) and exit code 2, never a traceback."""

    def main(self, args: Any = None, prog_name: Any = None, complete_var: Any = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        usage_error, click_exception = _click_error("UsageError"), _click_error("ClickException")
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except usage_error as exc:
            ctx = getattr(exc, "ctx", None)
            if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
                typer.echo(ctx.get_help())
                sys.exit(0)
            where = f" (see '{ctx.command_path} -h')" if ctx is not None else ""
            typer.secho(f"error: {exc.format_message()}{where}", fg=typer.colors.RED, err=True)
            sys.exit(2)
        except click_exception as exc:
            typer.secho(f"error: {exc.format_message()}", fg=typer.colors.RED, err=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.secho("aborted", fg=typer.colors.RED, err=True)
            sys.exit(130)
        sys.exit(code if isinstance(code, int) else 0)


_HELP = {"help_option_names": ["-h", "--help"]}
app = typer.Typer(
    cls=_OneLineErrors,
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings=_HELP,
    help="Compare probabilistic pedestrian trajectory forecasters on ETH/UCY: one evaluator, one leaderboard.",
)
data_app = typer.Typer(no_args_is_help=True, context_settings=_HELP, help="Find, download and verify the ETH/UCY data.")
app.add_typer(data_app, name="data")


def _show_version(value: bool) -> None:
    if value:
        typer.echo(f"traj-toolkit {__version__}")
        raise typer.Exit()


@app.callback()
def _main_options(
    version: Annotated[bool, typer.Option("--version", callback=_show_version, is_eager=True,
                                          help="Show the toolkit's version and exit.")] = False,
) -> None:
    """Compare probabilistic pedestrian trajectory forecasters on ETH/UCY: one evaluator, one leaderboard."""


# ------------------------------------------------------------------ options, each declared once
# What the grid runs on
Datasets = Annotated[str, typer.Option(
    help="Comma-separated datasets: built-in scenes (eth, hotel, univ, zara1, zara2), registered names, or paths of "
         "files, folders and .toml dataset cards (for plot, default: every one of the results).")]
Predictors = Annotated[str, typer.Option(
    help="Comma-separated predictor names (empty: every registered one; for reproduce, the paper's six variants "
         "and constant velocity; for plot, every one of the results).")]
Protocol = Annotated[str, typer.Option(
    help="within (default, leakage-free), loo (leave one scene out; a dataset of one's own: each file once), random "
         "(the paper's leaky split), card (the [split] of a dataset card).")]
Dt = Annotated[float | None, typer.Option(
    "--dt", help="Window step in seconds (default: a dataset card's, else 0.4, the ETH/UCY step); a whole multiple of "
                 "every recording's step.")]
Fps = Annotated[float | None, typer.Option(
    "--fps", help="Frame rate of the frame numbers in datasets of one's own (frames to seconds).")]
ObsLen = Annotated[int, typer.Option(help="Observed steps (0.4 s each).")]
PredLen = Annotated[int, typer.Option(help="Predicted steps (0.4 s each), unless a sweep sets them.")]
Stride = Annotated[int, typer.Option(help="Steps between window starts.")]
Seed = Annotated[int, typer.Option(
    help="Seed of training, sampling and the random split (see also --seeds); for data synthetic, of the walkers.")]
Seeds = Annotated[str | None, typer.Option(help="Comma-separated seeds: every stochastic job repeats per seed.")]
DataDir = Annotated[Path | None, typer.Option(
    help="ETH/UCY data directory (else $TRAJ_DATA_DIR, else the user cache).")]
Plugin = Annotated[list[str] | None, typer.Option(
    "--plugin", help="A module name or .py file registering predictors (repeatable).")]
# The predictors' budgets and the model cache
Quick = Annotated[bool, typer.Option("--quick", help="Small budgets for a fast look (not the paper's recipe).")]
Dropout = Annotated[float | None, typer.Option(help="Dropout p of the networks (default 0.2).")]
McSamples = Annotated[int | None, typer.Option(help="MC-dropout passes N (default 30), unless swept.")]
Epochs = Annotated[int | None, typer.Option(help="Maximum training epochs of the networks.")]
Retrain = Annotated[bool, typer.Option("--retrain", help="Train networks even when the model cache has them.")]
CacheDir = Annotated[Path | None, typer.Option(
    help="Model cache directory (else $TRAJ_CACHE_DIR, else the user cache).")]
Device = Annotated[str | None, typer.Option(
    help="Where the networks train and predict: cpu (default), cuda, or auto (cuda when torch sees a GPU, else "
         "cpu); not part of job or model-cache keys.")]
BatchSize = Annotated[int | None, typer.Option(
    help="Training mini-batch size of the networks (default 32, the paper's); larger trains faster, to other "
         "weights (see the README's recipes).")]
CompileNetworks = Annotated[bool, typer.Option(
    "--compile", help="Train the networks through torch.compile (compiling first takes seconds to minutes).")]
Recalibrate = Annotated[str, typer.Option(
    help="none, scale or conformal: also score every probabilistic predictor recalibrated on validation windows "
         "(as '<name>+scale' / '<name>+conformal').")]
# What is written
Out = Annotated[Path, typer.Option(
    help="Leaderboard CSV, written atomically (a sweep's adds sweep_param and sweep_value); its side files and "
         "results store go next to it.")]
OutDir = Annotated[Path | None, typer.Option(
    help="Where the files go (plot: the PNG files, default <results stem>.figures/; reproduce: the two "
         "leaderboards, figures and reports).")]
Baseline = Annotated[str | None, typer.Option(
    help="Add paired differences of every predictor to this one, with bootstrap intervals.")]
By = Annotated[str | None, typer.Option(
    "--by", help="category and/or difficulty (comma-separated): add rows per stratum of the test windows "
                 "(Trajnet++ categories, Kalman-error tiers; column 'stratum') and their figure.")]
Bootstrap = Annotated[int, typer.Option(help="Bootstrap resamples (of pedestrians) per interval; 0 for none.")]
Figures = Annotated[bool, typer.Option(help="Draw the sweep's figures next to the CSV.")]
# How the jobs run
Jobs = Annotated[int | None, typer.Option("--jobs", help="Parallel jobs (default: the number of cores).")]
Backend = Annotated[str, typer.Option(
    help="local (processes on this machine), dask (an existing cluster) or inline.")]
Scheduler = Annotated[str | None, typer.Option(help="Dask scheduler address, e.g. tcp://127.0.0.1:8786.")]
JobTimeout = Annotated[float | None, typer.Option(
    help="Seconds a job may run before it is killed and marked failed.")]
Fresh = Annotated[bool, typer.Option("--fresh", help="Ignore finished jobs in the results store and recompute them.")]
Quiet = Annotated[bool, typer.Option("--quiet", help="No progress display.")]
Verbose = Annotated[bool, typer.Option("--verbose", help="Log progress messages (and a line per finished job).")]
# Sweeps
Param = Annotated[str, typer.Option(
    "--param", help="dropout, horizon (seconds), pred_len (steps), or any predictor parameter (e.g. mc_samples).")]
Values = Annotated[str | None, typer.Option(
    help="Comma-separated values (default for dropout: 0.2,0.3,0.4,0.5; horizon: 3.2,4.8,6.4,8.0).")]
InferenceOnly = Annotated[bool, typer.Option(
    "--inference-only", help="Dropout sweep of the inference p over one trained model per network.")]
# Figures
Results = Annotated[Path, typer.Argument(help="A leaderboard or sweep CSV written by compare, sweep or reproduce.")]
Kind = Annotated[str, typer.Option(help="all, window, covariance, reliability, rank, steps, sweep or strata.")]
FigureFormat = Annotated[str, typer.Option(
    help="Figure files, comma-separated: png, pdf, svg (the first is the one a report embeds).")]
Dpi = Annotated[int, typer.Option(help="Resolution of PNG figures (dots per inch).")]
# How results are shown
Format = Annotated[str, typer.Option("--format", help="table (default), markdown, latex, csv or json.")]
Metrics = Annotated[str | None, typer.Option(
    help="Metric columns to show, comma-separated, or 'all' (default: the protocol's headline metrics).")]
Intervals = Annotated[bool, typer.Option("--intervals", help="Show the 95 % bootstrap interval of every value.")]
Sort = Annotated[str | None, typer.Option(help="Metric to sort the rows by, best first (default: ade).")]
Html = Annotated[Path | None, typer.Option(
    help="Also write a self-contained HTML report of the leaderboard (sortable tables, figures) to this file.")]
ReportOut = Annotated[Path | None, typer.Option(
    "--out", help="The HTML report (default: <results stem>.html); its figures go to <report stem>.figures/.")]
ReportFigures = Annotated[bool, typer.Option(help="Draw and embed figures (needs the results' run directory).")]
# Conformance
PredictorName = Annotated[str, typer.Argument(help="The registered name of the predictor to check.")]
Window = Annotated[str, typer.Option(
    help="For --kind window: uncertain, wrong, first, or a test-window index kept for figures.")]
# Users' own model outputs
PredictionsOption = Annotated[list[str] | None, typer.Option(
    "--predictions", help="NAME=FILE: score a prediction file for the exported test windows beside the predictors "
                          "(repeatable).")]
PredictionsFile = Annotated[Path, typer.Argument(help="A prediction file (.npz, else ndjson) for exported windows.")]
Name = Annotated[str, typer.Option("--name", help="The name of the prediction file's row in the leaderboard.")]
WindowsOut = Annotated[Path, typer.Option("--out", help="The window file; its fingerprint goes to <out stem>.json.")]
WithTrain = Annotated[bool, typer.Option(
    "--with-train", help="Also write the training and validation windows, with their futures.")]
WindowFormat = Annotated[str, typer.Option("--format", help="npz or ndjson (Trajnet++ style).")]
# Synthetic data
SyntheticDir = Annotated[Path, typer.Argument(help="Directory to write (ETH/UCY layout and file names).")]
Agents = Annotated[int, typer.Option(help="Walkers per file.")]
Steps = Annotated[int, typer.Option(help="Steps per walker.")]


class _OptionBlock:
    """Options that several commands take together, in one order and with one default each, declared once.

    A command's parameter annotated with a block stands for the block's options, in its place on the command
    line and in ``--help``; the command receives their values as one namespace under the parameter's name
    (``@_with_option_blocks`` does the expansion; the parameter's ``= None`` only keeps Python's order of
    defaults, the block's options carry their own).
    """

    def __init__(self, **options: tuple[Any, Any]) -> None:
        self.parameters = tuple(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation,
                                                  default=default)
                                for name, (annotation, default) in options.items())


def _with_option_blocks(command: Any) -> Any:
    """``command`` with each option-block parameter expanded into the block's options (as Typer reads them)."""
    signature = inspect.signature(command, eval_str=True)
    blocks = {name: p.annotation for name, p in signature.parameters.items() if isinstance(p.annotation, _OptionBlock)}
    parameters = [q for name, p in signature.parameters.items()
                  for q in (blocks[name].parameters if name in blocks else [p.replace(kind=p.KEYWORD_ONLY)])]

    @functools.wraps(command)
    def expanded(**values: Any) -> Any:
        for name, block in blocks.items():
            values[name] = SimpleNamespace(**{p.name: values.pop(p.name) for p in block.parameters})
        return command(**values)

    expanded.__signature__ = signature.replace(parameters=parameters)
    expanded.__annotations__ = {p.name: p.annotation for p in parameters} | {"return": signature.return_annotation}
    return expanded


# Option blocks (the command receives e.g. ``split.obs_len``)
SplitOptions = _OptionBlock(protocol=(Protocol, "within"), obs_len=(ObsLen, 8), pred_len=(PredLen, 12))
SourceOptions = _OptionBlock(data_dir=(DataDir, None), dt=(Dt, None), fps=(Fps, None))
TrainingOptions = _OptionBlock(epochs=(Epochs, None), retrain=(Retrain, False), cache_dir=(CacheDir, None),
                               device=(Device, None), batch_size=(BatchSize, None),
                               compile_networks=(CompileNetworks, False))
JobOptions = _OptionBlock(jobs=(Jobs, None), backend=(Backend, "local"), scheduler=(Scheduler, None),
                          job_timeout=(JobTimeout, None), fresh=(Fresh, False))
TableOptions = _OptionBlock(fmt=(Format, "table"), metrics=(Metrics, None), intervals=(Intervals, False),
                            sort=(Sort, None))
FigureFileOptions = _OptionBlock(figure_format=(FigureFormat, "png,pdf"), dpi=(Dpi, 200))


@contextmanager
def _errors_as_one_line() -> Iterator[None]:
    """The toolkit's own errors as one red line: exit code 2 for a usage mistake, 1 for anything else."""
    try:
        yield
    except (ConfigError, RegistryError) as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=2) from None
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


def _protocol(name: str) -> str:
    return check_choice("--protocol", name, (*PROTOCOLS, CARD_PROTOCOL))


def _network_overrides(training: SimpleNamespace, dropout: float | None = None, mc_samples: int | None = None
                       ) -> dict:
    """The networks' settings a ``TrainingOptions`` block (and --dropout, --mc-samples) override."""
    check_dropout(dropout)
    check_int("--mc-samples", mc_samples, 2, why="a covariance needs two passes")
    check_int("--epochs", training.epochs, 1)
    check_int("--batch-size", training.batch_size, 1)
    return {
        k: v
        for k, v in {
            "dropout": dropout,
            "mc_samples": mc_samples,
            "epochs": training.epochs,
            "batch_size": training.batch_size,
            "retrain": training.retrain or None,
            "cache_dir": str(training.cache_dir.resolve()) if training.cache_dir else None,
            "device": check_device(training.device),
            "compile": training.compile_networks or None,
        }.items()
        if v is not None
    }


def _seeds(seeds: str | None, seed: int) -> list[int]:
    return check_seeds(parse_seeds(seeds) if seeds else [seed])


def _aggregate(bootstrap: int, seed: int) -> AggregateOptions:
    check_int("--bootstrap", bootstrap, 0)
    return AggregateOptions(n_resamples=bootstrap, seed=seed)


def _run_options(quiet: bool, verbose: bool, jobs: int | None = None, backend: str = "local",
                 scheduler: str | None = None, job_timeout: float | None = None, fresh: bool = False) -> RunOptions:
    """How the jobs run; the progress display is live on a terminal, a line per job under --verbose (beside the log)."""
    run = RunOptions(n_jobs=jobs, backend=check_choice("--backend", backend, BACKENDS), scheduler=scheduler,
                     timeout=job_timeout, fresh=fresh, progress=not quiet, display="lines" if verbose else "auto")
    run.check()
    return run


def _view(fmt: str = "table", metrics: str | None = None, intervals: bool = False, sort: str | None = None
          ) -> ViewOptions:
    """How tables are printed: within 100 columns (fewer on a narrower terminal), in colour on a terminal."""
    tty = sys.stdout.isatty()
    width = min(100, shutil.get_terminal_size((100, 24)).columns) if tty else 100
    return ViewOptions(fmt=check_choice("--format", fmt, FORMATS), metrics=parse_list(metrics) or None,
                       intervals=intervals, width=max(width, 40), color=tty, sort=sort)


def _figure_options(figure_files: SimpleNamespace) -> FigureOptions:
    return FigureOptions.parse(figure_files.figure_format, figure_files.dpi)


def _report_failures(rows: list[dict], *, with_protocol: bool = False) -> None:
    """One red line per failed row, then exit non-zero (the results are already written)."""
    failed = failed_rows(rows)
    for r in failed:
        where = f"{r['dataset']} ({r['protocol']})" if with_protocol else r["dataset"]
        typer.secho(f"failed: {r['predictor']} on {where}: {r['error']}", fg=typer.colors.RED, err=True)
    if failed:
        raise typer.Exit(code=1)


@app.command()
@_with_option_blocks
def compare(
    datasets: Datasets = "eth,zara1,zara2",
    predictors: Predictors = "",
    split: SplitOptions = None,
    stride: Stride = 1,
    seed: Seed = 0,
    seeds: Seeds = None,
    source: SourceOptions = None,
    plugin: Plugin = None,
    out: Out = Path("results/leaderboard.csv"),
    quick: Quick = False,
    dropout: Dropout = None,
    mc_samples: McSamples = None,
    training: TrainingOptions = None,
    recalibrate: Recalibrate = "none",
    baseline: Baseline = None,
    by: By = None,
    bootstrap: Bootstrap = 1000,
    jobs: JobOptions = None,
    table: TableOptions = None,
    html: Html = None,
    figure_files: FigureFileOptions = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
    predictions: PredictionsOption = None,
) -> None:
    """Evaluate predictors on datasets under one protocol; print tables and write the leaderboard CSV."""
    with _errors_as_one_line():
        # every option is checked before the plug-ins load, the data is read or any job starts
        check_window(split.obs_len, split.pred_len, stride)
        seed_list = _seeds(seeds, seed)
        overrides = _network_overrides(training, dropout, mc_samples)
        aggregate = _aggregate(bootstrap, seed_list[0])
        run = _run_options(quiet, verbose, **vars(jobs))
        view = _view(**vars(table))
        out = check_out_file(out)
        strata = check_by(by)
        figure_options = _figure_options(figure_files) if html or strata else None
        html = check_out_file(html, "--html", (".html", ".htm")) if html else None
        protocol = _protocol(split.protocol)
        method = check_choice("--recalibrate", recalibrate, METHODS)
        _setup(verbose, quiet, plugin)
        config = CompareConfig(
            datasets=parse_list(datasets),
            predictors=with_recalibrated(parse_list(predictors), method),
            protocol=protocol,
            obs_len=split.obs_len,
            pred_len=split.pred_len,
            stride=stride,
            seeds=seed_list,
            data_dir=source.data_dir,
            quick=quick,
            overrides=overrides,
            plugins=list(plugin or []),
            predictions=parse_prediction_options(predictions),
            dt=source.dt,
            fps=source.fps,
        )
        result = run_compare(config, out=out, baseline=baseline, aggregate=aggregate, run=run, by=strata)
        typer.echo(render_leaderboard(result.rows, view))
        if baseline and view.fmt == "table":
            typer.echo("")
            typer.echo(render_baseline(result.baseline, width=view.width, color=view.color))
        paths = result.paths
        notes = [f"per-step curves: {paths.steps}"] + ([f"differences to {baseline}: {paths.baseline}"]
                                                       if baseline else [])
        typer.echo(f"\nleaderboard written to {out} ({', '.join(notes)})", err=view.fmt != "table")
        for path in strata_figures(out, options=figure_options) if strata else []:
            typer.echo(f"figure: {path}", err=view.fmt != "table")
        if html:
            typer.echo(f"report: {write_leaderboard_report(out, html, options=figure_options)}",
                       err=view.fmt != "table")
        typer.echo(result.summary.describe(), err=view.fmt != "table")
        _report_failures(result.rows)


@app.command("export-windows")
@_with_option_blocks
def export_windows(
    out: WindowsOut,
    datasets: Datasets = "eth,zara1,zara2",
    split: SplitOptions = None,
    stride: Stride = 1,
    seed: Seed = 0,
    source: SourceOptions = None,
    with_train: WithTrain = False,
    fmt: WindowFormat = "npz",
) -> None:
    """Write the test windows of a split (observed steps only) and their fingerprint, for forecasters run elsewhere."""
    with _errors_as_one_line():
        check_window(split.obs_len, split.pred_len, stride)
        protocol = _protocol(split.protocol)
        _setup(False, True, None)
        config = CompareConfig(datasets=parse_list(datasets), protocol=protocol, obs_len=split.obs_len,
                               pred_len=split.pred_len, stride=stride, seeds=[seed], data_dir=source.data_dir,
                               dt=source.dt, fps=source.fps)
        path, sidecar, fingerprint = export_config_windows(config, out, fmt=fmt, with_train=with_train)
        typer.echo(f"{fingerprint.n_windows} test windows written to {path} (fingerprint {fingerprint.digest}, "
                   f"sidecar {sidecar})")


@app.command()
@_with_option_blocks
def score(
    predictions_file: PredictionsFile,
    name: Name,
    datasets: Datasets = "eth,zara1,zara2",
    split: SplitOptions = None,
    stride: Stride = 1,
    seed: Seed = 0,
    source: SourceOptions = None,
    out: Out = Path("results/leaderboard.csv"),
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    backend: Backend = "local",
    fresh: Fresh = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Score a prediction file for exported test windows with the shared evaluator; write its leaderboard."""
    with _errors_as_one_line():
        check_window(split.obs_len, split.pred_len, stride)
        check_seeds([seed])
        aggregate = _aggregate(bootstrap, seed)
        run = _run_options(quiet, verbose, jobs=jobs, backend=backend, fresh=fresh)
        out = check_out_file(out)
        protocol = _protocol(split.protocol)
        _setup(verbose, quiet, None)
        config = CompareConfig(
            datasets=parse_list(datasets), protocol=protocol, obs_len=split.obs_len, pred_len=split.pred_len,
            stride=stride, seeds=[seed], data_dir=source.data_dir,
            predictions=parse_prediction_options([f"{name}={predictions_file}"]), dt=source.dt, fps=source.fps,
        )
        result = run_compare(config, out=out, aggregate=aggregate, run=run)
        typer.echo(render_leaderboard(result.rows, _view()))
        typer.echo(f"\nleaderboard written to {out}")
        typer.echo(result.summary.describe())
        _report_failures(result.rows)


@app.command()
@_with_option_blocks
def sweep(
    param: Param,
    values: Values = None,
    inference_only: InferenceOnly = False,
    datasets: Datasets = "eth,zara1,zara2",
    predictors: Predictors = "lstm,lstm-mc,cnn,cnn-mc,cnn-lstm,cnn-lstm-mc",
    split: SplitOptions = None,
    seeds: Seeds = "0",
    source: SourceOptions = None,
    plugin: Plugin = None,
    out: Out = Path("results/sweep.csv"),
    figures: Figures = True,
    figure_files: FigureFileOptions = None,
    quick: Quick = False,
    mc_samples: McSamples = None,
    training: TrainingOptions = None,
    bootstrap: Bootstrap = 1000,
    jobs: JobOptions = None,
    table: TableOptions = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Sweep one parameter over values; write one CSV and its figures (interrupted sweeps resume)."""
    with _errors_as_one_line():
        check_window(split.obs_len, split.pred_len)
        seed_list = _seeds(seeds, 0)
        vals = parse_values(param, values)
        overrides = _network_overrides(training, mc_samples=mc_samples)
        aggregate = _aggregate(bootstrap, seed_list[0])
        run = _run_options(quiet, verbose, **vars(jobs))
        view = _view(**vars(table))
        out = check_out_file(out)
        figure_options = _figure_options(figure_files)
        protocol = _protocol(split.protocol)
        _setup(verbose, quiet, plugin)
        base = CompareConfig(
            datasets=parse_list(datasets), predictors=parse_list(predictors), protocol=protocol,
            obs_len=split.obs_len, pred_len=split.pred_len, seeds=seed_list, data_dir=source.data_dir, quick=quick,
            overrides=overrides, plugins=list(plugin or []), dt=source.dt, fps=source.fps,
        )
        result = run_sweep(base, param, vals, out=out, inference_only=inference_only, aggregate=aggregate, run=run)
        typer.echo(render_leaderboard(result.rows, view))
        typer.echo(f"\nsweep written to {out}", err=view.fmt != "table")
        if figures:
            for path in all_figures(out, options=figure_options):
                typer.echo(f"figure: {path}", err=view.fmt != "table")
        typer.echo(result.summary.describe(), err=view.fmt != "table")
        if result.summary.failed:
            raise typer.Exit(code=1)


@app.command()
@_with_option_blocks
def plot(
    results: Results,
    kind: Kind = "all",
    datasets: Datasets = "",
    predictors: Predictors = "",
    window: Window = "uncertain",
    out_dir: OutDir = None,
    figure_files: FigureFileOptions = None,
) -> None:
    """Draw figures from saved results, without retraining."""
    with _errors_as_one_line():
        kind = check_choice("--kind", kind, FIGURE_KINDS)
        options = _figure_options(figure_files)
        if out_dir is not None:
            check_out_dir(out_dir)
        _setup(False, True, None)
        paths = draw_figures(results, kind, out_dir, datasets=parse_list(datasets) or None,
                             predictors=parse_list(predictors) or None, window=window, options=options)
        for path in paths:
            typer.echo(f"figure: {path}")


@app.command()
@_with_option_blocks
def show(results: Results, table: TableOptions = None) -> None:
    """Print a saved leaderboard (or sweep) again, as compare printed it, without recomputing anything."""
    with _errors_as_one_line():
        typer.echo(show_results(results, _view(**vars(table))))


@app.command()
@_with_option_blocks
def report(
    results: Results,
    out: ReportOut = None,
    metrics: Metrics = None,
    figures: ReportFigures = True,
    figure_files: FigureFileOptions = None,
) -> None:
    """Write a self-contained HTML leaderboard of saved results: sortable tables with intervals, legend, figures."""
    with _errors_as_one_line():
        options = _figure_options(figure_files)
        target = check_out_file(out if out is not None else RunDirectory(results).report, "--out", (".html", ".htm"))
        _setup(False, True, None)
        written = write_leaderboard_report(results, target, metrics=parse_list(metrics) or None, figures=figures,
                                           options=options)
        typer.echo(f"report: {written}")


@app.command()
@_with_option_blocks
def reproduce(
    out_dir: OutDir = Path("results/reproduce"),
    datasets: Datasets = "eth,zara1,zara2",
    predictors: Predictors = "",
    seed: Seed = 0,
    data_dir: DataDir = None,
    quick: Quick = False,
    training: TrainingOptions = None,
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    fresh: Fresh = False,
    figure_files: FigureFileOptions = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Re-run the paper's Table 1 setting under its random split and under within; print ours beside the paper's."""
    with _errors_as_one_line():
        check_seeds([seed])
        overrides = _network_overrides(training)
        aggregate = _aggregate(bootstrap, seed)
        run = _run_options(quiet, verbose, jobs=jobs, fresh=fresh)
        figure_options = _figure_options(figure_files)
        check_out_dir(out_dir)
        _setup(verbose, quiet, None)
        result = run_reproduce(
            out_dir, data_dir=data_dir, datasets=parse_list(datasets), predictors=parse_list(predictors) or None,
            seed=seed, quick=quick, overrides=overrides, aggregate=aggregate, run=run, figure_options=figure_options,
        )
        view = _view()
        typer.echo(f"Paper: {PAPER_CITATION}")
        typer.echo(format_comparison(result.comparison, width=view.width, color=view.color))
        typer.echo("")
        for line in result.findings:
            typer.echo(line if line.startswith("  ") else f"- {line}")
        typer.echo(f"\nreport: {result.report_html} (self-contained), {result.report_md}")
        _report_failures([r for o in result.outputs.values() for r in o.rows], with_protocol=True)


@app.command("predictors")
def list_predictors(plugin: Plugin = None) -> None:
    """List every registered predictor, whether it is probabilistic, and what it does (nothing heavy is imported)."""
    with _errors_as_one_line():
        _setup(False, True, plugin)
        listing = predictor_listing()
        width = max((len(n) for n in listing), default=4)
        for name, p in listing.items():
            kind = {True: "probabilistic", False: "deterministic", None: "?"}[p.probabilistic]
            needs = f"needs {p.needs} -- " if p.needs else ""
            typer.echo(f"{name.ljust(width)}  {kind:<13}  {needs}{p.description}")


@app.command()
def check(
    name: PredictorName,
    plugin: Plugin = None,
) -> None:
    """Run the conformance suite on one predictor (e.g. of a --plugin file): one line per check, exit 1 on failure."""
    with _errors_as_one_line():
        _setup(False, True, plugin)
        get_predictor(name)  # an unknown name is one line, with the closest known one
        report = check_predictor(lambda: create_predictor(name, tiny=True))
        typer.echo(report.format())
        if not report.passed:
            raise typer.Exit(code=1)


@data_app.command("download")
def data_download(data_dir: DataDir = None, quiet: Quiet = False) -> None:
    """Download the public ETH/UCY copies and verify their SHA-256 checksums."""
    with _errors_as_one_line():
        _setup(False, quiet, None)
        target = download_data(data_dir, progress=not quiet)
        typer.echo(f"ETH/UCY data ready in {target}")


@data_app.command("info")
def data_info(data_dir: DataDir = None) -> None:
    """Say where the data is and whether every file matches its checksum; exit 1 when one does not."""
    with _errors_as_one_line():
        location = locate_data(data_dir)
        status = verify_data(location.path)
        bad = {k: v for k, v in status.items() if v != "ok"}
        typer.echo(f"data directory: {location.detail}")
        typer.echo(f"{len(status) - len(bad)} of {len(status)} files verified")
        for k, v in bad.items():
            typer.secho(f"  {k}: {v}", fg=typer.colors.YELLOW)
        if bad:
            typer.secho(f"error: {len(bad)} file(s) differ from the public copies; fetch them again with "
                        f"'cli.py data download --data-dir {location.path}'", fg=typer.colors.RED, err=True)
            raise typer.Exit(code=1)


@data_app.command("synthetic")
def data_synthetic(out_dir: SyntheticDir, agents: Agents = 30, steps: Steps = 60, seed: Seed = 0) -> None:
    """Write a seeded synthetic data directory of constant-velocity walkers (offline demos and tests)."""
    with _errors_as_one_line():
        check_int("--agents", agents, 1)
        check_int("--steps", steps, 2)
        written = write_synthetic_data(out_dir, n_agents=agents, n_steps=steps, seed=seed)
        typer.echo(f"synthetic data written to {written}")


def main() -> None:
    """Entry point of the ``traj`` console script."""
    app()


if __name__ == "__main__":
    main()
