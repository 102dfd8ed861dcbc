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


@pytest.mark.slow
def test_the_shipped_bundle_holds_every_built_in_in_every_cell_within_10_mb():
    import subprocess
    import sys

    if not SHIPPED_BUNDLE.is_file():
        pytest.fail(f"no reference bundle is shipped at {SHIPPED_BUNDLE}: make it with {REGENERATE}")
    assert SHIPPED_BUNDLE.stat().st_size <= 10e6
    bundle = read_bundle(SHIPPED_BUNDLE)
    # the built-ins as a fresh process sees them (bench/reference.py's default): this one holds tests' plug-ins
    listed = subprocess.run([sys.executable, "-c", "from toolkit.predictors.sets import resolve_predictors; "
                             "print(','.join(resolve_predictors([])))"], capture_output=True, text=True, check=True)
    built_ins = listed.stdout.strip().split(",")
    assert len(built_ins) == 35
    assert sorted(bundle.predictors) == sorted(built_ins), f"make it again with {REGENERATE}"
    grid = {"loo": ["eth", "hotel", "univ", "zara1", "zara2"], "within": ["eth", "zara1", "zara2"]}
    cells = {(c.row.labels["protocol"], c.row.labels["dataset"], c.row.labels["predictor"]) for c in bundle.cells}
    assert cells == {(p, d, n) for p, datasets in grid.items() for d in datasets for n in built_ins}
    assert all(c.row.facts.get("status") == "ok" for c in bundle.cells)
    assert bundle.manifest["recipe"]["name"] == "paper" and bundle.manifest["run"]["threads_per_worker"] == 1
    assert bundle.manifest["run"]["aggregate_blas_threads"] >= 1


@pytest.mark.slow
def test_a_cell_is_checked_with_the_blas_threads_its_bundle_was_aggregated_with(monkeypatch):
    """The bootstrap's matrix products round differently with another count of BLAS threads: ``--check`` aggregates
    with the count of the process that made the bundle, and gives this process its own count back."""
    import copy
    import dataclasses

    from threadpoolctl import threadpool_limits

    import bench.reference as ref

    shipped = read_bundle(SHIPPED_BUNDLE)
    seen: list[int] = []

    class Stop(Exception):
        pass

    def run_grid(*args, **kwargs):
        seen.append(ref.blas_threads())
        raise Stop

    monkeypatch.setattr(ref, "run_grid", run_grid)
    with threadpool_limits(limits=2, user_api="blas"):
        for recorded, expected in [(1, 1), (None, 2)]:
            manifest = copy.deepcopy(shipped.manifest)
            manifest["run"].pop("aggregate_blas_threads", None)
            if recorded is not None:
                manifest["run"]["aggregate_blas_threads"] = recorded
            monkeypatch.setattr(ref, "read_bundle", lambda path, m=manifest: dataclasses.replace(shipped, manifest=m))
            with pytest.raises(Stop):
                ref.check_cell(SHIPPED_BUNDLE, "loo:eth:cv")
            assert seen[-1] == expected
            assert ref.blas_threads() == 2
        with pytest.raises(Stop):  # the count asked for wins over the manifest's
            ref.check_cell(SHIPPED_BUNDLE, "loo:eth:cv", aggregate_threads=1)
        assert seen[-1] == 1 and ref.blas_threads() == 2


@pytest.mark.parametrize("count", ["0", "-2"])
def test_a_blas_thread_count_below_one_is_refused_in_one_line(count, capsys):
    import bench.reference as ref

    with pytest.raises(SystemExit) as exc:
        ref.main(["--check", "loo:eth:cv", "--aggregate-blas-threads", count])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith(f"--aggregate-blas-threads must be >= 1, got {count}")
