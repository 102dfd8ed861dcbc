"""The bootstrap shares what a leaderboard's metrics have in common, and changes no digit by it."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.metrics.calibration import mean_absolute_calibration_error
from toolkit.results import bootstrap as bs
from toolkit.results.aggregate import AggregateOptions, aggregate_jobs, baseline_rows, step_table
from toolkit.results.result import JobResult


# ----------------------------------------------------------------- the implementation before sharing, verbatim
def _old_group_sums(values, codes, n_groups):
    flat = values.reshape(values.shape[0], -1)
    order = np.argsort(codes, kind="stable")
    sizes = np.bincount(codes, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    sums = np.add.reduceat(flat[order], starts, axis=0)
    return sums, sizes.astype(np.float64)


def _old_resampled_means(values, codes, n_groups, counts):
    sums, sizes = _old_group_sums(values, codes, n_groups)
    means = (counts @ sums) / (counts @ sizes)[:, None]
    return means.reshape((counts.shape[0],) + values.shape[1:])


def _old_replicates(values, groups, n_resamples, seed, statistic=None):
    values = np.asarray(values, dtype=np.float64)
    codes, n_groups = bs.group_codes(groups)
    rng = np.random.default_rng(seed)  # the draws of resample_counts, made afresh
    counts = rng.multinomial(n_groups, np.full(n_groups, 1.0 / n_groups), size=n_resamples).astype(np.float64)
    means = _old_resampled_means(values, codes, n_groups, counts)
    return means if statistic is None else np.asarray(statistic(means), dtype=np.float64)


def _frozen(a):
    a = np.array(a)
    a.setflags(write=False)
    return a


def _grid(seed: int):
    """Small random grids: pedestrians with 1 to 9 windows, scalar metrics and shared curves, strata masks."""
    rng = np.random.default_rng(seed)
    n_peds = int(rng.integers(3, 40))
    sizes = rng.integers(1, 10, size=n_peds)
    agents = np.repeat([f"p{i:03d}" for i in rng.permutation(n_peds)], sizes)
    rng.shuffle(agents)
    n = len(agents)
    scalar = rng.lognormal(size=n) * 10 ** rng.uniform(-3, 3)
    curve = rng.uniform(size=(n, 20))
    masks = [rng.uniform(size=n) < p for p in (0.3, 0.6, 1.0)]
    return agents, scalar, curve, [m for m in masks if m.any()]


@pytest.mark.parametrize("seed", range(12))
def test_shared_intervals_equal_those_of_the_implementation_before_sharing_bit_for_bit(seed) -> None:
    agents, scalar, curve, masks = _grid(seed)
    bs.clear_memos()
    for mask in masks:
        groups, s, c = _frozen(agents[mask]), _frozen(scalar[mask]), _frozen(curve[mask])
        for boot_seed in (0, 7):
            # twice each: the second time from what the first kept
            for _ in range(2):
                got = bs.bootstrap_replicates(s, groups, 200, boot_seed)
                assert np.array_equal(got, _old_replicates(s, groups, 200, boot_seed))
                for stat in (mean_absolute_calibration_error, lambda m: m[:, 3]):
                    got = bs.bootstrap_replicates(c, groups, 200, boot_seed, stat)
                    assert np.array_equal(got, _old_replicates(c, groups, 200, boot_seed, stat))
            lo, hi = bs.bootstrap_interval(s, groups, 200, 0.95, boot_seed)
            old = _old_replicates(s, groups, 200, boot_seed)
            assert (lo, hi) == bs.percentile_interval(old, 0.95, float(np.mean(s)))
    a, b = _frozen(scalar), _frozen(scalar[::-1].copy())
    pd = bs.paired_difference(a, b, _frozen(agents), 200, 0.95, 3)
    reps = _old_replicates(a, agents, 200, 3) - _old_replicates(b, agents, 200, 3)
    assert (pd.lo, pd.hi) == bs.percentile_interval(reps, 0.95, pd.diff)


def test_only_read_only_arrays_are_kept_and_a_changed_array_is_resampled_again() -> None:
    agents, scalar, _, _ = _grid(1)
    bs.clear_memos()
    values = np.array(scalar)  # writeable: never a key
    first = bs.bootstrap_replicates(values, agents, 100, 0)
    values *= 2.0
    assert np.allclose(bs.bootstrap_replicates(values, agents, 100, 0), 2.0 * first)
    frozen = _frozen(scalar)
    view = frozen[:]  # a read-only view of a read-only array is a key too
    assert np.array_equal(bs.bootstrap_replicates(view, _frozen(agents), 100, 0), first)
    assert not bs._frozen(np.arange(3)[:2].view()) and bs._frozen(_frozen(np.arange(3))[:2])


def _jobs(seed: int) -> list[JobResult]:
    """Three predictors on two datasets, two seeds each, with strata: the leaderboard of a small grid."""
    rng = np.random.default_rng(seed)
    jobs = []
    for dataset, n_peds in (("a", 9), ("b", 14)):
        agents = np.repeat([f"{dataset}{i}" for i in range(n_peds)], rng.integers(1, 6, size=n_peds))
        n = len(agents)
        strata = {"static": rng.uniform(size=n) < 0.4}
        strata["moving"] = ~strata["static"]
        strata["interacting:group"] = rng.uniform(size=n) < 0.5
        for predictor in ("cv", "kalman-cv", "gp-time"):
            for job_seed in (0, 1):
                curve = rng.uniform(size=(n, 20))
                arrays = {"agent": agents, "w_ade": rng.lognormal(size=n), "w_fde": rng.lognormal(size=n),
                          "k_coverage": curve, "s_ade": rng.lognormal(size=(n, 12))}
                index = {"ade": "w_ade", "fde": "w_fde", "mace_2d": "k_coverage", "rmsce_2d": "k_coverage",
                         "signed_2d": "k_coverage", "area_2d": "k_coverage"}
                spec = {"dataset": dataset, "protocol": "loo", "predictor": predictor, "seed": job_seed}
                jobs.append(JobResult(f"{dataset}-{predictor}-{job_seed}", spec, "ok", arrays=arrays,
                                      facts={"n_windows": n, "dt": 0.4}, metric_arrays=index, strata=strata))
    return jobs


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_leaderboard_rows_are_those_of_the_bootstrap_without_sharing(seed, monkeypatch) -> None:
    options = AggregateOptions(n_resamples=100, seed=seed)
    sums = bs._group_sums
    calls = []
    monkeypatch.setattr(bs, "_group_sums", lambda *a: calls.append(1) or sums(*a))
    bs.clear_memos()
    rows, values = aggregate_jobs(_jobs(seed), options)
    shared = (rows, step_table(values, options), baseline_rows(values, "cv", options=options))
    n_shared = len(calls)
    # the same with every memo off: each resample computed alone, as before sharing
    monkeypatch.setattr(bs, "_frozen", lambda obj: False)
    rows, values = aggregate_jobs(_jobs(seed), options)
    alone = (rows, step_table(values, options), baseline_rows(values, "cv", options=options))
    assert n_shared < 0.7 * (len(calls) - n_shared)  # the four summaries of one curve: resampled once
    assert any(r.get("stratum") == "interacting:group" for r in shared[0])
    for got, expected in zip(shared, alone):
        assert len(got) == len(expected)
        for a, b in zip(got, expected):
            assert a.keys() == b.keys()
            for k in a:
                if k in ("created_at",):
                    continue
                same = a[k] == b[k] or (isinstance(a[k], float) and np.isnan(a[k]) and np.isnan(b[k]))
                assert same, (k, a[k], b[k])
