"""Command line of the trajectory-forecaster comparison toolkit.

Only option parsing lives here; every computation is a library call. Each
option is declared once below as an ``Annotated`` type (its name, help text,
choices and checks); every command lists its own parameters with their
defaults, and hands each block of them to the function of
:mod:`toolkit.experiments.options` that turns it into a typed configuration.
The commands import what they use when they run, so that ``--version``,
``-h`` and ``predictors`` answer without importing torch, scipy or the
metrics; ``predictors`` (with ``--plugin`` options only) is answered before
Typer builds the command line (:func:`_answer_at_once`), by the command's own
function. Run ``python cli.py --help``.
"""

from __future__ import annotations

import dataclasses
import errno
import logging
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer
from typer.core import TyperCommand, TyperGroup

from toolkit._version import __version__
from toolkit.choices import (
    BACKENDS,
    CARD_PROTOCOL,
    DEFAULT_PREDICTOR_SET,
    DEVICES,
    EVERY_PREDICTOR,
    EXPORT_FORMATS,
    FIGURE_KINDS,
    FORMATS,
    METHODS,
    PREDICTOR_SETS,
    PROTOCOLS,
    WINDOW_RULES,
)
from toolkit.errors import ConfigError, RegistryError, ToolkitError
from toolkit.names import TerminalSafeFormatter, terminal_lines, terminal_text

if TYPE_CHECKING:  # the view is imported by the commands that show one
    from toolkit.reporting.view import ViewOptions


def _click_error(name: str) -> type:
    """Click's exception class ``name`` (Typer vendors Click; reached through a public Typer class)."""
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == name)


class _FlagsShowNoValue:
    """Help shows no value placeholder (``<bool>``) beside a flag: a flag takes none."""

    def get_params(self, ctx: Any) -> list[Any]:
        params = super().get_params(ctx)  # type: ignore[misc]
        for param in params:
            if getattr(param, "is_flag", False) and param.metavar is None:
                param.metavar = ""
        return params


class _Command(_FlagsShowNoValue, TyperCommand):
    """A command of this command line."""


class _Group(_FlagsShowNoValue, TyperGroup):
    """A group of commands of this command line (``data``)."""


def _unknown_choice(exc: Exception) -> str | None:
    """The message of a value outside an option's choices, as :func:`~toolkit.experiments.validation.check_choice`
    words it (the closest choice, then every one); ``None`` for any other usage error."""
    param = getattr(exc, "param", None)
    descriptor = getattr(param, "type_descriptor", None)
    details = getattr(exc.__cause__, "errors", None)  # the value as typed, from Typer's validation error
    if descriptor is None or not descriptor.is_choice or not callable(details) or not param.opts:
        return None
    from toolkit.experiments.validation import check_choice

    try:
        check_choice(param.opts[0], str(details()[0].get("input")), [str(c) for c in descriptor.choices])
    except ConfigError as error:
        return str(error)
    return None


class _OneLineErrors(_Group):
    """Every error as one red line, never a traceback: exit code 2 for a usage mistake (a bad option, the
    toolkit's :class:`~toolkit.errors.ConfigError` and :class:`~toolkit.errors.RegistryError`), 1 for the
    toolkit's other errors, 130 on Ctrl-C."""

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
            typer.secho(f"error: {terminal_text(_unknown_choice(exc) or exc.format_message())}{where}",
                        fg=typer.colors.RED, err=True)
            sys.exit(2)
        except click_exception as exc:
            typer.secho(f"error: {terminal_text(exc.format_message())}", fg=typer.colors.RED, err=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.secho("aborted", fg=typer.colors.RED, err=True)
            sys.exit(130)
        sys.exit(code if isinstance(code, int) else 0)

    def invoke(self, ctx: Any) -> Any:
        """Run the command; the toolkit's own errors (raised while checking options or working) become one line."""
        with _toolkit_errors_as_one_line():
            return super().invoke(ctx)


@contextmanager
def _toolkit_errors_as_one_line() -> Iterator[None]:
    """The toolkit's own errors as one red line and :class:`typer.Exit`: code 2 for a
    :class:`~toolkit.errors.ConfigError` or :class:`~toolkit.errors.RegistryError`, 1 for its other errors, 130
    on Ctrl-C (for the commands run by Typer and for :func:`_answer_at_once`)."""
    try:
        yield
    except (ConfigError, RegistryError) as exc:
        typer.secho(f"error: {terminal_text(exc)}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=2) from None
    except ToolkitError as exc:
        typer.secho(f"error: {terminal_text(exc)}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt:
        typer.secho("interrupted: rows already written are kept", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=130) from None


class _App(typer.Typer):
    """A Typer application whose commands are :class:`_Command` (their flags show no value placeholder)."""

    def command(self, *args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault("cls", _Command)
        return super().command(*args, **kwargs)


_HELP = {"help_option_names": ["-h", "--help"]}
app = _App(
    cls=_OneLineErrors,
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings=_HELP,
    help="Compare probabilistic pedestrian trajectory forecasters on ETH/UCY: one evaluator, one leaderboard.",
)
data_app = _App(cls=_Group, no_args_is_help=True, context_settings=_HELP, rich_markup_mode=None,
                help="Find, download and verify the ETH/UCY data.")
app.add_typer(data_app, name="data")


def _show_version(value: bool) -> None:
    if value:
        typer.echo(f"traj-toolkit {__version__}")
        raise typer.Exit()


def _finite(ctx: typer.Context, param: typer.CallbackParam, value: float | None) -> float | None:
    """A number option refuses NaN and infinities while the command line is parsed, before any work."""
    from toolkit.experiments.validation import check_finite

    return check_finite(param.opts[0], value)


@app.callback()
def _main_options(
    version: Annotated[bool, typer.Option("--version", callback=_show_version, is_eager=True,
                                          help="Show the toolkit's version and exit.")] = False,
) -> None:
    """Compare probabilistic pedestrian trajectory forecasters on ETH/UCY: one evaluator, one leaderboard."""


# ------------------------------------------------------------------ options, each declared once
# The choices of the options that take one of a fixed set (listed by -h), from the library's constants
ProtocolName = Literal[(*PROTOCOLS, CARD_PROTOCOL)]
WindowRuleName = Literal[WINDOW_RULES]
BackendName = Literal[BACKENDS]
FormatName = Literal[FORMATS]
MethodName = Literal[METHODS]
DeviceName = Literal[DEVICES]
FigureKind = Literal[FIGURE_KINDS]
WindowFormatName = Literal[EXPORT_FORMATS]

_SCENES = "built-in scenes (eth, hotel, univ, zara1, zara2), registered names, or paths of files, folders and .toml " \
          "dataset cards"
_STEP = "each --dt seconds, 0.4 s on ETH/UCY"

# What the grid runs on
Datasets = Annotated[str, typer.Option(help=f"Comma-separated datasets: {_SCENES}.")]
PlotDatasets = Annotated[str, typer.Option(
    "--datasets", help="Comma-separated datasets of the results to draw (default: every one).")]
_SETS = f"sets {', '.join([*PREDICTOR_SETS, EVERY_PREDICTOR])} (listed by 'predictors')"
Predictors = Annotated[str, typer.Option(help=f"Comma-separated predictor names and {_SETS}; default: "
                                              f"{DEFAULT_PREDICTOR_SET}, {EVERY_PREDICTOR}: every registered one.")]
SweepPredictors = Annotated[str, typer.Option("--predictors", help=f"Comma-separated predictor names and {_SETS}.")]
ReproducePredictors = Annotated[str, typer.Option(
    "--predictors", help=f"Comma-separated predictor names and {_SETS} (empty: the paper's six variants and "
                         "constant velocity).")]
PlotPredictors = Annotated[str, typer.Option(
    "--predictors", help=f"Comma-separated predictors (or {_SETS}) of the results to draw (default: every one).")]
Protocol = Annotated[ProtocolName, typer.Option(
    case_sensitive=False,
    help="within (leakage-free), loo (leave one scene out; a dataset of one's own: each file once), random (the "
         "paper's leaky split), card (the [split] of a dataset card).")]
WindowRule = Annotated[WindowRuleName, typer.Option(
    "--windows", case_sensitive=False,
    help="How loo cuts the built-in scenes into windows: sgan (Social-GAN's loader, with its crowd rule), "
         "trajectron (every pedestrian and step with the full window, Trajectron++), cvm (as trajectron, test "
         "futures cut short by a track's end kept down to 2 steps and scored over the steps they have).")]
ObsLen = Annotated[int, typer.Option(help=f"Observed steps ({_STEP}).")]
PredLen = Annotated[int, typer.Option(help=f"Predicted steps ({_STEP}).")]
SweepPredLen = Annotated[int, typer.Option(
    "--pred-len", help=f"Predicted steps ({_STEP}), unless --param horizon or pred_len sets them.")]
Stride = Annotated[int, typer.Option(help="Steps between window starts.")]
Seed = Annotated[int, typer.Option(help="Seed of training, sampling and the random split (see also --seeds).")]
RunSeed = Annotated[int, typer.Option("--seed", help="Seed of training, sampling and the random split.")]
SplitSeed = Annotated[int, typer.Option("--seed", help="Seed of the random split.")]
ScoreSeed = Annotated[int, typer.Option("--seed", help="Seed of the random split and of the bootstrap.")]
WalkerSeed = Annotated[int, typer.Option("--seed", help="Seed of the walkers.")]
Seeds = Annotated[str | None, typer.Option(help="Comma-separated seeds: every stochastic job repeats per seed.")]
DataDir = Annotated[Path | None, typer.Option(
    help="ETH/UCY data directory (else $TRAJ_DATA_DIR, else the user cache).")]
Dt = Annotated[float | None, typer.Option(
    "--dt", callback=_finite,
    help="Window step in seconds (default: a dataset card's, else 0.4, the ETH/UCY step); a whole multiple of "
         "every recording's step.")]
Fps = Annotated[float | None, typer.Option(
    "--fps", callback=_finite, help="Frame rate of the frame numbers in datasets of one's own (frames to seconds).")]
Columns = Annotated[str | None, typer.Option(
    "--columns", help="The CSV header names of one's own files, e.g. frame=f,agent=id,x=x,y=y (also t=SECONDS); "
                      "without it, common spellings are found (frame_id, ped_id, track_id, pos_x, time, ...).")]
Plugin = Annotated[list[str] | None, typer.Option(
    "--plugin", help="A module name or .py file registering predictors (repeatable).")]
# The predictors' budgets and the model cache
Quick = Annotated[bool, typer.Option("--quick", help="Small budgets for a fast look (not the paper's recipe).")]
Dropout = Annotated[float | None, typer.Option(callback=_finite, help="Dropout p of the networks (default 0.2).")]
McSamples = Annotated[int | None, typer.Option(help="MC-dropout passes N (default 30).")]
SweepMcSamples = Annotated[int | None, typer.Option(
    "--mc-samples", help="MC-dropout passes N (default 30), unless --param mc_samples sweeps them.")]
Epochs = Annotated[int | None, typer.Option(help="Maximum training epochs of the networks.")]
Retrain = Annotated[bool, typer.Option("--retrain", help="Train networks even when the model cache has them.")]
CacheDir = Annotated[Path | None, typer.Option(
    help="Model cache directory (else $TRAJ_CACHE_DIR, else the user cache).")]
Device = Annotated[DeviceName | None, typer.Option(
    case_sensitive=False,
    help="Where the networks train and predict: cpu (default), cuda, or auto (cuda when torch sees a GPU, else "
         "cpu); not part of job or model-cache keys.")]
BatchSize = Annotated[int | None, typer.Option(
    help="Training mini-batch size of the networks (default 32, the paper's); larger trains faster, to other "
         "weights (see docs/predictors.md, Faster recipes).")]
CompileNetworks = Annotated[bool, typer.Option(
    "--compile", help="Train the networks through torch.compile (compiling first takes seconds to minutes).")]
Recalibrate = Annotated[MethodName, typer.Option(
    case_sensitive=False,
    help="Also score every probabilistic predictor recalibrated on validation windows (as '<name>+scale', "
         "'<name>+conformal', ...); aci goes on learning online on the test stream from delayed truths (rows "
         "marked online); none: not.")]
# What is written
Out = Annotated[Path, typer.Option(
    help="Leaderboard CSV, written atomically; its side files and results store go next to it.")]
ScoreOut = Annotated[Path, typer.Option(
    "--out", help="Leaderboard CSV of the scored file (not compare's), written atomically; its side files and "
                  "results store go next to it.")]
SweepOut = Annotated[Path, typer.Option(
    "--out", help="Sweep CSV (a leaderboard with columns sweep_param and sweep_value), written atomically; its "
                  "side files and results store go next to it.")]
PlotOutDir = Annotated[Path | None, typer.Option(
    "--out-dir", help="Where the figure files go (default: <results stem>.figures/).")]
ReproduceOutDir = Annotated[Path, typer.Option(
    "--out-dir", help="Where the two leaderboards, their figures and the reports go.")]
Baseline = Annotated[str | None, typer.Option(
    help="Add paired differences of every predictor to this one, with bootstrap intervals.")]
By = Annotated[str | None, typer.Option(
    "--by", help="category, difficulty and/or speed (comma-separated): add rows per stratum of the test windows "
                 "(Trajnet++ categories, Kalman-error tiers, quintiles of each scene's test windows' observed mean "
                 "speed; column 'stratum') and their figure.")]
Bootstrap = Annotated[int, typer.Option(help="Bootstrap resamples (of pedestrians) per interval; 0 for none.")]
SweepFigures = Annotated[bool, typer.Option("--figures/--no-figures", help="Draw the sweep's figures next to the CSV.")]
# How the jobs run
Jobs = Annotated[int | None, typer.Option("--jobs", help="Parallel jobs (default: the number of cores).")]
Backend = Annotated[BackendName, typer.Option(
    case_sensitive=False, help="local (processes on this machine), dask (an existing cluster) or inline.")]
Scheduler = Annotated[str | None, typer.Option(help="Dask scheduler address, e.g. tcp://127.0.0.1:8786.")]
JobTimeout = Annotated[float | None, typer.Option(
    callback=_finite, help="Seconds a job may run before it is killed and marked failed.")]
Fresh = Annotated[bool, typer.Option("--fresh", help="Ignore finished jobs in the results store and recompute them.")]
Force = Annotated[bool, typer.Option(
    "--force", help="Replace a leaderboard at --out that holds rows this run would not compute again (without it, "
                    "such a run is refused; the old jobs stay in the results store).")]
DryRun = Annotated[bool, typer.Option(
    "--dry-run", help="Check every option, name and data file and plan the jobs (the data is read), then stop "
                      "and say how many jobs would run and how many the results store holds; nothing is run or "
                      "written.")]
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
Kind = Annotated[FigureKind, typer.Option(case_sensitive=False, help="Which figures to draw (all: every one the "
                                                                     "results allow).")]
FigureFormat = Annotated[str, typer.Option(
    help="Figure files, comma-separated: png, pdf, svg (the first is the one a report embeds).")]
Dpi = Annotated[int, typer.Option(help="Resolution of PNG figures (dots per inch).")]
Window = Annotated[str, typer.Option(
    help="For --kind window and modes: uncertain, wrong, first, or a test-window index kept for figures.")]
# How results are shown
Format = Annotated[FormatName, typer.Option("--format", case_sensitive=False, help="How tables are printed.")]
Metrics = Annotated[str | None, typer.Option(
    help="Metric columns to show, comma-separated, or 'all' (default: the protocol's headline metrics).")]
Intervals = Annotated[bool, typer.Option("--intervals", help="Show the 95 % bootstrap interval of every value.")]
Sort = Annotated[str | None, typer.Option(
    help="Metric to sort the rows by, best first (default: the first metric shown that has a better side).")]
Html = Annotated[Path | None, typer.Option(
    help="Also write a self-contained HTML report of the leaderboard (sortable tables, figures) to this file.")]
ReportOut = Annotated[Path | None, typer.Option(
    "--out", help="The HTML report (default: <results stem>.html); its figures go to <report stem>.figures/.")]
ReportFigures = Annotated[bool, typer.Option(
    "--figures/--no-figures", help="Draw and embed figures (needs the results' run directory).")]
# Conformance
PredictorName = Annotated[str, typer.Argument(help="The registered name of the predictor to check.")]
# Users' own model outputs
PredictionsOption = Annotated[list[str] | None, typer.Option(
    "--predictions", help="NAME=FILE: score a prediction file for the exported test windows beside the predictors "
                          "(repeatable).")]
PredictionsFile = Annotated[Path, typer.Argument(help="A prediction file (.npz, else ndjson) for exported windows.")]
Name = Annotated[str, typer.Option("--name", help="The name of the prediction file's row in the leaderboard.")]
WindowsOut = Annotated[Path, typer.Option("--out", help="The window file; its fingerprint goes to <out stem>.json.")]
WithTrain = Annotated[bool, typer.Option(
    "--with-train", help="Also write the training and validation windows, with their futures.")]
WindowFormat = Annotated[WindowFormatName, typer.Option(
    "--format", case_sensitive=False, help="The window file's format: npz, or ndjson (Trajnet++ style).")]
# Synthetic data
SyntheticDir = Annotated[Path, typer.Argument(help="Directory to write (ETH/UCY layout and file names).")]
Agents = Annotated[int, typer.Option(help="Walkers per file.")]
Steps = Annotated[int, typer.Option(help="Steps per walker.")]
Reference = Annotated[bool, typer.Option(
    "--reference", help="Place the rows computed now in the reference leaderboard shipped with the toolkit: every "
    "other built-in predictor's rows on this protocol and these datasets come from its bundle (column "
    "source=reference), refused when the windows, data or settings are not the bundle's.")]
ReferenceBundlePath = Annotated[Path | None, typer.Option(
    "--reference-bundle", help="A reference bundle made by bench/reference.py instead of the shipped one "
    "(implies --reference).")]
ForceData = Annotated[bool, typer.Option("--force", help="Replace data files of these names already in the directory.")]


def _tables_while_running(view: ViewOptions) -> bool:
    """Whether compare prints each dataset's table as soon as its jobs are done: for a person at a terminal.

    Only the plain table view without intervals (an early table has none;
    the intervals come with the final rows), and only when standard output is
    a terminal: a pipe or a file gets the whole leaderboard at the end, as
    before, in one piece.
    """
    isatty = getattr(sys.stdout, "isatty", None)
    return view.fmt == "table" and not view.intervals and bool(isatty and isatty())


def _setup(verbose: bool, quiet: bool, plugins: list[str] | None) -> None:
    """Logging to stderr, the progress display on or off, and the plug-ins loaded (after every option is checked)."""
    from toolkit.progress import set_quiet

    handler = logging.StreamHandler(sys.stderr)  # log lines show control characters as escapes
    handler.setFormatter(TerminalSafeFormatter("%(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, handlers=[handler])
    set_quiet(quiet)
    if plugins:  # the registry is imported by what registers or looks up a predictor, not before
        from toolkit.predictors.registry import load_plugin

        for spec in plugins:
            load_plugin(spec)


def _report_failures(rows: list[dict], *, with_protocol: bool = False) -> None:
    """One red line per failed row, then exit non-zero (the results are already written)."""
    from toolkit.experiments.compare import failed_rows

    failed = failed_rows(rows)
    for r in failed:
        where = f"{r['dataset']} ({r['protocol']})" if with_protocol else r["dataset"]
        typer.secho(terminal_text(f"failed: {r['predictor']} on {where}: {r['error']}"), fg=typer.colors.RED,
                    err=True)
    if failed:
        raise typer.Exit(code=1)


def _reference_bundle(reference: bool, path: Path | None):
    """The reference bundle asked for (``--reference``: the shipped one), or ``None``."""
    if not reference and path is None:
        return None
    from toolkit.experiments.reference import load_reference

    return load_reference(path)


def _reference_note(result: Any, *, err: bool) -> None:
    """One line on the rows taken from the reference bundle and the built-in predictors it lacks."""
    ref = result.reference
    if ref is None:
        return
    held = list(dict.fromkeys(k.row.labels["predictor"] for k in ref.kept))
    recipe = (ref.bundle.manifest.get("recipe") or {}).get("name", "paper")
    line = (f"reference rows (source=reference) of {len(held)} predictor(s) at the {recipe} recipe from "
            f"{ref.bundle.path}")
    if ref.lacking:
        line += f"; the bundle lacks {len(ref.lacking)} built-in(s): {', '.join(ref.lacking)}"
    typer.echo(terminal_lines(line), err=err)


def _with_every_predictor(argv: list[str]) -> str:
    """The command line ``argv`` again, its ``--predictors`` replaced by ``--predictors all`` (shell-quoted)."""
    import shlex

    prog = "python cli.py" if Path(argv[0]).name == "cli.py" else Path(argv[0]).name
    args, skip = [], False
    for arg in argv[1:]:
        if skip:
            skip = False
        elif arg == "--predictors":
            skip = True
        elif not arg.startswith("--predictors="):
            args.append(arg)
    return f"{prog} {shlex.join([*args, '--predictors', EVERY_PREDICTOR])}"


# ------------------------------------------------------------------ commands
@app.command()
def compare(
    datasets: Datasets = "eth,zara1,zara2",
    predictors: Predictors = DEFAULT_PREDICTOR_SET,
    protocol: Protocol = "within",
    obs_len: ObsLen = 8,
    pred_len: PredLen = 12,
    stride: Stride = 1,
    seed: Seed = 0,
    seeds: Seeds = None,
    data_dir: DataDir = None,
    dt: Dt = None,
    fps: Fps = None,
    columns: Columns = None,
    plugin: Plugin = None,
    out: Out = Path("results/leaderboard.csv"),
    quick: Quick = False,
    dropout: Dropout = None,
    mc_samples: McSamples = None,
    epochs: Epochs = None,
    retrain: Retrain = False,
    cache_dir: CacheDir = None,
    device: Device = None,
    batch_size: BatchSize = None,
    compile_networks: CompileNetworks = False,
    recalibrate: Recalibrate = "none",
    baseline: Baseline = None,
    by: By = None,
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    backend: Backend = "local",
    scheduler: Scheduler = None,
    job_timeout: JobTimeout = None,
    fresh: Fresh = False,
    force: Force = False,
    dry_run: DryRun = False,
    fmt: Format = "table",
    metrics: Metrics = None,
    intervals: Intervals = False,
    sort: Sort = None,
    html: Html = None,
    figure_format: FigureFormat = "png,pdf",
    dpi: Dpi = 200,
    quiet: Quiet = False,
    verbose: Verbose = False,
    predictions: PredictionsOption = None,
    windows: WindowRule = "sgan",
    reference: Reference = False,
    reference_bundle: ReferenceBundlePath = None,
) -> None:
    """Evaluate predictors on datasets under one protocol; print tables and write the leaderboard CSV."""
    from toolkit.experiments import options
    from toolkit.experiments.compare import parse_list, plan_grid, run_compare
    from toolkit.experiments.validation import check_out_file
    from toolkit.reporting.figures import strata_figures
    from toolkit.reporting.report import write_leaderboard_report
    from toolkit.reporting.view import render_baseline, render_leaderboard
    from toolkit.scoring.strata import check_by

    # every option is checked before the plug-ins load, the data is read or any job starts
    seed_list = options.seed_list(seeds, seed)
    overrides = options.network_overrides(dropout=dropout, mc_samples=mc_samples, epochs=epochs,
                                          batch_size=batch_size, retrain=retrain, cache_dir=cache_dir,
                                          device=device, compile_networks=compile_networks)
    config = options.compare_config(datasets=datasets, predictors=predictors, protocol=protocol, obs_len=obs_len,
                                    pred_len=pred_len, stride=stride, seeds=seed_list, data_dir=data_dir, dt=dt,
                                    fps=fps, columns=columns, quick=quick, overrides=overrides, plugins=plugin,
                                    predictions=predictions, windows=windows)
    aggregate = options.aggregate_options(bootstrap, seed_list[0])
    run = options.run_options(jobs=jobs, backend=backend, scheduler=scheduler, job_timeout=job_timeout, fresh=fresh,
                              quiet=quiet, verbose=verbose)
    view = options.view_options(fmt=fmt, metrics=metrics, intervals=intervals, sort=sort)
    out = check_out_file(out)
    strata = check_by(by)
    figure_options = options.figure_options(figure_format, dpi) if html or strata else None
    html = check_out_file(html, "--html", (".html", ".htm")) if html else None
    _setup(verbose, quiet, plugin)
    config = options.with_recalibration(config, recalibrate)
    bundle = _reference_bundle(reference, reference_bundle)
    if dry_run:
        plan = plan_grid([config], out=out, baseline=baseline, aggregate=aggregate, run=run, by=strata, force=force,
                         reference=bundle)
        typer.echo(plan.describe())
        return
    shown: set[tuple[str, str]] = set()

    def show_table(rows: list[dict]) -> None:  # the legend comes once, under the last table
        typer.echo(render_leaderboard(rows, dataclasses.replace(view, legend=False)) + "\n")
        shown.update((r["dataset"], r["protocol"]) for r in rows)

    early = _tables_while_running(view) and bundle is None  # an early table would lack the bundle's rows
    result = run_compare(config, out=out, baseline=baseline, aggregate=aggregate, run=run, by=strata, force=force,
                         on_table=show_table if early else None, reference=bundle)
    rest = [r for r in result.rows if (r["dataset"], r["protocol"]) not in shown]
    typer.echo(render_leaderboard(rest, view) if rest else "")
    if baseline and view.fmt == "table":
        typer.echo("")
        typer.echo(render_baseline(result.baseline, width=view.width, color=view.color))
    paths = result.paths
    notes = [f"per-step curves: {paths.steps}"] + ([f"differences to {baseline}: {paths.baseline}"]
                                                   if baseline else [])
    typer.echo(terminal_lines(f"\nleaderboard written to {out} ({', '.join(notes)})"), err=view.fmt != "table")
    for path in strata_figures(out, options=figure_options) if strata else []:
        typer.echo(f"figure: {terminal_text(path)}", err=view.fmt != "table")
    if html:
        written = write_leaderboard_report(out, html, options=figure_options,
                                           progress=None if quiet else _figure_progress())
        typer.echo(f"report: {terminal_text(written)}", err=view.fmt != "table")
    typer.echo(terminal_lines(result.summary.describe()), err=view.fmt != "table")
    _reference_note(result, err=view.fmt != "table")
    if bundle is None and EVERY_PREDICTOR not in parse_list(predictors):
        typer.echo(f"every registered predictor: {terminal_text(_with_every_predictor(sys.argv))}",
                   err=view.fmt != "table")
    _report_failures(result.rows)


@app.command("export-windows")
def export_windows(
    out: WindowsOut,
    datasets: Datasets = "eth,zara1,zara2",
    protocol: Protocol = "within",
    obs_len: ObsLen = 8,
    pred_len: PredLen = 12,
    stride: Stride = 1,
    seed: SplitSeed = 0,
    data_dir: DataDir = None,
    dt: Dt = None,
    fps: Fps = None,
    columns: Columns = None,
    with_train: WithTrain = False,
    fmt: WindowFormat = "npz",
    windows: WindowRule = "sgan",
) -> None:
    """Write the test windows of a split (observed steps only) and their fingerprint, for forecasters run elsewhere."""
    from toolkit.experiments import options
    from toolkit.experiments.prediction_jobs import export_config_windows

    config = options.compare_config(datasets=datasets, protocol=protocol, obs_len=obs_len, pred_len=pred_len,
                                    stride=stride, seeds=[seed], data_dir=data_dir, dt=dt, fps=fps,
                                    columns=columns, windows=windows)
    _setup(False, True, None)
    path, sidecar, fingerprint = export_config_windows(config, out, fmt=fmt, with_train=with_train)
    typer.echo(terminal_lines(f"{fingerprint.n_windows} test windows written to {path} "
                              f"(fingerprint {fingerprint.digest}, sidecar {sidecar})"))


@app.command()
def score(
    predictions_file: PredictionsFile,
    name: Name,
    datasets: Datasets = "eth,zara1,zara2",
    protocol: Protocol = "within",
    obs_len: ObsLen = 8,
    pred_len: PredLen = 12,
    stride: Stride = 1,
    seed: ScoreSeed = 0,
    data_dir: DataDir = None,
    dt: Dt = None,
    fps: Fps = None,
    columns: Columns = None,
    out: ScoreOut = Path("results/score.csv"),
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    backend: Backend = "local",
    fresh: Fresh = False,
    force: Force = False,
    quiet: Quiet = False,
    verbose: Verbose = False,
    windows: WindowRule = "sgan",
    reference: Reference = False,
    reference_bundle: ReferenceBundlePath = None,
    baseline: Baseline = None,
    html: Html = None,
) -> None:
    """Score a prediction file for exported test windows with the shared evaluator; write its leaderboard."""
    from toolkit.experiments import options
    from toolkit.experiments.compare import run_compare
    from toolkit.experiments.validation import check_out_file
    from toolkit.reporting.report import write_leaderboard_report
    from toolkit.reporting.view import render_baseline, render_leaderboard

    config = options.compare_config(datasets=datasets, protocol=protocol, obs_len=obs_len, pred_len=pred_len,
                                    stride=stride, seeds=[seed], data_dir=data_dir, dt=dt, fps=fps,
                                    columns=columns,
                                    predictions=[f"{name}={predictions_file}"], windows=windows)
    aggregate = options.aggregate_options(bootstrap, seed)
    run = options.run_options(jobs=jobs, backend=backend, fresh=fresh, quiet=quiet, verbose=verbose)
    out = check_out_file(out)
    html = check_out_file(html, "--html", (".html", ".htm")) if html else None
    _setup(verbose, quiet, None)
    bundle = _reference_bundle(reference, reference_bundle)
    result = run_compare(config, out=out, aggregate=aggregate, run=run, force=force, baseline=baseline,
                         reference=bundle)
    view = options.view_options()
    typer.echo(render_leaderboard(result.rows, view))
    if baseline:
        typer.echo("")
        typer.echo(render_baseline(result.baseline, width=view.width, color=view.color))
    typer.echo(terminal_lines(f"\nleaderboard written to {out}"))
    if html:
        written = write_leaderboard_report(out, html, progress=None if quiet else _figure_progress())
        typer.echo(f"report: {terminal_text(written)}")
    typer.echo(terminal_lines(result.summary.describe()))
    _reference_note(result, err=False)
    _report_failures(result.rows)


@app.command()
def sweep(
    param: Param,
    values: Values = None,
    inference_only: InferenceOnly = False,
    datasets: Datasets = "eth,zara1,zara2",
    predictors: SweepPredictors = "lstm,lstm-mc,cnn,cnn-mc,cnn-lstm,cnn-lstm-mc",
    protocol: Protocol = "within",
    obs_len: ObsLen = 8,
    pred_len: SweepPredLen = 12,
    seeds: Seeds = "0",
    data_dir: DataDir = None,
    dt: Dt = None,
    fps: Fps = None,
    columns: Columns = None,
    plugin: Plugin = None,
    out: SweepOut = Path("results/sweep.csv"),
    figures: SweepFigures = True,
    figure_format: FigureFormat = "png,pdf",
    dpi: Dpi = 200,
    quick: Quick = False,
    mc_samples: SweepMcSamples = None,
    epochs: Epochs = None,
    retrain: Retrain = False,
    cache_dir: CacheDir = None,
    device: Device = None,
    batch_size: BatchSize = None,
    compile_networks: CompileNetworks = False,
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    backend: Backend = "local",
    scheduler: Scheduler = None,
    job_timeout: JobTimeout = None,
    fresh: Fresh = False,
    force: Force = False,
    dry_run: DryRun = False,
    fmt: Format = "table",
    metrics: Metrics = None,
    intervals: Intervals = False,
    sort: Sort = None,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Sweep one parameter over values; write one CSV and its figures (interrupted sweeps resume)."""
    from toolkit.experiments import options
    from toolkit.experiments.sweep import parse_values, plan_sweep, run_sweep
    from toolkit.experiments.validation import check_out_file
    from toolkit.reporting.figures import all_figures
    from toolkit.reporting.view import render_leaderboard

    seed_list = options.seed_list(seeds)
    vals = parse_values(param, values)
    overrides = options.network_overrides(mc_samples=mc_samples, epochs=epochs, batch_size=batch_size,
                                          retrain=retrain, cache_dir=cache_dir, device=device,
                                          compile_networks=compile_networks)
    base = options.compare_config(datasets=datasets, predictors=predictors, protocol=protocol, obs_len=obs_len,
                                  pred_len=pred_len, seeds=seed_list, data_dir=data_dir, dt=dt, fps=fps,
                                  columns=columns, quick=quick, overrides=overrides, plugins=plugin)
    aggregate = options.aggregate_options(bootstrap, seed_list[0])
    run = options.run_options(jobs=jobs, backend=backend, scheduler=scheduler, job_timeout=job_timeout, fresh=fresh,
                              quiet=quiet, verbose=verbose)
    view = options.view_options(fmt=fmt, metrics=metrics, intervals=intervals, sort=sort)
    out = check_out_file(out)
    figure_options = options.figure_options(figure_format, dpi)
    _setup(verbose, quiet, plugin)
    if dry_run:
        typer.echo(plan_sweep(base, param, vals, out=out, inference_only=inference_only, aggregate=aggregate,
                              run=run, force=force).describe())
        return
    result = run_sweep(base, param, vals, out=out, inference_only=inference_only, aggregate=aggregate, run=run,
                       force=force)
    typer.echo(render_leaderboard(result.rows, view))
    typer.echo(terminal_lines(f"\nsweep written to {out}"), err=view.fmt != "table")
    if figures:
        for path in all_figures(out, options=figure_options):
            typer.echo(f"figure: {terminal_text(path)}", err=view.fmt != "table")
    typer.echo(terminal_lines(result.summary.describe()), err=view.fmt != "table")
    if result.summary.failed:
        raise typer.Exit(code=1)


@app.command()
def plot(
    results: Results,
    kind: Kind = "all",
    datasets: PlotDatasets = "",
    predictors: PlotPredictors = "",
    window: Window = "uncertain",
    out_dir: PlotOutDir = None,
    figure_format: FigureFormat = "png,pdf",
    dpi: Dpi = 200,
) -> None:
    """Draw figures from saved results, without retraining."""
    from toolkit.experiments import options
    from toolkit.experiments.compare import parse_list
    from toolkit.experiments.validation import check_out_dir
    from toolkit.predictors.sets import expand_sets
    from toolkit.reporting.figures import draw_figures

    figure_options = options.figure_options(figure_format, dpi)
    if out_dir is not None:
        check_out_dir(out_dir)
    _setup(False, True, None)
    names = parse_list(predictors)
    shown = None if EVERY_PREDICTOR in names else expand_sets(names) or None
    paths = draw_figures(results, kind, out_dir, datasets=parse_list(datasets) or None, predictors=shown,
                         window=window, options=figure_options)
    for path in paths:
        typer.echo(f"figure: {terminal_text(path)}")


@app.command()
def show(
    results: Results,
    fmt: Format = "table",
    metrics: Metrics = None,
    intervals: Intervals = False,
    sort: Sort = None,
) -> None:
    """Print a saved leaderboard (or sweep) again, as compare printed it, without recomputing anything."""
    from toolkit.experiments import options
    from toolkit.reporting.show import show_results

    typer.echo(show_results(results, options.view_options(fmt=fmt, metrics=metrics, intervals=intervals, sort=sort)))


@app.command()
def report(
    results: Results,
    out: ReportOut = None,
    metrics: Metrics = None,
    figures: ReportFigures = True,
    figure_format: FigureFormat = "png",
    dpi: Dpi = 150,
) -> None:
    """Write a self-contained HTML leaderboard of saved results: sortable tables with intervals, legend, figures."""
    from toolkit.experiments import options
    from toolkit.experiments.compare import parse_list
    from toolkit.experiments.validation import check_out_file
    from toolkit.reporting.report import write_leaderboard_report
    from toolkit.results.layout import RunDirectory

    figure_options = options.figure_options(figure_format, dpi)
    target = check_out_file(out if out is not None else RunDirectory(results).report, "--out", (".html", ".htm"))
    _setup(False, True, None)
    header = f"report: drawing figures into {terminal_text(target.parent / (target.stem + '.figures'))}"
    written = write_leaderboard_report(results, target, metrics=parse_list(metrics) or None, figures=figures,
                                       options=figure_options, progress=_figure_progress(header))
    typer.echo(f"report: {terminal_text(written)}")


def _figure_progress(header: str | None = None):
    """A line on stderr per figure written: its number, file name and seconds (after ``header``, once, at the
    first figure: a report of results that cannot be read says so in one line)."""
    count = [0]

    def progress(path: Path, seconds: float) -> None:
        if count[0] == 0 and header:
            typer.echo(header, err=True)
        count[0] += 1
        typer.echo(f"  figure {count[0]}: {terminal_text(path.name)} ({seconds:.1f} s)", err=True)

    return progress


@app.command()
def reproduce(
    out_dir: ReproduceOutDir = Path("results/reproduce"),
    datasets: Datasets = "eth,zara1,zara2",
    predictors: ReproducePredictors = "",
    seed: RunSeed = 0,
    data_dir: DataDir = None,
    quick: Quick = False,
    epochs: Epochs = None,
    retrain: Retrain = False,
    cache_dir: CacheDir = None,
    device: Device = None,
    batch_size: BatchSize = None,
    compile_networks: CompileNetworks = False,
    bootstrap: Bootstrap = 1000,
    jobs: Jobs = None,
    fresh: Fresh = False,
    force: Force = False,
    dry_run: DryRun = False,
    figure_format: FigureFormat = "png,pdf",
    dpi: Dpi = 200,
    quiet: Quiet = False,
    verbose: Verbose = False,
) -> None:
    """Re-run the paper's Table 1 setting under its random split and under within; print ours beside the paper's."""
    from toolkit.experiments import options
    from toolkit.experiments.compare import parse_list
    from toolkit.experiments.paper import PAPER_CITATION
    from toolkit.experiments.reproduce import format_comparison, plan_reproduce, run_reproduce
    from toolkit.experiments.validation import check_out_dir

    (seed,) = options.seed_list(None, seed)
    overrides = options.network_overrides(epochs=epochs, batch_size=batch_size, retrain=retrain, cache_dir=cache_dir,
                                          device=device, compile_networks=compile_networks)
    aggregate = options.aggregate_options(bootstrap, seed)
    run = options.run_options(jobs=jobs, fresh=fresh, quiet=quiet, verbose=verbose)
    figure_options = options.figure_options(figure_format, dpi)
    check_out_dir(out_dir)
    _setup(verbose, quiet, None)
    if dry_run:
        plans = plan_reproduce(out_dir, data_dir=data_dir, datasets=parse_list(datasets),
                               predictors=parse_list(predictors) or None, seed=seed, quick=quick, overrides=overrides,
                               aggregate=aggregate, run=run, force=force)
        for protocol, plan in plans.items():
            typer.echo(f"{protocol}: {plan.describe()}")
        return
    result = run_reproduce(
        out_dir, data_dir=data_dir, datasets=parse_list(datasets), predictors=parse_list(predictors) or None,
        seed=seed, quick=quick, overrides=overrides, aggregate=aggregate, run=run, figure_options=figure_options,
        force=force,
    )
    view = options.view_options()
    typer.echo(f"Paper: {PAPER_CITATION}")
    typer.echo(format_comparison(result.comparison, width=view.width, color=view.color))
    typer.echo("")
    for line in result.findings:
        typer.echo(line if line.startswith("  ") else f"- {line}")
    typer.echo(f"\nreport: {result.report_html} (self-contained), {result.report_md}")
    _report_failures([r for o in result.outputs.values() for r in o.rows], with_protocol=True)


@app.command("predictors")
def list_predictors(plugin: Plugin = None) -> None:
    """List every registered predictor, whether it is probabilistic, and what it does, then the named sets of
    --predictors (nothing heavy is imported)."""
    _print_predictors(plugin)


def _print_predictors(plugin: list[str] | None) -> None:
    """The listing of ``predictors`` (the plug-ins ``plugin`` loaded first): run by Typer's command and by
    :func:`_answer_at_once` alike."""
    from toolkit.predictors.declared import predictor_listing

    _setup(False, True, plugin)
    listing = predictor_listing()
    width = max((len(n) for n in [*listing, *PREDICTOR_SETS]), default=4)
    for name, p in listing.items():
        kind = {True: "probabilistic", False: "deterministic", None: "?"}[p.probabilistic]
        needs = f"needs {p.needs} -- " if p.needs else ""
        typer.echo(terminal_lines(f"{name.ljust(width)}  {kind:<13}  {needs}{p.description}"))
    typer.echo(f"\nsets (--predictors takes them beside names, e.g. '{DEFAULT_PREDICTOR_SET},mine'; "
               f"compare's default: {DEFAULT_PREDICTOR_SET}):")
    for name, (purpose, members) in PREDICTOR_SETS.items():
        typer.echo(f"{name.ljust(width)}  {', '.join(members)}")
        typer.echo(f"{''.ljust(width)}  ({purpose})")
    typer.echo(f"{EVERY_PREDICTOR.ljust(width)}  every predictor listed above")


@app.command()
def check(
    name: PredictorName,
    plugin: Plugin = None,
) -> None:
    """Run the conformance suite on one predictor (e.g. of a --plugin file): one line per check, exit 1 on failure."""
    from toolkit.predictors.conformance import check_predictor
    from toolkit.predictors.registry import create_predictor, get_predictor

    _setup(False, True, plugin)
    get_predictor(name)  # an unknown name is one line, with the closest known one
    result = check_predictor(lambda: create_predictor(name, tiny=True))
    typer.echo(terminal_lines(result.format()))
    if not result.passed:
        raise typer.Exit(code=1)


@data_app.command("download")
def data_download(data_dir: DataDir = None, quiet: Quiet = False) -> None:
    """Download the public ETH/UCY copies and verify their SHA-256 checksums."""
    from toolkit.data.scenes import download_data

    _setup(False, quiet, None)
    target = download_data(data_dir, progress=not quiet)
    typer.echo(f"ETH/UCY data ready in {terminal_text(target)}")


@data_app.command("info")
def data_info(data_dir: DataDir = None) -> None:
    """Say where the data is, whether every file matches its checksum (exit 1 when one does not) and how fast
    each scene walks at its assumed time step."""
    from toolkit.data.scene_speeds import scene_speed
    from toolkit.data.scenes import SCENES, locate_data, verify_data
    from toolkit.errors import DataError, DataMissingError

    location = locate_data(data_dir)
    status = verify_data(location.path)
    bad = {k: v for k, v in status.items() if v != "ok"}
    typer.echo(f"data directory: {terminal_text(location.detail)}")
    typer.echo(f"{len(status) - len(bad)} of {len(status)} files verified")
    for k, v in bad.items():
        typer.secho(terminal_text(f"  {k}: {v}"), fg=typer.colors.YELLOW)
    typer.echo("median speed per scene (median step length of its whole files / the assumed step dt):")
    for name in SCENES:
        try:
            s = scene_speed(location.path, name)
        except (DataError, DataMissingError) as exc:
            typer.echo(f"  {name:<6} not read: {exc}")
            continue
        typer.echo(f"  {name:<6} {s.speed:.2f} m/s  (median step {s.median_step:.3f} m at dt {s.dt:g} s, "
                   f"{s.steps} steps)")
    if bad:
        typer.secho(f"error: {len(bad)} file(s) differ from the public copies; fetch them again with "
                    f"'cli.py data download --data-dir {terminal_text(location.path)}'", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=1)


@data_app.command("synthetic")
def data_synthetic(out_dir: SyntheticDir, agents: Agents = 30, steps: Steps = 60, seed: WalkerSeed = 0,
                   force: ForceData = False) -> None:
    """Write a seeded synthetic data directory of constant-velocity walkers (offline demos and tests); refuses to
    replace data files already there unless --force."""
    from toolkit.data.synthetic import write_synthetic_data
    from toolkit.experiments.validation import check_int

    check_int("--agents", agents, 1)
    check_int("--steps", steps, 2)
    written = write_synthetic_data(out_dir, n_agents=agents, n_steps=steps, seed=seed, force=force)
    typer.echo(terminal_lines(f"synthetic data written to {written}"))


def _plugins_of_bare_listing(args: list[str]) -> list[str] | None:
    """The ``--plugin`` values of ``args`` when they are ``predictors`` and nothing but ``--plugin VALUE`` or
    ``--plugin=VALUE`` options (each value a word not starting with ``-``), else ``None``: every other command
    line, ``predictors -h`` and every mistake included, is Typer's to parse."""
    if not args or args[0] != "predictors":
        return None
    plugins: list[str] = []
    rest = iter(args[1:])
    for arg in rest:
        if arg.startswith("--plugin="):
            value = arg.removeprefix("--plugin=")
        elif arg == "--plugin":
            value = next(rest, "")
        else:
            return None
        if not value or value.startswith("-"):
            return None
        plugins.append(value)
    return plugins


def _answer_at_once(args: list[str]) -> None:
    """Print the listing of ``predictors`` and exit, without Typer building the command line, when ``args`` are
    that command and its ``--plugin`` options alone (:func:`_plugins_of_bare_listing`); return at once for any
    other command line.

    Typer would build every command's parameters and import pydantic to check one list of strings, more than
    the listing itself costs. The listing is the command's own (:func:`_print_predictors`); its errors end as
    Typer's run of the command ends them (one line, the same exit codes; a closed output pipe exits 1
    quietly). A shell-completion request and Windows (whose arguments Typer expands) go to Typer.
    """
    plugins = _plugins_of_bare_listing(args)
    if plugins is None or os.name == "nt" or any(k.startswith("_") and k.endswith("_COMPLETE") for k in os.environ):
        return
    try:
        with _toolkit_errors_as_one_line():
            _print_predictors(plugins or None)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except OSError as exc:
        if exc.errno != errno.EPIPE:
            raise
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the rest goes nowhere, as in Typer
        sys.exit(1)
    sys.exit(0)


#: OpenBLAS's idle threads in this process spin for 2^4 cycles before they sleep, not its default 2^28 (about a
#: tenth of a second): this process aggregates rows while its workers score on every core, and its threads spinning
#: between the bootstrap's matrix products took a share of a core from them. OpenBLAS reads it when numpy first loads
#: it (no import above loads numpy); the number of threads, and so every digit, is unchanged. A value already set wins.
#: The workers inherit it; with one BLAS thread each (``--jobs`` as many as cores) it changes nothing in them.
BLAS_THREAD_TIMEOUT = ("OPENBLAS_THREAD_TIMEOUT", "4")


def main() -> None:
    """Entry point of the ``traj`` console script (and of ``python cli.py``)."""
    os.environ.setdefault(*BLAS_THREAD_TIMEOUT)
    _answer_at_once(sys.argv[1:])
    app()


if __name__ == "__main__":
    main()
