"""The toolkit's conformance suite on the six network predictors (tiny budgets)."""

from __future__ import annotations

import pytest

import bayes  # noqa: F401 - registers the predictors
from bayes import cache
from toolkit.predictors.conformance import check_predictor, default_data
from toolkit.predictors.registry import create_predictor, registered_predictors

NAMES = ["lstm", "lstm-mc", "cnn", "cnn-mc", "cnn-lstm", "cnn-lstm-mc"]


@pytest.fixture(scope="module")
def data():
    return default_data()


def test_all_six_are_registered_with_the_right_flag():
    infos = registered_predictors()
    for name in NAMES:
        assert name in infos, name
        assert infos[name].probabilistic == name.endswith("-mc"), name
        assert infos[name].source == "bayes.predictors"


@pytest.mark.parametrize("name", NAMES)
def test_conformance_with_cache(name, tmp_path, data):
    report = check_predictor(
        lambda: create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path)}), data
    )
    report.raise_if_failed()
    assert len(report.outcomes) >= 10


@pytest.mark.parametrize("name", ["lstm-mc", "cnn", "cnn-lstm-mc"])
def test_conformance_when_every_fit_trains(name, tmp_path, data):
    """Idempotence and round trip must hold from training alone, not only through the cache."""

    def factory():
        cache.clear_memory_cache()
        return create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path), "retrain": True})

    report = check_predictor(factory, data, checks=["fit_idempotent", "save_load_roundtrip", "same_seed_same_forecast"])
    report.raise_if_failed()
