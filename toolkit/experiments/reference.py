"""A comparison placed in the reference leaderboard: the bundle's rows beside the rows a run computes.

``compare --reference`` and ``score --reference`` compute only their own
rows; every other built-in predictor's rows on the protocol and datasets
asked come from the reference bundle (:mod:`toolkit.results.reference`).
That is only fair on the bundle's windows, so before any job runs the run's
window settings (``obs_len``, ``pred_len``, ``stride``, window rule), its
data's fingerprint and the fingerprint of every dataset's test windows are
compared with the bundle's (:func:`reference_rows`), and the bootstrap
settings with those of the bundle's intervals; any difference is refused in
one line that says what differs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit._version import __version__
from toolkit.data.exchange import split_fingerprint
from toolkit.data.scenes import resolve_data_dir
from toolkit.errors import ConfigError
from toolkit.experiments.config import CompareConfig
from toolkit.experiments.dataset_choices import dataset_choices
from toolkit.experiments.prediction_jobs import config_splits
from toolkit.predictors.sets import resolve_predictors
from toolkit.results.aggregate import AggregateOptions, KeptRow
from toolkit.results.leaderboard import RowValues
from toolkit.results.reference import (
    REGENERATE,
    ReferenceBundle,
    check_options,
    check_settings,
    read_bundle,
    shipped_bundle,
)
from toolkit.runs.jobs import data_fingerprint

log = logging.getLogger(__name__)

__all__ = ["ReferenceRows", "reference_rows", "window_settings", "dataset_fingerprints", "load_reference"]


@dataclass
class ReferenceRows:
    """The bundle's rows a run shows, and the built-in predictors the bundle does not hold.

    Attributes
    ----------
    kept : list of KeptRow
    means : list of (datasets, RowValues)
        The bundle's rows over datasets of the protocol.
    lacking : list of str
        Registered predictors neither in the bundle nor computed by the run.
    bundle : ReferenceBundle
    """

    kept: list[KeptRow]
    lacking: list[str] = field(default_factory=list)
    bundle: ReferenceBundle | None = None
    means: list[tuple[list[str], RowValues]] = field(default_factory=list)


def load_reference(path: str | Path | None = None) -> ReferenceBundle:
    """The bundle at ``path``, or the one shipped with the package (one line when there is none or it is damaged)."""
    return shipped_bundle() if path is None else read_bundle(path)


def window_settings(config: CompareConfig) -> dict[str, Any]:
    """The window settings a run shares with the bundle (:data:`toolkit.results.reference.SETTINGS`)."""
    return {"obs_len": config.obs_len, "pred_len": config.pred_len, "stride": config.stride,
            "windows": config.windows}


def dataset_fingerprints(config: CompareConfig) -> dict[str, dict[str, Any]]:
    """Per dataset of ``config``: the fingerprint of its test windows alone and their count.

    Raises
    ------
    ConfigError
        A dataset of one's own (the bundle holds the built-in scenes only).
    """
    choices = dataset_choices(config)
    own = [c.label for c in choices if c.source is not None]
    if own:
        raise ConfigError(f"--reference holds the built-in scenes only; {own[0]} is a dataset of one's own")
    out = {}
    for c, split in zip(choices, config_splits(config, choices)):
        fp = split_fingerprint([split], stride=config.stride, seed=config.seeds[0])
        out[c.label] = {"fingerprint": fp.digest, "n_windows": fp.n_windows}
    return out


def reference_rows(config: CompareConfig, bundle: ReferenceBundle, options: AggregateOptions | None,
                   computed: set[str]) -> ReferenceRows:
    """The bundle's rows for ``config`` (its protocol and datasets), but those of the predictors ``computed``.

    Raises
    ------
    ConfigError
        The bundle lacks the protocol or a dataset, or its window settings,
        data, test windows or bootstrap settings differ from the run's.
    """
    options = options or AggregateOptions()
    check_options(bundle, options)
    fingerprints = dataset_fingerprints(config)
    datasets = list(fingerprints)
    check_settings(bundle, protocol=config.protocol, datasets=datasets, settings=window_settings(config),
                   data_fingerprint=data_fingerprint(resolve_data_dir(config.data_dir)),
                   window_fingerprints={d: v["fingerprint"] for d, v in fingerprints.items()})
    made_by = bundle.manifest.get("toolkit_version")
    if made_by != __version__:
        log.warning("the reference bundle %s was made by toolkit %s, this is %s: its rows may differ from what "
                    "this version computes (make it again with %s)", bundle.path, made_by, __version__, REGENERATE)
    kept = bundle.rows_for(config.protocol, datasets, exclude=computed, options=options)
    lacking = [n for n in resolve_predictors([]) if n not in bundle.predictors and n not in computed]
    return ReferenceRows(kept, lacking, bundle, bundle.means_for(config.protocol, options))
