"""Users' own model outputs: export a comparison's windows, and score prediction files beside predictors.

``export`` writes the test windows of the splits a :class:`CompareConfig`
describes (see :mod:`toolkit.data.exchange`); ``prediction_jobs`` turns its
``predictions`` (name to file) into jobs of the grid. Each such job says
that it scores a prediction file (:class:`toolkit.runs.jobs.PredictionFileRef`:
the file's path, SHA-256 and the split's fingerprint, part of the job key,
which changes when the file's contents do); it runs
:class:`toolkit.predictors.prediction_files.PredictionFile` under the given name,
and the store, aggregation and leaderboard treat the row like that of any
predictor. Every file is checked against the splits before any job starts,
so a bad file stops the run with one line. The splits come from
:func:`toolkit.data.splits.build_split`, so a comparison that plans on them
too reads its data once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.data.exchange import (
    SplitFingerprint,
    export_windows,
    sidecar_path,
    split_fingerprint,
    window_ids,
)
from toolkit.data.protocols import Split
from toolkit.data.scenes import resolve_data_dir
from toolkit.data.splits import build_split
from toolkit.errors import ConfigError, RegistryError
from toolkit.experiments.config import CompareConfig
from toolkit.experiments.dataset_choices import (
    DatasetChoice,
    choice_settings,
    dataset_choices,
    job_dt,
    source_inputs,
)
from toolkit.experiments.validation import check_spares_inputs
from toolkit.predictors.prediction_files import file_sha256, read_predictions
from toolkit.predictors.registry import get_predictor
from toolkit.runs.jobs import JobSpec, PredictionFileRef

__all__ = ["PREDICTIONS_GROUP", "config_splits", "config_fingerprint", "export_config_windows", "prediction_jobs"]

#: Job group of prediction files (they share no trained model with anything).
PREDICTIONS_GROUP = "prediction-files"


def config_splits(config: CompareConfig, choices: list[DatasetChoice] | None = None) -> list[Split]:
    """The split of every dataset of a configuration (its first seed; windows without neighbours).

    Parameters
    ----------
    config : CompareConfig
    choices : list of DatasetChoice, optional
        ``dataset_choices(config)``, when already resolved.
    """
    choices = dataset_choices(config) if choices is None else choices
    return [build_split(choice_settings(c, config)) for c in choices]


def config_fingerprint(config: CompareConfig, splits: list[Split] | None = None) -> SplitFingerprint:
    """The fingerprint of the test windows of a configuration (see :func:`toolkit.data.exchange.split_fingerprint`)."""
    splits = config_splits(config) if splits is None else splits
    return split_fingerprint(splits, stride=config.stride, seed=config.seeds[0])


def export_config_windows(config: CompareConfig, out: str | Path, *, fmt: str = "npz", with_train: bool = False):
    """Write the test windows of a configuration's splits (and, on request, train and validation windows).

    Parameters
    ----------
    config : CompareConfig
        Datasets, protocol, lengths, stride and (``random``) the first seed.
    out : str or Path
    fmt : {"npz", "ndjson"}
    with_train : bool

    Returns
    -------
    out, sidecar : Path
    fingerprint : SplitFingerprint

    Raises
    ------
    ConfigError
        ``out`` or its sidecar is a file of a dataset exported (or its card),
        or the sidecar would replace a file the toolkit did not write.
    """
    choices = dataset_choices(config)
    check_spares_inputs([("--out", out), ("the sidecar of --out", sidecar_path(out))],
                        [i for c in choices for i in source_inputs(c.source)])
    return export_windows(config_splits(config, choices), out, fmt=fmt, with_train=with_train,
                          stride=config.stride, seed=config.seeds[0])


def prediction_jobs(config: CompareConfig, choices: list[DatasetChoice] | None = None) -> list[JobSpec]:
    """One job per dataset and prediction file of ``config.predictions``, each file checked first.

    Parameters
    ----------
    config : CompareConfig
    choices : list of DatasetChoice, optional
        ``dataset_choices(config)``, when already resolved.

    Raises
    ------
    ConfigError
        A name that a registered predictor has, or a file that does not fit
        the splits (fingerprint, missing or extra windows, shapes, values).
    """
    if not config.predictions:
        return []
    for name in config.predictions:
        try:
            get_predictor(name)
        except RegistryError:
            continue
        raise ConfigError(f"--predictions name {name!r} is a registered predictor; choose another")
    choices = dataset_choices(config) if choices is None else choices
    splits = config_splits(config, choices)
    fingerprint = config_fingerprint(config, splits)
    ids = [i for s in splits for i in window_ids(s.test).tolist()]
    data_dir = str(resolve_data_dir(config.data_dir).resolve())
    specs = []
    for name, path in config.predictions.items():
        path = str(Path(path).resolve())
        read_predictions(path, horizon=config.pred_len, n_windows=len(ids)).check_windows(
            np.asarray(ids, dtype=str), fingerprint.digest)
        scored = PredictionFileRef(path=path, sha256=file_sha256(path), fingerprint=fingerprint.digest)
        for c in choices:
            specs.append(JobSpec(
                dataset=c.label, protocol=config.protocol, predictor=name, seed=config.seeds[0],
                obs_len=config.obs_len, pred_len=config.pred_len, stride=config.stride, quick=config.quick,
                data_dir=data_dir, tag=dict(config.tags), group=PREDICTIONS_GROUP, source=c.source,
                dt=job_dt(c, config.dt), fps=c.fps, fold=c.fold, prediction_file=scored, windows=config.windows,
            ))
    return specs
