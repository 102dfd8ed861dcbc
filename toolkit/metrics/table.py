"""The metadata table of the leaderboard's metrics.

Each :class:`MetricSpec` names a per-window metric function; the table
drives the CSV columns, the printed table's headers and formats, and sorting.

Most metrics return one value per window and the leaderboard shows their
mean. Calibration summaries are not means of per-window values: their ``fn``
returns a per-window coverage curve ``(n, n_levels)`` and their ``reduce``
turns the mean curve into the number shown. :meth:`MetricSpec.aggregate` does
either, and :mod:`toolkit.evaluation.bootstrap` resamples both kinds the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from toolkit.forecast import Forecast
from functools import partial

from toolkit.metrics.best_of_k import BEST_OF_K, DEFAULT_K, min_ade_k, min_fde_k
from toolkit.metrics.calibration import (
    CALIBRATION_SUMMARIES,
    gaussian_axis_coverage,
    gaussian_ellipse_coverage,
    sample_axis_coverage,
    sample_region_coverage,
)
from toolkit.metrics.coverage import coverage_2d, cs_x, cs_y
from toolkit.metrics.errors import ade, fde
from toolkit.metrics.trajectory import PATH_LEVEL, VARIOGRAM_ORDER, path_coverage, path_energy_score, variogram_score
from toolkit.metrics.scores import (
    crps_x,
    crps_y,
    energy_score,
    gaussian_nll,
    kde_nll,
    sharpness,
    std_x,
    std_y,
)

__all__ = ["MetricSpec", "METRICS", "HEADLINE_KEYS", "metric_keys", "metric_spec"]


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
    reduce : callable or None
        For metrics that are not means of per-window values: ``fn`` returns
        per-window arrays ``(n, ...)`` and ``reduce`` maps their mean over
        windows ``(..., *shape)`` to the metric ``(...)`` (vectorised over
        leading axes, for the bootstrap). ``None``: the metric is the mean of
        ``fn``'s ``(n,)`` values.
    description : str
        One line for documentation and ``--help`` listings.
    printed : bool
        Shown in the printed table (every metric is a CSV column; the terminal
        table keeps to the headline ones).
    """

    key: str
    display: str
    unit: str
    higher_is_better: bool | None
    probabilistic: bool
    fn: Callable[[Forecast, np.ndarray], np.ndarray]
    fmt: str = "{:.3f}"
    target: float | None = None
    reduce: Callable[[np.ndarray], np.ndarray] | None = None
    description: str = ""
    printed: bool = True

    def aggregate(self, values: np.ndarray) -> float:
        """The metric over windows from per-window values.

        Parameters
        ----------
        values : ndarray, shape (n,) or (n, ...)
            What ``fn`` returned.

        Returns
        -------
        float
            The mean over windows (then ``reduce`` where set); NaN for zero windows.
        """
        v = np.asarray(values, dtype=np.float64)
        if v.shape[0] == 0:
            return float("nan")
        mean = v.mean(axis=0)
        return float(self.reduce(mean)) if self.reduce is not None else float(mean)


_CURVES = [
    ("axis", "ax", gaussian_axis_coverage, "central Gaussian intervals per axis"),
    ("2d", "2D", gaussian_ellipse_coverage, "Gaussian ellipses (chi-square, 2 dof)"),
    ("sample_axis", "sAx", sample_axis_coverage, "empirical sample-quantile intervals per axis"),
    ("sample_2d", "sHDR", sample_region_coverage, "KDE highest-density regions of the samples"),
]
_SUMMARY_NAMES = {
    "mace": ("MACE", "mean absolute calibration error"),
    "rmsce": ("RMSCE", "root-mean-square calibration error"),
    "area": ("MisA", "miscalibration area"),
    "signed": ("SCE", "signed calibration error (> 0 under-confident, < 0 over-confident)"),
}


def _calibration_specs() -> list[MetricSpec]:
    specs = []
    for curve_key, curve_display, curve_fn, curve_text in _CURVES:
        for summary, reduce in CALIBRATION_SUMMARIES.items():
            display, text = _SUMMARY_NAMES[summary]
            signed = summary == "signed"
            specs.append(
                MetricSpec(
                    f"{summary}_{curve_key}", f"{display}_{curve_display}", "", None if signed else False, True,
                    curve_fn, "{:+.3f}" if signed else "{:.3f}", 0.0, reduce, f"{text} of {curve_text}",
                    printed=(summary, curve_key) in {("mace", "2d"), ("signed", "2d"), ("mace", "sample_2d")},
                )
            )
    return specs


def _best_of_k_specs() -> list[MetricSpec]:
    """``min_ade_K`` and ``min_fde_K`` for each ``K`` of :data:`BEST_OF_K`; only ``K = DEFAULT_K`` is printed."""
    specs = []
    for k in BEST_OF_K:
        shown = k == DEFAULT_K
        specs.append(MetricSpec(f"min_ade_{k}", f"minADE{k}", "m", False, True, partial(min_ade_k, k=k), "{:.3f}",
                                description=f"best-of-{k} ADE (best of the first {k} sample paths by ADE)",
                                printed=shown))
        specs.append(MetricSpec(f"min_fde_{k}", f"minFDE{k}", "m", False, True, partial(min_fde_k, k=k), "{:.3f}",
                                description=f"FDE of the best-of-{k} sample path (chosen by ADE)", printed=shown))
    return specs


METRICS: list[MetricSpec] = [
    MetricSpec("ade", "ADE", "m", False, False, ade),
    MetricSpec("fde", "FDE", "m", False, False, fde),
    MetricSpec("cs_x", "CS_x", "%", True, True, cs_x, "{:.1f}"),
    MetricSpec("cs_y", "CS_y", "%", True, True, cs_y, "{:.1f}"),
    MetricSpec(
        "coverage_95", "Cov95", "%", None, True, lambda f, t: 100.0 * coverage_2d(f, t, 0.95), "{:.1f}", 95.0
    ),
    MetricSpec("nll", "NLL", "nats", False, True, gaussian_nll, "{:.3f}",
               description="bivariate Gaussian negative log-likelihood, mean over steps"),
    MetricSpec("kde_nll", "KDE-NLL", "nats", False, True, kde_nll, "{:.3f}",
               description="KDE negative log-likelihood of the samples (log-density clipped at -20)"),
    MetricSpec("energy", "ES", "m", False, True, energy_score, "{:.3f}",
               description="energy score of the position per step (multivariate CRPS)"),
    MetricSpec("crps_x", "CRPS_x", "m", False, True, crps_x, "{:.3f}", description="CRPS along x", printed=False),
    MetricSpec("crps_y", "CRPS_y", "m", False, True, crps_y, "{:.3f}", description="CRPS along y", printed=False),
    MetricSpec("sharpness", "sqrtdet", "m^2", None, True, sharpness, "{:.4f}",
               description="sharpness: mean sqrt(det cov) per step"),
    MetricSpec("std_x", "std_x", "m", None, True, std_x, "{:.3f}", description="mean standard deviation along x",
               printed=False),
    MetricSpec("std_y", "std_y", "m", None, True, std_y, "{:.3f}", description="mean standard deviation along y",
               printed=False),
    *_best_of_k_specs(),
    MetricSpec("coverage_path_95", "CovPath95", "%", None, True, lambda f, t: 100.0 * path_coverage(f, t, PATH_LEVEL),
               "{:.1f}", 100.0 * PATH_LEVEL,
               description="percentage of windows whose whole future path lies in the 95 % region (Gaussian: "
                           "Mahalanobis over the path vs chi-square with 2 horizon dof; samples: distance-ranked)"),
    MetricSpec("energy_path", "ES_path", "m", False, True, path_energy_score, "{:.3f}",
               description="energy score of the whole path (2 horizon components)"),
    MetricSpec("variogram", f"VS{VARIOGRAM_ORDER:g}", "m", False, True, variogram_score, "{:.3f}",
               description=f"variogram score of order {VARIOGRAM_ORDER:g} over the path's 2 horizon components",
               printed=False),
    *_calibration_specs(),
]

#: The metrics ``compare --baseline`` reports paired differences on.
HEADLINE_KEYS = [
    "ade", "fde", "coverage_95", "nll", "kde_nll", "energy", "mace_2d", "mace_sample_2d",
    f"min_ade_{DEFAULT_K}", f"min_fde_{DEFAULT_K}",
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
