"""The reference bundle shipped with the package: a cheap cell computed again, cold, gives its numbers exactly."""

from __future__ import annotations

import pytest

from bench.reference import check_cell
from toolkit.results.aggregate import SUMMED_KEYS, aggregate_jobs
from toolkit.results.reference import REGENERATE, SHIPPED_BUNDLE, read_bundle


@pytest.mark.slow
@pytest.mark.parametrize("predictor", ["cv", "kalman-cv"])
def test_a_regenerated_cheap_cell_equals_the_shipped_bundle(predictor, data_dir):
    if not SHIPPED_BUNDLE.is_file():
        pytest.fail(f"no reference bundle is shipped at {SHIPPED_BUNDLE}: make it with {REGENERATE}")
    bundle = read_bundle(SHIPPED_BUNDLE)
    assert predictor in bundle.predictors, f"the shipped bundle lacks {predictor}: make it with {REGENERATE}"
    equal, message = check_cell(SHIPPED_BUNDLE, f"loo:eth:{predictor}", backend="inline")
    assert equal, message


@pytest.mark.slow
def test_the_shipped_means_over_datasets_follow_from_its_sums():
    """The LOO rows over five scenes, formed again from the kept rows' sums, are the shipped ones (summed metrics)."""
    if not SHIPPED_BUNDLE.is_file():
        pytest.fail(f"no reference bundle is shipped at {SHIPPED_BUNDLE}: make it with {REGENERATE}")
    bundle = read_bundle(SHIPPED_BUNDLE)
    datasets, stored = next((d, r) for d, r in bundle.means if r.labels["protocol"] == "loo"
                            and r.labels["predictor"] == "kalman-cv")
    assert len(datasets) == 5
    rows, _ = aggregate_jobs([], bundle.options(), kept=bundle.rows_for("loo", datasets, exclude=set(bundle.predictors)
                                                                         - {"kalman-cv"}))
    mean = next(r for r in rows if r["dataset"] == "mean")
    for key in SUMMED_KEYS:
        m = stored.metrics[key]
        assert (mean[key], mean[f"{key}_lo"], mean[f"{key}_hi"]) == (m.value, m.lo, m.hi), key
