"""The metadata table of the leaderboard's metrics.

Each :class:`MetricSpec` names a per-window metric function; the table
drives the CSV columns, the printed table's headers and formats, and sorting.

Most metrics return one value per window and the leaderboard shows their
mean. Calibration summaries are not means of per-window values: their ``fn``
returns a per-window coverage curve ``(n, n_levels)`` and their ``reduce``
turns the mean curve into the number shown. :meth:`MetricSpec.aggregate` does
either, and :mod:`toolkit.results.bootstrap` resamples both kinds the same way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from toolkit.forecast import Forecast
from toolkit.metrics.best_of_k import BEST_OF_K, DEFAULT_K, min_ade_k, min_fde_k
from toolkit.metrics.calibration import (
    CALIBRATION_SUMMARIES,
    gaussian_axis_coverage,
    gaussian_ellipse_coverage,
    sample_axis_coverage,
    sample_region_coverage,
)
from toolkit.metrics.coverage import coverage_2d, cs_x, cs_y
from toolkit.metrics.displacement import ade, fde
from toolkit.metrics.scores import (
    crps_x,
    crps_y,
    energy_score,
    gaussian_nll,
    kde_clipped_share,
    kde_nll,
    mixture_nll,
    mode_count,
    mode_entropy,
    sharpness,
    std_x,
    std_y,
)
from toolkit.metrics.social import (
    col_i,
    col_i_samples,
    col_ii,
    col_ii_samples,
    jade,
    jfde,
)
from toolkit.metrics.trajectory import (
    PATH_LEVEL,
    VARIOGRAM_ORDER,
    path_coverage,
    path_energy_score,
    variogram_score,
)
from toolkit.windows import Windows

__all__ = [
    "MetricSpec", "METRICS", "HEADLINE_KEYS", "HEADLINE_BY_PROTOCOL", "CS_NOMINAL", "SCENE_METRICS",
    "LEADERBOARD_METRICS", "SCENE_VIEW_KEYS", "metric_keys", "metric_spec", "apply_metrics", "scene_metric_values",
    "view_keys", "ROW_SUMMARIES", "ROLLING_WINDOWS", "COLUMN_METRICS",
]

#: Percentage of a Gaussian's mass within 2 sigma of its mean along one axis: the ideal CS_x and CS_y.
CS_NOMINAL = 100.0 * 0.9544997361036416


@dataclass(frozen=True)
class MetricSpec:
    """One leaderboard metric.

    Parameters
    ----------
    key : str
        CSV column, and the metric's name in every table, report and legend.
    display : str
        Human-readable name (figure axes, legends of reports).
    unit : str
    higher_is_better : bool or None
        ``None`` where neither is: best at ``target`` when it is set (e.g.
        coverage, best at its nominal level), else no better direction (e.g.
        sharpness, judged together with calibration).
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
        Shown in the default view of the leaderboard (every metric is a CSV
        column; the default view keeps to the headline ones); see :func:`view_keys`.
    summary_of : str or None
        For a row summary (:data:`ROW_SUMMARIES`): the metric whose values it
        summarises across datasets or along the test stream (``fn`` is that
        metric's); it has no per-window values of its own and no bootstrap
        interval. ``None``: a per-window metric.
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
    summary_of: str | None = None

    @property
    def direction(self) -> str | None:
        """``"lower"``, ``"higher"``, ``"target"`` (nearest :attr:`target` is best) or ``None`` (no best)."""
        if self.higher_is_better is True:
            return "higher"
        if self.higher_is_better is False:
            return "lower"
        return "target" if self.target is not None else None

    @property
    def direction_text(self) -> str:
        """The direction in words, e.g. ``"lower is better"`` or ``"best at 95"``."""
        if self.direction == "target":
            return f"best at {self.target:g}"
        return {"lower": "lower is better", "higher": "higher is better"}.get(self.direction or "", "no better side")

    @property
    def label(self) -> str:
        """The display name with its unit, for axes: ``"ADE (m)"``."""
        return f"{self.display} ({self.unit})" if self.unit else self.display

    def badness(self, value: float | None) -> float | None:
        """A number that is smaller for better values (for ranking); ``None`` when there is no better side.

        ``lower``: the value; ``higher``: its negative; ``target``: the distance to the target.
        Missing and non-finite values rank last (``inf``).
        """
        if self.direction is None:
            return None
        if value is None or not np.isfinite(value):
            return float("inf")
        if self.direction == "lower":
            return float(value)
        if self.direction == "higher":
            return -float(value)
        return abs(float(value) - float(self.target))

    def is_better(self, value: float, other: float) -> bool | None:
        """Whether ``value`` is strictly better than ``other``; ``None`` when the metric has no better side."""
        a, b = self.badness(value), self.badness(other)
        return None if a is None or b is None else a < b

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
                    f"{summary}_{curve_key}", f"{display} {curve_display}", "", None if signed else False, True,
                    curve_fn, "{:+.3f}" if signed else "{:.3f}", 0.0, reduce, f"{text} of {curve_text}",
                    printed=(summary, curve_key) == ("mace", "2d"),
                )
            )
    return specs


def _best_of_k_specs() -> list[MetricSpec]:
    """``min_ade_K`` and ``min_fde_K`` for each ``K`` of :data:`BEST_OF_K` (only ``K = DEFAULT_K`` is printed),
    and ``min_fde_ind_K`` for ``K = DEFAULT_K`` (not printed)."""
    specs = []
    for k in BEST_OF_K:
        shown = k == DEFAULT_K
        specs.append(MetricSpec(f"min_ade_{k}", f"minADE{k}", "m", False, True, partial(min_ade_k, k=k), "{:.3f}",
                                description=f"best-of-{k} ADE (best of the first {k} sample paths by ADE)",
                                printed=shown))
        specs.append(MetricSpec(f"min_fde_{k}", f"minFDE{k}", "m", False, True, partial(min_fde_k, k=k), "{:.3f}",
                                description=f"FDE of the best-of-{k} sample path (chosen by ADE)", printed=shown))
    specs.append(MetricSpec(
        f"min_fde_ind_{DEFAULT_K}", f"minFDE{DEFAULT_K} (independent)", "m", False, True,
        partial(min_fde_k, k=DEFAULT_K, selection="independent"), "{:.3f}",
        description=f"best-of-{DEFAULT_K} FDE with the path chosen by its FDE alone (independently of "
                    f"min_ade_{DEFAULT_K}, as Social-GAN's and the constant-velocity paper's code)",
        printed=False))
    return specs


_pct = lambda fn: lambda f, w: 100.0 * fn(f, w)  # noqa: E731

METRICS: list[MetricSpec] = [
    MetricSpec("ade", "ADE", "m", False, False, ade, description="average displacement error of the mean path"),
    MetricSpec("fde", "FDE", "m", False, False, fde, description="final displacement error of the mean path"),
    MetricSpec("cs_x", "CS_x", "%", None, True, cs_x, "{:.1f}", CS_NOMINAL,
               description="confidence score: steps with the truth within 2 sigma along x", printed=False),
    MetricSpec("cs_y", "CS_y", "%", None, True, cs_y, "{:.1f}", CS_NOMINAL,
               description="confidence score: steps with the truth within 2 sigma along y", printed=False),
    MetricSpec(
        "coverage_95", "95 % coverage", "%", None, True, lambda f, t: 100.0 * coverage_2d(f, t, 0.95), "{:.1f}",
        95.0, description="steps with the truth inside the 95 % Gaussian ellipse",
    ),
    MetricSpec("nll", "NLL", "nats", False, True, gaussian_nll, "{:.3f}",
               description="bivariate Gaussian negative log-likelihood, mean over steps"),
    MetricSpec("kde_nll", "KDE-NLL", "nats", False, True, kde_nll, "{:.3f}",
               description="KDE negative log-likelihood of the samples (log-density clipped at -20)",
               printed=False),
    MetricSpec("kde_clipped", "KDE-NLL clipped steps", "%", None, True, _pct(kde_clipped_share), "{:.1f}", 0.0,
               description="percentage of steps whose KDE log-density is clipped at -20 in kde_nll", printed=False),
    MetricSpec("mixture_nll", "mixture NLL", "nats", False, True, mixture_nll, "{:.3f}",
               description="negative log-likelihood under the forecast's exact density per step (a mixture "
                           "forecast's Gaussian mixture, a Gaussian forecast's Gaussian; empty for samples alone)",
               printed=False),
    MetricSpec("modes", "modes", "", None, True, mode_count, "{:.2f}",
               description="mixture components of weight >= 1 % (1 for a Gaussian; empty for samples alone)",
               printed=False),
    MetricSpec("mode_entropy", "mode-weight entropy", "nats", None, True, mode_entropy, "{:.3f}",
               description="entropy of the mixture weights (0 for a Gaussian, log K for K equal weights)",
               printed=False),
    MetricSpec("energy", "energy score", "m", False, True, energy_score, "{:.3f}",
               description="energy score of the position per step (multivariate CRPS)"),
    MetricSpec("crps_x", "CRPS_x", "m", False, True, crps_x, "{:.3f}", description="CRPS along x", printed=False),
    MetricSpec("crps_y", "CRPS_y", "m", False, True, crps_y, "{:.3f}", description="CRPS along y", printed=False),
    MetricSpec("sharpness", "sharpness", "m²", None, True, sharpness, "{:.4f}",
               description="mean sqrt(det cov) per step", printed=False),
    MetricSpec("std_x", "std_x", "m", None, True, std_x, "{:.3f}", description="mean standard deviation along x",
               printed=False),
    MetricSpec("std_y", "std_y", "m", None, True, std_y, "{:.3f}", description="mean standard deviation along y",
               printed=False),
    *_best_of_k_specs(),
    MetricSpec("coverage_path_95", "95 % path coverage", "%", None, True,
               lambda f, t: 100.0 * path_coverage(f, t, PATH_LEVEL),
               "{:.1f}", 100.0 * PATH_LEVEL,
               description="percentage of windows whose whole future path lies in the 95 % region (Gaussian: "
                           "Mahalanobis over the path vs chi-square with 2 horizon dof; samples: distance-ranked)"),
    MetricSpec("energy_path", "path energy score", "m", False, True, path_energy_score, "{:.3f}",
               description="energy score of the whole path (2 horizon components)"),
    MetricSpec("variogram", f"VS{VARIOGRAM_ORDER:g}", "m", False, True, variogram_score, "{:.3f}",
               description=f"variogram score of order {VARIOGRAM_ORDER:g} over the path's 2 horizon components",
               printed=False),
    *_calibration_specs(),
]

#: Scene metrics (:mod:`toolkit.metrics.social`): ``fn(forecast, windows)`` takes the test
#: :class:`~toolkit.windows.Windows` (futures, neighbours, scene ids) as its truth, so they apply
#: only when the test windows carry neighbours; the rest of the spec reads as for :data:`METRICS`.
SCENE_METRICS: list[MetricSpec] = [
    MetricSpec("col_ii", "Col-II", "%", False, False, _pct(col_ii), "{:.2f}", 0.0,
               description="mean path collides with a neighbour's true future (Trajnet++ Col-II)"),
    MetricSpec("col_i", "Col-I", "%", False, False, _pct(col_i), "{:.2f}", 0.0,
               description="mean path collides with a forecast neighbour's mean path (Trajnet++ Col-I)"),
    MetricSpec("col_ii_samples", "sCol-II", "%", False, True, _pct(col_ii_samples), "{:.2f}", 0.0,
               description=f"share of {DEFAULT_K} sampled paths colliding with a neighbour's true future"),
    MetricSpec("col_i_samples", "sCol-I", "%", False, True, _pct(col_i_samples), "{:.2f}", 0.0,
               description=f"share of {DEFAULT_K} sample indices at which primary and a forecast neighbour collide"),
    MetricSpec(f"jade_{DEFAULT_K}", f"JADE{DEFAULT_K}", "m", False, True, jade, "{:.3f}",
               description=f"joint best-of-{DEFAULT_K} ADE: scene-mean ADE minimised over a shared sample index"),
    MetricSpec(f"jfde_{DEFAULT_K}", f"JFDE{DEFAULT_K}", "m", False, True, jfde, "{:.3f}",
               description=f"scene-mean FDE of the joint best-of-{DEFAULT_K} sample (chosen by JADE)"),
]


#: Every metric of the leaderboard, in column order: the trajectory metrics, then the scene metrics
#: (empty for windows without neighbours). CSV columns, records, aggregation and views follow it.
LEADERBOARD_METRICS: list[MetricSpec] = [*METRICS, *SCENE_METRICS]


#: Consecutive test windows (in time order) of each value of the rolling coverage
#: (:mod:`toolkit.results.shift`): ACI's default number of known scores
#: (:data:`toolkit.predictors.online.DEFAULT_WINDOW`), i.e. the span over which ``+aci`` replaces its
#: calibration scores by test scores, and enough windows for a 95 % coverage to be read to about
#: +-2 points (binomial standard error over 100 independent windows: 2.2 points), so that a dip of
#: 5 points is not noise; ETH under LOO has 181 test windows, so 82 positions.
ROLLING_WINDOWS = 100

#: Columns of a leaderboard row that summarise a metric beyond a mean over windows: across datasets
#: (the worst dataset) and along the test stream in time order (rolling coverage). Not means of
#: per-window values, so no bootstrap interval (see :mod:`toolkit.results.shift` for why) and no
#: paired differences; shown by the views like any metric (``--metrics``, ``--sort``).
_COVERAGE_95 = next(m.fn for m in METRICS if m.key == "coverage_95")
ROW_SUMMARIES: list[MetricSpec] = [
    MetricSpec("coverage_95_worst", "worst 95 % coverage", "%", None, True, _COVERAGE_95, "{:.1f}", 95.0,
               description="coverage_95 of the dataset whose coverage_95 is lowest (mean row: over its datasets; "
                           "a dataset's row: its own coverage_95)", printed=False, summary_of="coverage_95"),
    MetricSpec("coverage_95_rolling_min", "rolling 95 % coverage, min", "%", None, True, _COVERAGE_95, "{:.1f}",
               95.0, description=f"lowest coverage_95 over {ROLLING_WINDOWS} consecutive test windows in time "
                                 "order (mean row: lowest of its datasets')", printed=False,
               summary_of="coverage_95"),
    MetricSpec("coverage_95_rolling_max", "rolling 95 % coverage, max", "%", None, True, _COVERAGE_95, "{:.1f}",
               95.0, description=f"highest coverage_95 over {ROLLING_WINDOWS} consecutive test windows in time "
                                 "order (mean row: highest of its datasets')", printed=False,
               summary_of="coverage_95"),
]

#: Every metric column of the leaderboard: :data:`LEADERBOARD_METRICS`, then :data:`ROW_SUMMARIES`.
COLUMN_METRICS: list[MetricSpec] = [*LEADERBOARD_METRICS, *ROW_SUMMARIES]


#: The metrics ``compare --baseline`` reports paired differences on.
HEADLINE_KEYS = [
    "ade", "fde", "coverage_95", "nll", "kde_nll", "energy", "mace_2d", "mace_sample_2d",
    f"min_ade_{DEFAULT_K}", f"min_fde_{DEFAULT_K}", "col_ii", f"jade_{DEFAULT_K}",
]


#: The default view of the leaderboard per protocol (one table of at most 100 columns): errors, then
#: calibration and proper scores; the paper's split is shown with the paper's metrics first.
HEADLINE_BY_PROTOCOL: dict[str, list[str]] = {
    "within": ["ade", "fde", "coverage_95", "nll", "energy", "mace_2d"],
    "loo": ["ade", "fde", "coverage_95", "nll", "energy", "mace_2d"],
    "random": ["ade", "fde", "cs_x", "cs_y", "coverage_95", "nll"],
}


#: The scene metrics of the default view, after the headline metrics (a table of their own when the
#: two do not fit one); left out of a view whose rows have none of them (windows without neighbours).
SCENE_VIEW_KEYS = ["col_ii", "col_i", f"jade_{DEFAULT_K}", f"jfde_{DEFAULT_K}"]


def view_keys(protocol: str | None = None) -> list[str]:
    """The metrics of the default view of a leaderboard under ``protocol``, in table order.

    Parameters
    ----------
    protocol : str, optional
        ``within``, ``loo``, ``random``; protocols without an entry in
        :data:`HEADLINE_BY_PROTOCOL` (and ``None``) show the ``printed`` metrics.
        :data:`SCENE_VIEW_KEYS` follow in a view whose rows have them.
    """
    if protocol in HEADLINE_BY_PROTOCOL:
        return list(HEADLINE_BY_PROTOCOL[protocol])
    return [m.key for m in METRICS if m.printed]


def metric_keys() -> list[str]:
    """CSV column names of the metrics (:data:`LEADERBOARD_METRICS`), in table order."""
    return [m.key for m in LEADERBOARD_METRICS]


def metric_spec(key: str) -> MetricSpec:
    """The spec of a leaderboard metric key, scene metrics and row summaries included (``KeyError`` when unknown)."""
    for m in COLUMN_METRICS:
        if m.key == key:
            return m
    raise KeyError(key)



def apply_metrics(specs: list[MetricSpec], forecast: Forecast, target: object) -> dict[str, np.ndarray | None]:
    """Per-window values of each metric of ``specs``: ``spec.fn(forecast, target)`` as float arrays.

    Parameters
    ----------
    specs : list of MetricSpec
    forecast : Forecast
    target : ndarray or Windows
        What the metrics compare the forecast with: the truth ``(n, horizon, 2)``
        for :data:`METRICS`, the test windows for :data:`SCENE_METRICS`.

    Returns
    -------
    dict
        Metric key to ``(n,)`` values; ``None`` for probabilistic metrics of a
        deterministic forecast, and where a metric's ``fn`` returns ``None``
        (a forecast without what it needs, e.g. ``mixture_nll`` of samples alone).
    """
    out: dict[str, np.ndarray | None] = {}
    for spec in specs:
        if spec.probabilistic and not forecast.is_probabilistic:
            out[spec.key] = None
        else:
            values = spec.fn(forecast, target)
            out[spec.key] = None if values is None else np.asarray(values, dtype=np.float64)
    return out


def scene_metric_values(forecast: Forecast, windows: Windows) -> dict[str, np.ndarray | None]:
    """Per-window values of every metric of :data:`SCENE_METRICS`.

    Parameters
    ----------
    forecast : Forecast
        ``(n, horizon, 2)`` mean, optional cov/samples.
    windows : Windows
        The ``n`` test windows with futures and neighbours.

    Returns
    -------
    dict
        Metric key to ``(n,)`` values; ``None`` for probabilistic metrics of a
        deterministic forecast.
    """
    return apply_metrics(SCENE_METRICS, forecast, windows)
