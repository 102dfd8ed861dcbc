"""The Python API for notebooks: one call from predictors to a leaderboard DataFrame.

:func:`compare` runs the same grid as ``cli.py compare`` (same jobs, same
evaluator, same store and CSV files) and returns the leaderboard rows as a
pandas DataFrame with the CSV's columns.

Predictors are given by name, or as objects or classes defined in the
notebook. Worker processes of the ``local`` backend start a fresh Python and
cannot import what a notebook defines (its ``__main__``), so a grid that holds
an object, a class, or a name registered from ``__main__`` runs **in this
process** (the ``inline`` backend, one job after the other); a grid of
importable predictors (built-in, entry points, ``plugins``) runs on the
requested backend. Objects and classes are registered for the call only, under
their ``name`` attribute (else, or when it is ``BasePredictor``'s ``"unnamed"``, the class name in lower
case), and removed
afterwards; an object is copied for every job, so it is never fitted twice.

Job keys name a predictor by its name and parameters, not by its code: the
results of an object or class are kept only when ``out`` is given; after
editing one, pass ``fresh=True`` (without ``out``, a temporary directory is
used and everything is computed).
"""

from __future__ import annotations

import copy
import inspect
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd

from toolkit.errors import ConfigError, RegistryError
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.registry import (
    get_predictor,
    load_plugin,
    register_predictor,
    split_recalibrated_name,
    unregister_predictor,
)
from toolkit.results.aggregate import AggregateOptions
from toolkit.runs.runner import RunOptions

__all__ = ["compare"]


class _CopyOf:
    """A factory returning a fresh copy of one predictor object (its capabilities carried over)."""

    def __init__(self, predictor: Any):
        self.predictor = predictor
        for tag in ("probabilistic", "stochastic", "model_group", "description"):
            if hasattr(predictor, tag):
                setattr(self, tag, getattr(predictor, tag))
        self.__doc__ = type(predictor).__doc__

    def __call__(self) -> Any:
        return copy.deepcopy(self.predictor)


def _name_of(predictor: Any) -> str:
    name = getattr(predictor, "name", None)
    if isinstance(name, str) and name and name != BasePredictor.name:
        return name
    cls = predictor if inspect.isclass(predictor) else type(predictor)
    return cls.__name__.lower()


def _in_process(name: str) -> bool:
    return get_predictor(split_recalibrated_name(name)[0]).source == "__main__"


def compare(
    datasets: list[str] | str = ("eth", "zara1", "zara2"),
    predictors: list[Any] | None = None,
    *,
    protocol: str = "within",
    obs_len: int = 8,
    pred_len: int = 12,
    stride: int = 1,
    seeds: list[int] | int = 0,
    data_dir: str | Path | None = None,
    quick: bool = False,
    overrides: dict[str, Any] | None = None,
    plugins: list[str] | None = None,
    predictions: dict[str, str | Path] | None = None,
    out: str | Path | None = None,
    bootstrap: int = 1000,
    n_jobs: int | None = None,
    backend: str | None = None,
    fresh: bool = False,
    progress: bool = False,
    by: str | list[str] | tuple[str, ...] = (),
) -> pd.DataFrame:
    """Compare predictors on datasets under one protocol; the leaderboard as a DataFrame.

    Parameters
    ----------
    datasets : list of str, or str
        Scene names (a comma-separated string works too).
    predictors : list, optional
        Registered names, predictor objects, or predictor classes (created
        with their defaults); ``None``: every registered predictor (none when
        ``predictions`` are given).
    protocol : str
        ``within``, ``loo`` or ``random``.
    obs_len, pred_len, stride : int
    seeds : list of int, or int
    data_dir : str or Path, optional
    quick : bool
        Small budgets.
    overrides : dict, optional
        Hyper-parameters given to every named predictor that accepts them.
    plugins : list of str, optional
        Modules or ``.py`` files registering predictors (imported by workers too).
    predictions : dict, optional
        Prediction files scored beside the predictors, name to path
        (see :mod:`toolkit.experiments.prediction_jobs`).
    out : str or Path, optional
        The leaderboard CSV (its store and side files go beside it); default:
        a temporary directory, removed afterwards.
    bootstrap : int
        Bootstrap resamples per interval.
    n_jobs : int, optional
    backend : str, optional
        ``local`` (default), ``dask`` or ``inline``; objects, classes and
        names registered from ``__main__`` need ``inline`` (the default then).
    fresh : bool
        Recompute jobs already in the store.
    progress : bool
        Show the progress display (see :mod:`toolkit.runs.display`).
    by : str or list of str
        ``category`` and/or ``difficulty``: add rows per stratum of the test
        windows (column ``stratum``), as ``cli.py compare --by``.

    Returns
    -------
    pandas.DataFrame
        One row per (dataset, protocol, predictor) and the ``mean`` rows, with
        the leaderboard CSV's columns; empty cells are ``NaN``.

    Raises
    ------
    ConfigError
        A predictor object or class whose name is taken, or a backend that
        cannot run in-process predictors.
    """
    if isinstance(datasets, str):
        datasets = [d.strip() for d in datasets.split(",") if d.strip()]
    seeds = [seeds] if isinstance(seeds, int) else list(seeds)
    names: list[str] = []
    temporary: list[str] = []
    try:
        for p in predictors or []:
            if isinstance(p, str):
                names.append(p)
                continue
            name = _name_of(p)
            try:
                get_predictor(name)
            except RegistryError:  # unknown: free to take for this call
                register_predictor(name)(p if inspect.isclass(p) else _CopyOf(p))
                temporary.append(name)
            else:
                raise ConfigError(f"predictor {name!r} given as an object or class is already registered; "
                                  "give it another name attribute, or pass the name")
            names.append(name)
        for spec in plugins or []:
            load_plugin(spec)
        in_process = bool(temporary) or any(_in_process(n) for n in names)
        if in_process and backend not in (None, "inline"):
            raise ConfigError(f"backend {backend!r} cannot run predictors defined in this process "
                              f"({', '.join(n for n in names if n in temporary or _in_process(n))}); use inline")
        chosen = backend or ("inline" if in_process else "local")
        config = CompareConfig(
            datasets=list(datasets), predictors=names, protocol=protocol, obs_len=obs_len, pred_len=pred_len,
            stride=stride, seeds=seeds, data_dir=data_dir, quick=quick, overrides=dict(overrides or {}),
            plugins=list(plugins or []),
            predictions={k: str(Path(v).resolve()) for k, v in (predictions or {}).items()},
        )
        run = RunOptions(n_jobs=n_jobs, backend=chosen, fresh=fresh, progress=progress)
        aggregate = AggregateOptions(n_resamples=bootstrap, seed=seeds[0])
        with tempfile.TemporaryDirectory(prefix="traj-compare-") as scratch:
            target = Path(out) if out is not None else Path(scratch) / "leaderboard.csv"
            result = run_compare(config, out=target, run=run, aggregate=aggregate, by=by)
    finally:
        for name in temporary:
            unregister_predictor(name)
    frame = pd.DataFrame.from_records(result.rows, columns=result.columns)
    empty = [c for c in frame.columns if frame[c].isna().all()]  # e.g. probabilistic columns of cv alone
    return frame.astype({c: "float64" for c in empty})
