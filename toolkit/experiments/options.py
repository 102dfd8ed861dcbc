"""The command line's option blocks turned into the typed configurations the library runs on.

The command line declares each option once and gives every command its own
parameters; what the values of a block of options mean is decided here, one
function per block, each checking its values (through
:mod:`toolkit.experiments.validation` and the configurations' own checks)
and returning the typed object:

- :func:`compare_config` — what is compared: datasets, predictors, the split, the windows, the seeds
  (:class:`~toolkit.experiments.compare.CompareConfig`);
- :func:`network_overrides` — the networks' budgets and the model cache (a dict of overrides);
- :func:`run_options` — how the jobs run (:class:`~toolkit.runs.runner.RunOptions`);
- :func:`aggregate_options` — the bootstrap (:class:`~toolkit.results.aggregate.AggregateOptions`);
- :func:`view_options` — how tables are printed (:class:`~toolkit.reporting.view.ViewOptions`);
- :func:`figure_options` — the figure files (:class:`~toolkit.reporting.plots.FigureOptions`).

Every function raises :class:`toolkit.errors.ConfigError` naming the option at
fault, as the command line spells it.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
from pathlib import Path
from typing import TextIO

from toolkit.choices import DEFAULT_WINDOW_RULE
from toolkit.experiments.compare import CompareConfig, parse_list, parse_seeds, with_recalibrated
from toolkit.experiments.validation import (
    check_device,
    check_dropout,
    check_int,
    check_seeds,
    check_window,
)
from toolkit.predictors.prediction_files import parse_prediction_options
from toolkit.reporting.plots import FigureOptions
from toolkit.reporting.view import ViewOptions
from toolkit.results.aggregate import AggregateOptions
from toolkit.runs.runner import RunOptions

__all__ = [
    "compare_config", "with_recalibration", "seed_list", "network_overrides", "run_options", "aggregate_options",
    "view_options", "figure_options",
]

#: The widest table printed on a terminal (narrower terminals get narrower tables, never under 40 columns).
TABLE_WIDTH = 100


def seed_list(seeds: str | None, seed: int = 0) -> list[int]:
    """``--seeds`` (comma-separated) when given, else ``[seed]``; each checked."""
    return check_seeds(parse_seeds(seeds) if seeds else [seed])


def compare_config(*, datasets: str, predictors: str = "", protocol: str = "within", obs_len: int = 8,
                   pred_len: int = 12, stride: int = 1, seeds: list[int] | None = None,
                   data_dir: str | Path | None = None, dt: float | None = None, fps: float | None = None,
                   quick: bool = False, overrides: dict | None = None, plugins: list[str] | None = None,
                   predictions: list[str] | None = None, windows: str = DEFAULT_WINDOW_RULE) -> CompareConfig:
    """What a comparison runs, from the options as typed (comma-separated ``datasets`` and ``predictors``).

    Parameters
    ----------
    predictions : list of str, optional
        ``NAME=FILE`` items of ``--predictions``.

    Nothing here reads the registry, so the plug-ins may load afterwards;
    :func:`with_recalibration` adds the recalibrated variants once they have.
    """
    check_window(obs_len, pred_len, stride)
    return CompareConfig(
        datasets=parse_list(datasets),
        predictors=parse_list(predictors),
        protocol=protocol,
        obs_len=obs_len,
        pred_len=pred_len,
        stride=stride,
        seeds=check_seeds(seeds if seeds is not None else [0]),
        data_dir=data_dir,
        quick=quick,
        overrides=dict(overrides or {}),
        plugins=list(plugins or []),
        predictions=parse_prediction_options(predictions),
        dt=dt,
        fps=fps,
        windows=windows,
    )


def with_recalibration(config: CompareConfig, method: str) -> CompareConfig:
    """``config`` whose predictors also score recalibrated (``--recalibrate``; needs the plug-ins loaded)."""
    return dataclasses.replace(config, predictors=with_recalibrated(config.predictors, method))


def network_overrides(*, dropout: float | None = None, mc_samples: int | None = None, epochs: int | None = None,
                      batch_size: int | None = None, retrain: bool = False, cache_dir: str | Path | None = None,
                      device: str | None = None, compile_networks: bool = False) -> dict:
    """The networks' settings the options override (an option left at its default is left out)."""
    check_dropout(dropout)
    check_int("--mc-samples", mc_samples, 2, why="a covariance needs two passes")
    check_int("--epochs", epochs, 1)
    check_int("--batch-size", batch_size, 1)
    settings = {
        "dropout": dropout,
        "mc_samples": mc_samples,
        "epochs": epochs,
        "batch_size": batch_size,
        "retrain": retrain or None,
        "cache_dir": str(Path(cache_dir).resolve()) if cache_dir else None,
        "device": check_device(device),
        "compile": compile_networks or None,
    }
    return {k: v for k, v in settings.items() if v is not None}


def aggregate_options(bootstrap: int, seed: int) -> AggregateOptions:
    """``--bootstrap`` resamples per interval, seeded by the first seed of the run."""
    check_int("--bootstrap", bootstrap, 0)
    return AggregateOptions(n_resamples=bootstrap, seed=seed)


def run_options(*, jobs: int | None = None, backend: str = "local", scheduler: str | None = None,
                job_timeout: float | None = None, fresh: bool = False, quiet: bool = False,
                verbose: bool = False) -> RunOptions:
    """How the jobs run; the progress display is live on a terminal, a line per job under ``verbose``."""
    run = RunOptions(n_jobs=jobs, backend=backend, scheduler=scheduler, timeout=job_timeout, fresh=fresh,
                     progress=not quiet, display="lines" if verbose else "auto")
    run.check()
    return run


def view_options(*, fmt: str = "table", metrics: str | None = None, intervals: bool = False,
                 sort: str | None = None, stream: TextIO | None = None) -> ViewOptions:
    """How tables are printed to ``stream`` (default stdout): within 100 columns (fewer on a narrower
    terminal), in colour on a terminal."""
    tty = (stream or sys.stdout).isatty()
    width = min(TABLE_WIDTH, shutil.get_terminal_size((TABLE_WIDTH, 24)).columns) if tty else TABLE_WIDTH
    return ViewOptions(fmt=fmt, metrics=parse_list(metrics) or None, intervals=intervals, width=max(width, 40),
                       color=tty, sort=sort)


def figure_options(figure_format: str = "png,pdf", dpi: int = 200) -> FigureOptions:
    """The figure files of ``--figure-format`` (comma-separated) at ``--dpi``."""
    return FigureOptions.parse(figure_format, dpi)
