"""What the ``--datasets`` of a comparison name: built-in scenes, registered datasets and paths.

:func:`dataset_choices` turns each item of ``CompareConfig.datasets`` into
one or more :class:`DatasetChoice` objects: a built-in ETH/UCY scene stays a
name; a registered name, a file, a folder or a ``.toml`` dataset card becomes
its :meth:`~toolkit.data.datasets.Dataset.to_dict` description (absolute file
paths, the ``fps`` of the configuration applied), which a worker process
rebuilds. Under ``loo`` a dataset of one's own gives one choice per fold
(:func:`~toolkit.data.protocols.loo_folds`: each file held out once),
labelled ``<name>:<fold>`` so that the folds keep separate rows.

:func:`choice_settings` gives the :class:`~toolkit.data.splits.SplitSettings`
of a choice under a configuration, from which
:func:`~toolkit.data.splits.build_split` builds (or recalls) its split; the
job executor derives equal settings from the job
(:func:`toolkit.runs.execute.job_split_settings`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from toolkit.data.datasets import looks_like_path, missing_path_error, open_dataset, registered_datasets
from toolkit.data.protocols import loo_folds
from toolkit.data.recordings import FRAME_DT
from toolkit.data.scenes import SCENES, scene_files
from toolkit.data.splits import SplitSettings
from toolkit.errors import ConfigError, did_you_mean
from toolkit.experiments.config import CompareConfig

__all__ = ["DatasetChoice", "dataset_choices", "choice_settings", "job_dt", "source_inputs"]


@dataclass(frozen=True)
class DatasetChoice:
    """One dataset (or ``loo`` fold) of a comparison.

    Parameters
    ----------
    label : str
        The rows' ``dataset``: the scene, the dataset's name (card name, folder
        name or file stem), or ``<name>:<fold>`` under ``loo``.
    source : dict, optional
        ``Dataset.to_dict()`` of a dataset of one's own; ``None`` for a built-in scene.
    fold : str, optional
        ``loo`` on a dataset of one's own: the file tested on.
    fps : float, optional
        Frames per second of the files' frame numbers (datasets of one's own).
    """

    label: str
    source: dict[str, Any] | None = None
    fold: str | None = None
    fps: float | None = None


def _unknown(text: str) -> ConfigError:
    if looks_like_path(text):
        return missing_path_error(text)
    names = [*SCENES, *registered_datasets()]
    return ConfigError(f"unknown dataset {text!r}{did_you_mean(text.strip().lower(), names)}; known: "
                       f"{', '.join(names)} (or give the path of a file, folder or .toml card)")


def dataset_choices(config: CompareConfig) -> list[DatasetChoice]:
    """The datasets of a :class:`~toolkit.experiments.compare.CompareConfig`, resolved (nothing is read yet).

    Raises
    ------
    ConfigError
        An empty list, an unknown name that is no path either, a path that does not exist ("file not found:
        PATH"), or two datasets with the same name.
    DataMissingError, DataError
        A card or folder that cannot be read.
    """
    if not config.datasets:
        raise ConfigError("--datasets is empty")
    fps = config.fps
    choices: list[DatasetChoice] = []
    for item in config.datasets:
        text = str(item).strip()
        if text.lower() in SCENES:
            choices.append(DatasetChoice(scene_files(text).name))
            continue
        registered = {k.strip().lower() for k in registered_datasets()}
        if text.lower() not in registered and not (text and Path(text).expanduser().exists()):
            raise _unknown(text)
        ds = open_dataset(text, fps=fps, columns=config.columns or None)
        source = ds.to_dict()
        if config.protocol.strip().lower() == "loo" and len(ds.files) > 1:
            choices += [DatasetChoice(f"{ds.name}:{f}", source, fold=f, fps=fps) for f in loo_folds(ds)]
        else:
            choices.append(DatasetChoice(ds.name, source, fps=fps))
    labels = [c.label for c in choices]
    dup = next((lab for lab in labels if labels.count(lab) > 1), None)
    if dup is not None:
        raise ConfigError(f"two datasets are named {dup!r}; rename one (or give it a card with another name)")
    return choices


def choice_settings(choice: DatasetChoice, config: CompareConfig, *, neighbours: bool = False) -> SplitSettings:
    """The split settings of one choice under a configuration: its protocol, lengths, stride, ``dt``, ``fps``,
    data directory and first seed (the seed matters under ``random`` only).

    Parameters
    ----------
    choice : DatasetChoice
    config : CompareConfig
    neighbours : bool
        Windows with their neighbours (as the jobs see them).
    """
    return SplitSettings(
        choice.label, config.protocol, obs_len=config.obs_len, pred_len=config.pred_len, stride=config.stride,
        seed=config.seeds[0], dt=config.dt, fps=choice.fps, fold=choice.fold,
        data_dir=str(config.data_dir or ""), source=choice.source, neighbours=neighbours, windows=config.windows,
    )


def job_dt(choice: DatasetChoice, dt: float | None) -> float | None:
    """The ``dt`` a job carries: ``None`` for a built-in scene at its own 0.4 s step (its job keys unchanged)."""
    if choice.source is None and dt is not None and abs(dt - FRAME_DT) <= 1e-12:
        return None
    return dt


def source_inputs(source: dict[str, Any] | None) -> list[tuple[str, str]]:
    """The files a dataset of one's own is read from (its data files and its card), each with what it is.

    Parameters
    ----------
    source : dict, optional
        ``DatasetChoice.source`` (``Dataset.to_dict()``); ``None`` for a built-in scene (no files of one's own).
    """
    if not source:
        return []
    name = source.get("name")
    out = [(f"a file of dataset {name!r}", str(f)) for f in source.get("files") or []]
    if source.get("source") and Path(str(source["source"])).is_file():
        out.append((f"the source of dataset {name!r}", str(source["source"])))
    return out
