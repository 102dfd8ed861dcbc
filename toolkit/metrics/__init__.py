"""Metrics: pure functions ``metric(forecast, truth) -> per-window values``.

One module per family: :mod:`~toolkit.metrics.displacement` (displacement
errors), :mod:`~toolkit.metrics.coverage` (the paper's confidence scores and
coverage), :mod:`~toolkit.metrics.calibration` (coverage curves at nominal
levels and their summaries), :mod:`~toolkit.metrics.scores` (proper scores
and sharpness), :mod:`~toolkit.metrics.best_of_k` (best-of-K errors),
:mod:`~toolkit.metrics.trajectory` (whole-path coverage and scores, the
multivariate rank histogram), :mod:`~toolkit.metrics.social` (collisions and
joint errors over a scene, scored against the test windows) and
:mod:`~toolkit.metrics.categories` (Trajnet++ trajectory categories,
difficulty tiers, strata).

The families stand on an engine floor and never import each other:
:mod:`~toolkit.metrics._checks` (truth shape, covariance, nominal levels),
:mod:`~toolkit.metrics._sampling` (sample counts and seeds, chunked draws,
the one pass of sample statistics every sample-view metric shares) and
:mod:`~toolkit.metrics._kde` (batched Gaussian kernel density estimates),
with the 2x2 Gaussian algebra in :mod:`toolkit.gaussian` below them.

Above the families, :mod:`~toolkit.metrics.steps` gives the per-step curves
and :mod:`~toolkit.metrics.table` holds the metadata table that drives CSV
headers, printed tables and sorting.
"""

from toolkit.metrics.best_of_k import (
    BEST_OF_K,
    DEFAULT_K,
    best_of_k,
    min_ade_k,
    min_fde_k,
)
from toolkit.metrics.calibration import (
    NOMINAL_LEVELS,
    axis_pit,
    ellipse_pit,
    expected_coverage_curve,
    gaussian_axis_coverage,
    gaussian_ellipse_coverage,
    mean_absolute_calibration_error,
    miscalibration_area,
    rms_calibration_error,
    sample_axis_coverage,
    sample_region_coverage,
    signed_calibration_error,
)
from toolkit.metrics.coverage import confidence_score, coverage_2d, cs_x, cs_y
from toolkit.metrics.displacement import ade, displacement, fde
from toolkit.metrics.scores import (
    KDE_SAMPLES,
    crps_gaussian,
    crps_x,
    crps_y,
    energy_score,
    gaussian_kde_logpdf,
    gaussian_nll,
    kde_nll,
    mixture_nll,
    mode_count,
    mode_entropy,
    sharpness,
    std_x,
    std_y,
)
from toolkit.metrics.social import (
    PERSON_RADIUS,
    col_i,
    col_i_samples,
    col_ii,
    col_ii_samples,
    jade,
    jfde,
    joint_errors,
    scene_index,
)
from toolkit.metrics.steps import STEP_CURVES, step_curves
from toolkit.metrics.table import (
    HEADLINE_KEYS,
    LEADERBOARD_METRICS,
    METRICS,
    SCENE_METRICS,
    MetricSpec,
    metric_keys,
    scene_metric_values,
)
from toolkit.metrics.trajectory import (
    multivariate_rank_histogram,
    multivariate_ranks,
    path_coverage,
    path_energy_score,
    path_mahalanobis_sq,
    variogram_score,
)

__all__ = [
    "ade",
    "fde",
    "displacement",
    "confidence_score",
    "cs_x",
    "cs_y",
    "coverage_2d",
    "NOMINAL_LEVELS",
    "axis_pit",
    "ellipse_pit",
    "gaussian_axis_coverage",
    "gaussian_ellipse_coverage",
    "sample_axis_coverage",
    "sample_region_coverage",
    "expected_coverage_curve",
    "mean_absolute_calibration_error",
    "rms_calibration_error",
    "miscalibration_area",
    "signed_calibration_error",
    "KDE_SAMPLES",
    "gaussian_nll",
    "kde_nll",
    "mixture_nll",
    "mode_count",
    "mode_entropy",
    "gaussian_kde_logpdf",
    "energy_score",
    "crps_gaussian",
    "crps_x",
    "crps_y",
    "sharpness",
    "std_x",
    "std_y",
    "DEFAULT_K",
    "BEST_OF_K",
    "best_of_k",
    "min_ade_k",
    "min_fde_k",
    "path_mahalanobis_sq",
    "path_coverage",
    "path_energy_score",
    "variogram_score",
    "multivariate_ranks",
    "multivariate_rank_histogram",
    "STEP_CURVES",
    "step_curves",
    "PERSON_RADIUS",
    "col_i",
    "col_ii",
    "col_i_samples",
    "col_ii_samples",
    "scene_index",
    "joint_errors",
    "jade",
    "jfde",
    "METRICS",
    "SCENE_METRICS",
    "LEADERBOARD_METRICS",
    "scene_metric_values",
    "HEADLINE_KEYS",
    "MetricSpec",
    "metric_keys",
]
