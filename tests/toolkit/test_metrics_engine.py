"""The engine floor of the metrics: checks, the sample engine and the KDE, and who may import whom."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.test_import_graph import import_graph
from tests.toolkit.three_windows import COV, MEAN, TRUTH
from toolkit.forecast import Forecast
from toolkit.metrics import _checks, _kde, _sampling, calibration, scores
from toolkit.metrics.best_of_k import DEFAULT_K, SELECTIONS

FAMILIES = ("displacement", "coverage", "calibration", "scores", "best_of_k", "trajectory")
ENGINE = ("toolkit.metrics._checks", "toolkit.metrics._sampling", "toolkit.metrics._kde")


@pytest.mark.slow
@pytest.mark.parametrize("family", FAMILIES)
def test_families_import_only_the_engine(family):
    deps = import_graph()[f"toolkit.metrics.{family}"]
    allowed = set(ENGINE) | {"toolkit.gaussian", "toolkit.forecast"}
    assert deps <= allowed, f"toolkit.metrics.{family} imports {sorted(deps - allowed)}"


@pytest.mark.slow
def test_the_engine_imports_no_family():
    graph = import_graph()
    for module in ENGINE:
        assert all(not d.startswith("toolkit.metrics.") or d in ENGINE for d in graph[module]), graph[module]


def test_checks_name_the_culprit():
    f = Forecast(mean=MEAN)
    with pytest.raises(ValueError, match=r"\(3, 2, 2\).*\(3, 2\)"):
        _checks.check_truth(f, TRUTH[..., 0])
    with pytest.raises(ValueError, match="probabilistic"):
        _checks.require_cov(f)
    with pytest.raises(ValueError, match="levels"):
        _checks.check_levels([0.5, 1.0])
    np.testing.assert_array_equal(_checks.check_levels(None), calibration.NOMINAL_LEVELS)


def test_sample_statistics_is_one_frozen_memoised_pass():
    f = Forecast(mean=MEAN, cov=COV)
    stats = _sampling.sample_statistics(f, TRUTH, k=5)
    assert isinstance(stats, _sampling.SampleStatistics)
    with pytest.raises(dataclasses.FrozenInstanceError):
        stats.energy = None
    assert stats.axis.shape == (3, 2, calibration.NOMINAL_LEVELS.size)
    assert stats.region.shape == (3, calibration.NOMINAL_LEVELS.size)
    assert set(stats.best_of_k) == set(_sampling.SELECTIONS)
    assert _sampling.sample_statistics(f, TRUTH, k=5) is stats
    assert _sampling.sample_statistics(f, TRUTH).best_of_k is None
    with pytest.raises(ValueError, match="k must lie"):
        _sampling.sample_statistics(f, TRUTH, n_samples=4, k=5)


def test_chunks_have_their_own_seeds():
    f = Forecast(mean=np.zeros((5, 1, 2)), cov=np.broadcast_to(np.eye(2), (5, 1, 2, 2)))
    chunks = list(_sampling.iter_sample_chunks(f, np.zeros((5, 1, 2)), 4, seed=3, chunk=2))
    assert [c[0] for c in chunks] == [slice(0, 2), slice(2, 4), slice(4, 5)]
    first = Forecast(mean=np.zeros((2, 1, 2)), cov=f.cov[:2]).draw_samples(4, _sampling.chunk_seed(3, 0))
    np.testing.assert_array_equal(chunks[0][1], first)
    assert _sampling.chunk_seed(3, 0) != _sampling.chunk_seed(3, 1)


def test_the_leaderboard_pass_includes_best_of_k_when_it_can():
    assert _sampling.shared_k(_sampling.SAMPLE_METRIC_SAMPLES) == _sampling.DEFAULT_K
    assert _sampling.shared_k(_sampling.DEFAULT_K - 1) is None


def test_names_moved_to_the_engine_stay_importable_where_they_were():
    assert scores.gaussian_kde_logpdf is _kde.gaussian_kde_logpdf
    assert scores.iter_sample_chunks is _sampling.iter_sample_chunks
    assert scores.chunk_seed is _sampling.chunk_seed
    assert (scores.SAMPLE_METRIC_SAMPLES, scores.SAMPLE_SEED, scores.SAMPLE_CHUNK) == (32, 0, 256)
    assert calibration.sample_statistics is _sampling.sample_statistics
    assert calibration.NOMINAL_LEVELS is _checks.NOMINAL_LEVELS
    assert DEFAULT_K == _sampling.DEFAULT_K == 20
    assert SELECTIONS == _sampling.SELECTIONS == ("joint", "independent")


def test_one_decomposition_of_the_joint_covariance_serves_the_draws_and_the_path_distance(monkeypatch):
    """Windows across two decomposition chunks: draws and Mahalanobis distances equal those of one eigh per chunk
    of each consumer (what they computed before they shared it), from ceil(n / EIGEN_CHUNK) calls of eigh."""
    from toolkit.gaussian import symmetrise
    from toolkit.metrics import trajectory

    n, horizon = _sampling.EIGEN_CHUNK + 37, 3
    rng = np.random.default_rng(8)
    a = rng.standard_normal((n, 2 * horizon, 2 * horizon))
    joint = a @ np.swapaxes(a, -1, -2) / (2 * horizon)
    joint[5] = np.outer(np.arange(1.0, 7.0), np.arange(1.0, 7.0))  # singular: one direction only
    f = Forecast(mean=rng.standard_normal((n, horizon, 2)), joint_cov=joint)
    truth = f.mean + rng.standard_normal((n, horizon, 2))
    calls = []
    eigh = np.linalg.eigh
    monkeypatch.setattr(np.linalg, "eigh", lambda m: calls.append(len(m)) or eigh(m))
    draws = list(_sampling.iter_sample_chunks(f, truth, 6, seed=2, chunk=300))
    maha = trajectory.path_mahalanobis_sq(f, truth)
    assert calls == [_sampling.EIGEN_CHUNK, 37]  # once for both consumers
    assert _sampling.joint_eigen(f) is _sampling.joint_eigen(f)
    for i, (sl, samples, _) in enumerate(draws):
        part = Forecast(mean=f.mean[sl], joint_cov=joint[sl])
        np.testing.assert_array_equal(samples, part.draw_samples(6, _sampling.chunk_seed(2, i)))
    residual = (truth - f.mean).reshape(n, -1)
    for start in range(0, n, 300):
        sl = slice(start, start + 300)
        val, vec = eigh(symmetrise(joint[sl]))
        proj = np.einsum("nij,ni->nj", vec, residual[sl])
        want = (proj**2 / np.maximum(val, trajectory.PATH_VARIANCE_FLOOR)).sum(axis=1)
        np.testing.assert_array_equal(maha[sl], want)
    val, vec = _sampling.joint_eigen(f)
    assert not val.flags.writeable and not vec.flags.writeable
    with pytest.raises(ValueError, match="joint covariance"):
        _sampling.joint_eigen(Forecast(mean=MEAN, cov=COV))


def _kernel_sums_row_by_row(p0, p1, s0, s1):
    """log sum_j exp(-|p - s_j|^2 / 2) for each point, each row's minimum taken along the row (float32 kernels)."""
    q = (p0[..., None] - s0[:, None, :]) ** 2 + (p1[..., None] - s1[:, None, :]) ** 2
    qmin = q.min(axis=-1, keepdims=True)
    return np.log(np.exp((q - qmin) * np.float32(-0.5)).sum(axis=-1, dtype=np.float64)) - 0.5 * qmin[..., 0]


@pytest.mark.parametrize("k, m", [(17, 16), (1, 5), (3, 2), (17, 9), (33, 32), (1, 1), (5, 64), (3, 65), (2, 300)])
def test_kernel_sums_of_short_and_long_rows_are_those_of_the_formula_bit_for_bit(k, m):
    """Few samples (laid out samples first) and short rows (each minimum down the columns of a copy): the same bits."""
    rng = np.random.default_rng(k * m)
    batch = 700  # several kernel blocks
    p0, p1 = (rng.standard_normal((batch, k)).astype(np.float32) * 3 for _ in range(2))
    s0, s1 = (rng.standard_normal((batch, m)).astype(np.float32) for _ in range(2))
    s0[3, 0] = np.nan  # a NaN sample gives NaN in its row, as the row-wise minimum does
    got = _kde.log_kernel_sums(p0, p1, s0, s1)
    np.testing.assert_array_equal(got, _kernel_sums_row_by_row(p0, p1, s0, s1))
    assert np.isnan(got[3]).all() and np.isfinite(np.delete(got, 3, axis=0)).all()


@pytest.mark.parametrize("n", [0, 1, 2, 3, 5, 8, 9, 64, 65, 66])
@pytest.mark.parametrize("size", [1, 2, 4, 32])
def test_window_blocks_cover_every_window_once_and_never_leave_one_alone(n, size):
    blocks = list(_sampling.window_blocks(n, size))
    covered = [i for sl in blocks for i in range(sl.start, sl.stop)]
    assert covered == list(range(n))
    assert all(sl.stop - sl.start >= 2 for sl in blocks) or blocks == [slice(0, 1)]


def _blocked_scores(samples, truth):
    from toolkit.metrics import trajectory

    paths, y = samples.reshape(len(samples), samples.shape[1], -1), truth.reshape(len(truth), -1)
    x = np.moveaxis(samples[..., 0], 1, -1)  # (n, horizon, m), strided as crps_axis reads a sample forecast
    return [_sampling.energy_from_samples(samples, truth), scores.crps_ensemble(x, truth[..., 0]),
            scores.crps_ensemble(np.ascontiguousarray(x), truth[..., 0]),
            *[trajectory._variogram(paths, y, p) for p in (0.5, 1.0, 2.0)]]


@pytest.mark.parametrize("m", [1, 2, 7, 9, 20, 32])
@pytest.mark.parametrize("n", [1, 2, 3, 33, 65])
@pytest.mark.parametrize("horizon", [1, 12])
def test_scores_computed_block_by_block_equal_those_of_the_whole_array_bit_for_bit(m, n, horizon, monkeypatch):
    # the energy score, the ensemble CRPS and the variogram score run over blocks of windows that stay in
    # cache; every window's value is the one computed over all windows at once, to the last bit
    from toolkit.metrics import trajectory

    rng = np.random.default_rng(m * 1000 + n * 10 + horizon)
    samples = rng.normal(size=(n, m, horizon, 2)) * np.array([0.01, 30.0])
    truth = rng.normal(size=(n, horizon, 2))
    monkeypatch.setattr(_sampling, "ENERGY_WINDOWS", 10**9)
    monkeypatch.setattr(trajectory, "_VARIO_WINDOWS", 10**9)
    monkeypatch.setattr(scores, "_CRPS_BLOCK", 10**12)
    whole = _blocked_scores(samples, truth)
    monkeypatch.setattr(_sampling, "ENERGY_WINDOWS", 2)
    monkeypatch.setattr(trajectory, "_VARIO_WINDOWS", 2)
    monkeypatch.setattr(scores, "_CRPS_BLOCK", 3 * m * horizon)
    for got, expected in zip(_blocked_scores(samples, truth), whole):
        assert got.tobytes() == expected.tobytes()


def test_a_memo_peek_computes_nothing_and_sees_only_live_objects():
    memo = _sampling.IdentityMemo(size=2)
    a = np.zeros(3)
    assert memo.peek((a,), ("x",)) is None
    assert memo.get((a,), ("x",), lambda: 1) == 1
    assert memo.peek((a,), ("x",)) == 1 and memo.peek((a,), ("y",)) is None
    b = np.zeros(3)
    assert memo.peek((b,), ("x",)) is None  # equal contents, another object


@pytest.mark.parametrize("m", [*range(1, 20), 31, 32, 33, 64, 100, 127, 128])
def test_pairwise_sum_down_the_first_axis_is_numpys_sum_of_each_row_bit_for_bit(m):
    rng = np.random.default_rng(m)
    for scale in (1.0, 1e-30, 1e12):
        rows = np.exp(-rng.random((23, m)) * 40.0) * scale
        rows[0] = rng.normal(size=m)  # signs and cancellations
        rows[1] = -0.0
        want = rows.sum(axis=1)
        got = _kde.pairwise_sum_first_axis(np.ascontiguousarray(rows.T))
        assert got.tobytes() == want.tobytes()
        # of float32 values summed in float64, as the kernel sums do
        single = rows.astype(np.float32)
        assert _kde.pairwise_sum_first_axis(single.T.astype(np.float64)).tobytes() == \
            single.sum(axis=1, dtype=np.float64).tobytes()


def test_pairwise_sum_refuses_rows_numpy_would_split():
    with pytest.raises(ValueError, match="at most 128"):
        _kde.pairwise_sum_first_axis(np.zeros((129, 2)))
