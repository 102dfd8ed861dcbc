"""Metrics: pure functions ``metric(forecast, truth) -> per-window values``.

One module per family: :mod:`~toolkit.metrics.errors` (displacement
errors), :mod:`~toolkit.metrics.coverage` (confidence scores and coverage).
:mod:`~toolkit.metrics.table` holds the metadata table that drives CSV
headers, printed tables and sorting.
"""

from toolkit.metrics.coverage import confidence_score, coverage_2d, cs_x, cs_y
from toolkit.metrics.errors import ade, displacement, fde
from toolkit.metrics.table import METRICS, MetricSpec, metric_keys

__all__ = [
    "ade",
    "fde",
    "displacement",
    "confidence_score",
    "cs_x",
    "cs_y",
    "coverage_2d",
    "METRICS",
    "MetricSpec",
    "metric_keys",
]
