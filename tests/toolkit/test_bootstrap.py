"""Bootstrap intervals over pedestrians (toolkit.results.bootstrap)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.errors import ConfigError
from toolkit.metrics.calibration import mean_absolute_calibration_error
from toolkit.results.aggregate import AggregateOptions
from toolkit.results.bootstrap import (
    PairedDifference,
    bootstrap_interval,
    bootstrap_replicates,
    check_resamples,
    group_codes,
    mean_over_parts_interval,
    min_resamples,
    paired_difference,
    percentile_interval,
    resample_counts,
)


def loop_replicates(values, groups, n_resamples, seed):
    """Reference: draw the groups of each resample one by one and average their windows."""
    codes, n_groups = group_codes(groups)
    counts = resample_counts(n_groups, n_resamples, seed)
    out = []
    for row in counts:
        drawn = []
        for g in range(n_groups):
            drawn += [v for v, c in zip(values, codes) if c == g] * int(row[g])
        out.append(np.mean(drawn, axis=0))
    return np.array(out)


def test_group_codes_and_counts():
    codes, n = group_codes(np.array(["b", "a", "b", "c"]))
    assert n == 3 and codes.tolist() == [1, 0, 1, 2]
    counts = resample_counts(3, 50, seed=0)
    assert counts.shape == (50, 3)
    np.testing.assert_array_equal(counts.sum(axis=1), 3)  # as many draws as groups


def test_replicates_match_a_loop_with_unequal_groups():
    rng = np.random.default_rng(0)
    sizes = [1, 1, 2, 40, 3, 1, 12]
    groups = np.concatenate([[f"ped{i}"] * s for i, s in enumerate(sizes)])
    values = rng.normal(size=groups.size) + np.repeat(rng.normal(size=len(sizes)) * 3, sizes)
    reps = bootstrap_replicates(values, groups, n_resamples=30, seed=4)
    np.testing.assert_allclose(reps, loop_replicates(values, groups, 30, 4))
    # curves (n, L) resample row-wise the same way
    curves = rng.uniform(size=(groups.size, 3))
    np.testing.assert_allclose(bootstrap_replicates(curves, groups, 20, 1), loop_replicates(curves, groups, 20, 1))


def test_interval_is_seeded_and_contains_the_mean():
    rng = np.random.default_rng(1)
    groups = np.repeat(np.arange(60).astype(str), rng.integers(1, 30, size=60))
    values = rng.normal(size=groups.size)
    lo, hi = bootstrap_interval(values, groups, n_resamples=500, seed=3)
    assert lo < values.mean() < hi
    assert (lo, hi) == bootstrap_interval(values, groups, n_resamples=500, seed=3)
    assert (lo, hi) != bootstrap_interval(values, groups, n_resamples=500, seed=4)
    lo90, hi90 = bootstrap_interval(values, groups, n_resamples=500, level=0.9, seed=3)
    assert lo <= lo90 and hi90 <= hi


def test_resampling_pedestrians_widens_the_interval_of_correlated_windows():
    # 40 pedestrians with 50 near-identical windows each: the information is 40 values, not 2000
    rng = np.random.default_rng(2)
    groups = np.repeat(np.arange(40).astype(str), 50)
    values = np.repeat(rng.normal(size=40), 50) + 0.01 * rng.normal(size=2000)
    lo, hi = bootstrap_interval(values, groups, n_resamples=1000, seed=0)
    lo_w, hi_w = bootstrap_interval(values, np.arange(2000).astype(str), n_resamples=1000, seed=0)
    expected_halfwidth = 1.96 * values.reshape(40, 50).mean(axis=1).std() / np.sqrt(40)
    assert (hi - lo) / 2 == pytest.approx(expected_halfwidth, rel=0.15)
    assert (hi - lo) > 3 * (hi_w - lo_w)


def test_interval_covers_the_true_mean_about_95_percent():
    rng = np.random.default_rng(5)
    hits = 0
    trials = 200
    for _ in range(trials):
        sizes = rng.integers(1, 20, size=30)
        groups = np.repeat(np.arange(30).astype(str), sizes)
        values = np.repeat(rng.normal(size=30), sizes) + rng.normal(size=sizes.sum())
        lo, hi = bootstrap_interval(values, groups, n_resamples=300, seed=int(rng.integers(1 << 30)))
        hits += lo <= 0.0 <= hi
    assert 0.85 <= hits / trials <= 0.99


def test_edge_cases():
    lo, hi = bootstrap_interval(np.array([1.0, 3.0]), np.array(["a", "a"]))
    assert lo == hi == 2.0  # one pedestrian: nothing to resample
    assert np.isnan(bootstrap_interval(np.zeros(0), np.zeros(0, dtype=str))).all()
    with pytest.raises(ValueError, match="finite"):
        bootstrap_interval(np.array([1.0, np.nan]), np.array(["a", "b"]))
    with pytest.raises(ValueError, match="one row per group"):
        bootstrap_interval(np.ones(3), np.array(["a", "b"]))
    with pytest.raises(ValueError, match="one value per resample"):
        bootstrap_interval(np.ones((3, 2)), np.array(["a", "b", "c"]))


def test_statistic_of_the_mean_curve():
    rng = np.random.default_rng(6)
    levels = np.array([0.25, 0.5, 0.75])
    curves = rng.uniform(size=(100, 3))
    groups = np.repeat(np.arange(20).astype(str), 5)
    stat = lambda c: mean_absolute_calibration_error(c, levels)  # noqa: E731
    reps = bootstrap_replicates(curves, groups, 200, seed=0, statistic=stat)
    means = bootstrap_replicates(curves, groups, 200, seed=0)
    np.testing.assert_allclose(reps, np.abs(means - levels).mean(axis=1))
    lo, hi = bootstrap_interval(curves, groups, 200, seed=0, statistic=stat)
    assert lo <= stat(curves.mean(axis=0)) <= hi


def test_paired_difference():
    rng = np.random.default_rng(7)
    groups = np.repeat(np.arange(30).astype(str), 4)
    a = rng.normal(size=120)
    same = paired_difference(a, a, groups)
    assert same == PairedDifference(0.0, 0.0, 0.0) and not same.excludes_zero
    shifted = paired_difference(a + 0.5, a, groups)  # a constant shift: no sampling variation at all
    assert shifted.diff == pytest.approx(0.5) and shifted.lo == pytest.approx(0.5) and shifted.hi == pytest.approx(0.5)
    assert shifted.excludes_zero
    noise = rng.normal(0, 0.01, 120)
    noisy = paired_difference(a + noise - noise.mean(), a, groups)  # no difference on average
    assert not noisy.excludes_zero and noisy.lo < 0.0 < noisy.hi and noisy.diff == pytest.approx(0.0, abs=1e-12)
    # the pairing removes the shared variation: far narrower than two independent intervals
    b = a + 0.05 + rng.normal(0, 0.02, 120)
    d = paired_difference(b, a, groups, seed=1)
    lo_a, hi_a = bootstrap_interval(a, groups, seed=1)
    assert d.excludes_zero and (d.hi - d.lo) < 0.2 * (hi_a - lo_a)
    diff, lo, hi = d  # unpacks as (mean_diff, lo, hi)
    assert lo < diff < hi
    with pytest.raises(ValueError, match="equal shapes"):
        paired_difference(np.ones((120, 2)), np.ones(120), groups)


def test_mean_over_parts_interval():
    rng = np.random.default_rng(8)
    parts = []
    for shift in (0.0, 1.0, 5.0):
        groups = np.repeat(np.arange(25).astype(str), 4)
        parts.append((shift + np.repeat(rng.normal(size=25), 4), groups))
    lo, hi = mean_over_parts_interval(parts, n_resamples=500)
    mean = np.mean([v.mean() for v, _ in parts])
    assert lo < mean < hi
    # the average of three independent datasets is tighter than one of them
    lo1, hi1 = bootstrap_interval(*parts[0], n_resamples=500)
    assert (hi - lo) < (hi1 - lo1)
    # a constant part adds no width
    const = [(np.full(10, 2.0), np.arange(10).astype(str))] * 2
    assert mean_over_parts_interval(const, n_resamples=50) == (2.0, 2.0)


# ------------------------------------------------- minimum resamples, estimate
@pytest.mark.parametrize("level, least", [(0.95, 41), (0.9, 21), (0.99, 201), (0.5, 5)])
def test_the_minimum_puts_each_end_beyond_the_most_extreme_resample(level, least):
    assert min_resamples(level) == least
    alpha = (1 - level) / 2
    assert alpha * (least - 1) >= 1 - 1e-9 > alpha * (least - 2)


@pytest.mark.parametrize("n", [1, 2, 40, -1])
def test_too_few_resamples_are_refused_before_any_work(n):
    with pytest.raises(ConfigError, match=f"--bootstrap {n}|--bootstrap must be 0"):
        AggregateOptions(n_resamples=n)
    values, groups = np.arange(6.0), np.array(list("aabbcc"))
    for call in (lambda: bootstrap_interval(values, groups, n),
                 lambda: paired_difference(values, values[::-1], groups, n),
                 lambda: mean_over_parts_interval([(values, groups)], n)):
        with pytest.raises(ConfigError, match="too few resamples|must be 0"):
            call()
    check_resamples(0)
    check_resamples(41)
    AggregateOptions(n_resamples=0)


def test_bootstrap_1_is_refused_by_the_cli_when_options_are_checked(tmp_path):
    root = Path(__file__).resolve().parents[2]
    result = subprocess.run(
        [sys.executable, str(root / "cli.py"), "compare", "--datasets", "eth", "--predictors", "cv",
         "--bootstrap", "1", "--data-dir", str(tmp_path / "no-data"), "--out", str(tmp_path / "lb.csv")],
        cwd=root, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "--bootstrap 1 is too few resamples" in lines[0]  # before the data is looked for
    assert not (tmp_path / "lb.csv").exists()


def test_every_interval_contains_its_estimate():
    # a statistic smallest at the whole sample (distance of the mean from the sample's own mean): every
    # percentile interval of it lies above its estimate 0 unless widened
    rng = np.random.default_rng(0)
    values, other = rng.normal(size=8), rng.normal(size=8)
    groups = np.arange(8).astype(str)
    centre, centre_other = values.mean(), other.mean()
    for seed in range(3):
        lo, hi = bootstrap_interval(values, groups, 41, seed=seed, statistic=lambda m: np.abs(m - centre))
        assert lo == 0.0 < hi
        pd = paired_difference(values, values, groups, 41, seed=seed, statistic=lambda m: np.abs(m - centre))
        assert pd.lo <= pd.diff <= pd.hi
        lo, hi = mean_over_parts_interval([(values, groups), (other, groups)], 41, seed=seed,
                                          statistic=lambda m: np.abs(m - centre) * np.abs(m - centre_other))
        estimate = np.mean([abs(values.mean() - centre) * abs(values.mean() - centre_other),
                            abs(other.mean() - centre) * abs(other.mean() - centre_other)])
        assert lo <= estimate <= hi
    # the estimate as reported, one ulp off the bootstrap's own sum: the interval still holds it
    constant = np.full(8, 0.05467273924266276)
    reported = float(np.nextafter(constant.mean(), 1.0))
    lo, hi = bootstrap_interval(constant, groups, 41, estimate=reported)
    assert lo <= reported <= hi
    below = float(np.nextafter(constant.mean(), 0.0))
    lo, hi = bootstrap_interval(constant, groups, 41, estimate=below)
    assert lo == below and hi >= constant.mean()


def test_percentile_interval_is_cut_in_one_place_for_curves_too():
    reps = np.array([[1.0, 5.0]] * 20 + [[2.0, 6.0]] * 21)
    lo, hi = percentile_interval(reps, 0.95, np.array([0.5, 5.5]))
    np.testing.assert_array_equal(lo, [0.5, 5.0])
    np.testing.assert_array_equal(hi, [2.0, 6.0])
