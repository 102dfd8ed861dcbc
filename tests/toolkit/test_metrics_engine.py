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
