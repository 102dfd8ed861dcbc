"""The metadata table of the leaderboard's metrics.

Each :class:`MetricSpec` names a per-window metric function; the table
drives the CSV columns, the printed table's headers and formats, and sorting.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from toolkit.forecast import Forecast
from toolkit.metrics.coverage import coverage_2d, cs_x, cs_y
from toolkit.metrics.errors import ade, fde

__all__ = ["MetricSpec", "METRICS", "metric_keys", "metric_spec"]


@dataclass(frozen=True)
class MetricSpec:
    """One leaderboard metric.

    Parameters
    ----------
    key : str
        CSV column.
    display : str
        Header in printed tables.
    unit : str
    higher_is_better : bool or None
        ``None`` where neither is (e.g. coverage, best at its nominal level).
    probabilistic : bool
        Needs a covariance or samples; empty for deterministic forecasts.
    fn : callable
        ``fn(forecast, truth) -> ndarray (n,)`` per-window values.
    fmt : str
        Format of printed values.
    target : float or None
        Ideal value, where there is one (e.g. 95 for ``coverage_95`` in percent).
    """

    key: str
    display: str
    unit: str
    higher_is_better: bool | None
    probabilistic: bool
    fn: Callable[[Forecast, np.ndarray], np.ndarray]
    fmt: str = "{:.3f}"
    target: float | None = None


METRICS: list[MetricSpec] = [
    MetricSpec("ade", "ADE", "m", False, False, ade),
    MetricSpec("fde", "FDE", "m", False, False, fde),
    MetricSpec("cs_x", "CS_x", "%", True, True, cs_x, "{:.1f}"),
    MetricSpec("cs_y", "CS_y", "%", True, True, cs_y, "{:.1f}"),
    MetricSpec(
        "coverage_95", "Cov95", "%", None, True, lambda f, t: 100.0 * coverage_2d(f, t, 0.95), "{:.1f}", 95.0
    ),
]


def metric_keys() -> list[str]:
    """CSV column names of the metrics, in table order."""
    return [m.key for m in METRICS]


def metric_spec(key: str) -> MetricSpec:
    """The spec of a metric key (``KeyError`` when unknown)."""
    for m in METRICS:
        if m.key == key:
            return m
    raise KeyError(key)
