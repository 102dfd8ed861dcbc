"""``compare``: every predictor on every dataset under one protocol, one leaderboard."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from toolkit.evaluate import EvalResult, evaluate
from toolkit.leaderboard import mean_rows, result_row, write_csv
from toolkit.predictor import create_predictor, get_predictor, registered_predictors
from toolkit.protocols import Split, make_split

__all__ = ["CompareConfig", "run_compare", "parse_list"]

log = logging.getLogger(__name__)


def parse_list(text: str | None) -> list[str]:
    """Split a comma-separated option into stripped, non-empty items."""
    return [t.strip() for t in (text or "").split(",") if t.strip()]


@dataclass
class CompareConfig:
    """What ``compare`` runs.

    Parameters
    ----------
    datasets : list of str
    predictors : list of str
        Registered names; empty means every registered predictor.
    protocol : str
    obs_len, pred_len, stride, seed : int
    data_dir : str or Path, optional
    quick : bool
        Small budgets (each predictor's ``quick_params``).
    overrides : dict
        Hyper-parameters passed to every predictor that accepts them.
    """

    datasets: list[str] = field(default_factory=lambda: ["eth", "zara1", "zara2"])
    predictors: list[str] = field(default_factory=list)
    protocol: str = "within"
    obs_len: int = 8
    pred_len: int = 12
    stride: int = 1
    seed: int = 0
    data_dir: str | Path | None = None
    quick: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)


def run_compare(
    config: CompareConfig,
    *,
    out: str | Path | None = None,
    on_result: Callable[[EvalResult], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every (dataset, predictor) pair and return the leaderboard rows.

    Names and data are checked before anything runs; a predictor that fails
    gets a failed row and the others go on. With ``out``, the CSV is
    rewritten atomically after each finished pair, so an interrupted run
    keeps every row computed so far.

    Returns
    -------
    list of dict
        Rows per (dataset, predictor) followed by the ``dataset="mean"`` rows.
    """
    names = config.predictors or list(registered_predictors())
    for n in names:
        get_predictor(n)
    splits: list[Split] = [
        make_split(
            d, config.protocol, data_dir=config.data_dir, obs_len=config.obs_len,
            pred_len=config.pred_len, stride=config.stride, seed=config.seed,
        )
        for d in config.datasets
    ]
    rows: list[dict[str, Any]] = []
    for split in splits:
        log.info("%s/%s: %s", split.dataset, split.protocol, split.counts())
        for name in names:
            predictor = create_predictor(name, quick=config.quick, overrides=config.overrides)
            result = evaluate(predictor, split, seed=config.seed)
            rows.append(result_row(result))
            if on_result is not None:
                on_result(result)
            if out is not None:
                write_csv(rows + mean_rows(rows), out)
    return rows + mean_rows(rows)
