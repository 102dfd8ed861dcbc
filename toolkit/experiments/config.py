"""What a comparison runs: :class:`CompareConfig`, the typed configuration of ``compare``, ``sweep``,
``reproduce``, ``export-windows`` and ``score``.

It sits below the modules that read it (:mod:`~toolkit.experiments.dataset_choices`,
:mod:`~toolkit.experiments.prediction_jobs`, :mod:`~toolkit.experiments.compare`),
so that each takes it by its type; :mod:`toolkit.experiments.compare`
re-exports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.choices import DEFAULT_WINDOW_RULE, WINDOW_RULES
from toolkit.errors import ConfigError

__all__ = ["CompareConfig"]


@dataclass
class CompareConfig:
    """What ``compare`` runs.

    Parameters
    ----------
    datasets : list of str
        Built-in scenes, registered datasets, or paths of files, folders and
        ``.toml`` dataset cards (see :mod:`toolkit.experiments.dataset_choices`).
    predictors : list of str
        Registered names and named sets (:mod:`toolkit.predictors.sets`: ``paper``, ``core``, ...,
        ``all``); empty means every registered predictor.
    protocol : str
        ``within``, ``loo``, ``random``, or ``card`` (dataset cards with a ``[split]``).
    obs_len, pred_len, stride : int
    seeds : list of int
        Stochastic jobs repeat per seed; predictors declaring ``stochastic = False``
        (see :class:`~toolkit.predictors.base.Capabilities`) run once (with the
        first seed) unless the protocol itself is seeded.
    data_dir : str or Path, optional
    quick : bool
        Small budgets (each predictor's ``quick_params``).
    overrides : dict
        Hyper-parameters passed to every predictor that accepts them.
    plugins : list of str
        Modules or files registering predictors; imported in every worker.
    tags : dict
        Labels added to every row (and the job keys).
    predictions : dict
        Prediction files to score beside the predictors, name to path (see
        :mod:`toolkit.experiments.prediction_jobs`); with them, an empty
        ``predictors`` means none.
    dt : float, optional
        Window step (s); ``None``: a dataset card's, else 0.4 (the ETH/UCY step).
    fps : float, optional
        Frames per second of the frame numbers in datasets of one's own.
    windows : str
        The window rule of ``loo`` on the built-in scenes: ``sgan`` (default),
        ``trajectron`` or ``cvm`` (:mod:`toolkit.data.protocols`); any other
        than ``sgan`` is also the tag ``windows`` of every row.
    columns : dict
        CSV column mapping of datasets of one's own, our name (``frame``,
        ``agent_id``, ``x``, ``y``, ``t``) to the file's header name; it
        replaces a card's ``[columns]``.
    """

    datasets: list[str] = field(default_factory=lambda: ["eth", "zara1", "zara2"])
    predictors: list[str] = field(default_factory=list)
    protocol: str = "within"
    obs_len: int = 8
    pred_len: int = 12
    stride: int = 1
    seeds: list[int] = field(default_factory=lambda: [0])
    data_dir: str | Path | None = None
    quick: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)
    plugins: list[str] = field(default_factory=list)
    tags: dict[str, Any] = field(default_factory=dict)
    predictions: dict[str, str] = field(default_factory=dict)
    dt: float | None = None
    fps: float | None = None
    windows: str = DEFAULT_WINDOW_RULE
    columns: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.protocol = str(self.protocol).strip().lower()  # protocols are named case-insensitively
        self.windows = str(self.windows).strip().lower()
        if self.windows not in WINDOW_RULES:
            raise ConfigError(f"unknown window rule {self.windows!r}; known: {', '.join(WINDOW_RULES)}")
        if self.windows != DEFAULT_WINDOW_RULE and self.protocol != "loo":
            raise ConfigError(f"--windows {self.windows} applies to the loo protocol, not to {self.protocol!r}")
        if self.windows != DEFAULT_WINDOW_RULE:  # rows of another window rule say so (a leaderboard column)
            self.tags = {**self.tags, "windows": self.windows}
        for option, value, unit in (("--dt", self.dt, " of seconds"), ("--fps", self.fps, " of frames per second")):
            # before any work, naming the option (not the first data file read on that clock); NaN fails "> 0"
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not (math.isfinite(value) and value > 0)):
                raise ConfigError(f"{option} must be a positive finite number{unit}, got {value!r}")
