"""The ledger behind the rule that each built-in predictor's conformance checks run once in the suite."""

from __future__ import annotations

import pytest

from baselines.kalman import KalmanCV
from tests.conformance_ledger import ConformanceLedger
from toolkit.predictors.conformance import default_data


class OwnKalman(KalmanCV):
    """A predictor class of a test module: not a built-in one."""


def test_a_check_run_by_two_tests_on_one_configuration_and_data_is_a_duplicate(monkeypatch):
    ledger = ConformanceLedger()
    made = []

    def check_makes_one(factory, data):
        made.append(factory())

    check = ledger.wrap(check_makes_one)
    assert check.__name__ == "check_makes_one"
    data, other_data = default_data(), default_data(seed=1)
    runs = [
        ("test_a", KalmanCV, data),
        ("test_b", KalmanCV, data),                            # the same run elsewhere: a duplicate
        ("test_b", KalmanCV, other_data),                      # other data
        ("test_c", lambda: KalmanCV(accel_std=0.5), data),     # another configuration
        ("test_c", OwnKalman, data),                           # not a built-in class
        ("test_c", OwnKalman, data),
        ("test_a", KalmanCV, data),                            # the same test again
    ]
    for test, factory, windows in runs:
        monkeypatch.setenv("PYTEST_CURRENT_TEST", f"tests/x.py::{test} (call)")
        check(factory, windows)
    assert len(made) == len(runs)
    ((label, name, tests),) = ledger.duplicates()
    assert label.startswith("KalmanCV") and name == "check_makes_one"
    assert tests == ["tests/x.py::test_a", "tests/x.py::test_b"]
    assert "check_makes_one ran in 2 tests: tests/x.py::test_a, tests/x.py::test_b" in ledger.report()


def test_a_failing_check_is_recorded_and_still_fails(monkeypatch):
    ledger = ConformanceLedger()

    def check_fails(factory, data):
        factory()
        raise AssertionError("misbehaves")

    check = ledger.wrap(check_fails)
    data = default_data()
    for test in ("test_a", "test_b"):
        monkeypatch.setenv("PYTEST_CURRENT_TEST", f"tests/x.py::{test} (call)")
        with pytest.raises(AssertionError, match="misbehaves"):
            check(KalmanCV, data)
    assert [tests for _, _, tests in ledger.duplicates()] == [["tests/x.py::test_a", "tests/x.py::test_b"]]


def test_every_conformance_check_of_the_session_is_recorded():
    from toolkit.predictors import conformance

    assert all(getattr(check, "__wrapped_by_ledger__", False) for check in conformance.CHECKS)


def test_two_variants_of_one_network_class_have_different_keys():
    """``cnn-lstm`` and ``cnn-lstm-het`` share a class and ``get_params()``; their mode flags tell them apart."""
    from tests.conformance_ledger import predictor_key
    from toolkit.predictors.registry import create_predictor

    point, het = create_predictor("cnn-lstm"), create_predictor("cnn-lstm-het")
    assert type(point) is type(het) and point.get_params() == het.get_params()
    assert predictor_key(point) != predictor_key(het)
    assert predictor_key(point) == predictor_key(create_predictor("cnn-lstm"))
