"""A ledger of the conformance checks a test session runs, so that each built-in predictor's run only once.

``tests/test_conformance.py`` runs every check on every registered predictor
(tiny budgets). Running the same check again elsewhere, on the same predictor
configuration and the same data, only costs time. The ledger wraps the
checks of :data:`toolkit.predictors.conformance.CHECKS` (in place, names
kept) and records, for each run of a check on a built-in predictor (a class
of ``baselines``, ``bayes`` or ``toolkit``, however it was made: by name or
by its constructor), the test that ran it and a key: the check's name, the
predictor's class and ``get_params()``, and a digest of the data. A key
recorded by two tests is a duplicate; ``tests/conftest.py`` fails the session
on one.

A check on other data (e.g. windows with neighbours) or on another
configuration (e.g. ``retrain=True``) has another key and is no duplicate.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import numpy as np


def _digest_arrays(h: Any, *arrays: np.ndarray | None) -> None:
    for a in arrays:
        if a is None:
            h.update(b"none")
        else:
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())


def data_digest(data: Any) -> str:
    """Hex digest of a :class:`~toolkit.predictors.conformance.ConformanceData` (windows and neighbours)."""
    h = hashlib.sha1()
    for windows in (data.train, data.val, data.test):
        if windows is None:
            h.update(b"no windows")
            continue
        _digest_arrays(h, windows.obs, windows.future, windows.agent, windows.start_frame, windows.source)
        h.update(repr(float(windows.dt)).encode())
        nb = windows.neighbours
        if nb is None:
            h.update(b"no neighbours")
        else:
            _digest_arrays(h, nb.obs, nb.future, nb.mask, nb.agent)
    return h.hexdigest()


#: Packages whose predictor classes are recorded (the built-in ones; not classes defined in tests or plug-ins).
BUILTIN_PACKAGES = ("baselines", "bayes", "toolkit")


def is_builtin(predictor: Any) -> bool:
    """Whether the predictor's class comes from one of :data:`BUILTIN_PACKAGES`."""
    return type(predictor).__module__.split(".")[0] in BUILTIN_PACKAGES


def predictor_key(predictor: Any) -> str:
    """Class, parameters and variant of a predictor, as one string (its name is left out: the registry gives it)."""
    cls = type(predictor)
    try:
        params = json.dumps(predictor.get_params(), sort_keys=True, default=str)
    except Exception:  # noqa: BLE001 - a predictor without get_params is keyed by its repr
        params = repr(predictor)
    # The variant of a network (its mode flags, e.g. the Gaussian head) is not among its parameters.
    variant = {name: getattr(predictor, name, None) for name in getattr(cls, "variant_params", ())}
    return f"{cls.__module__}.{cls.__qualname__}:{params}:{json.dumps(variant, sort_keys=True, default=str)}"


def current_test() -> str:
    """Node id of the running test (``PYTEST_CURRENT_TEST`` without its phase), else ``"outside a test"``."""
    current = os.environ.get("PYTEST_CURRENT_TEST", "")
    return current.rsplit(" (", 1)[0] if current else "outside a test"


class ConformanceLedger:
    """Which test ran which check on which predictor configuration and data.

    Parameters
    ----------
    is_recorded : callable
        ``is_recorded(predictor) -> bool``: whether runs on this predictor
        are recorded (default :func:`is_builtin`).
    """

    def __init__(self, is_recorded: Callable[[Any], bool] = is_builtin):
        self.is_recorded = is_recorded
        self.runs: dict[tuple[str, str], set[str]] = defaultdict(set)
        self.labels: dict[tuple[str, str], str] = {}

    def record(self, check_name: str, predictor: Any, data: Any, where: str) -> None:
        """Note one run of ``check_name`` on ``predictor`` (its first instance in the check) with ``data``."""
        if self.is_recorded(predictor):
            key = (check_name, predictor_key(predictor) + data_digest(data))
            self.runs[key].add(where)
            self.labels.setdefault(key, f"{type(predictor).__qualname__} ({getattr(predictor, 'name', '?')})")

    def wrap(self, check: Callable[[Callable[[], Any], Any], None]) -> Callable[[Callable[[], Any], Any], None]:
        """``check`` recording its runs here (same name and docstring)."""

        @functools.wraps(check)
        def recorded(factory, data):
            made: list[Any] = []

            def recording_factory():
                predictor = factory()
                made.append(predictor)
                return predictor

            try:
                check(recording_factory, data)
            finally:
                if made:
                    self.record(check.__name__, made[0], data, current_test())

        recorded.__wrapped_by_ledger__ = True
        return recorded

    def install(self, checks: list) -> None:
        """Wrap every check of ``checks`` in place (once)."""
        for i, check in enumerate(checks):
            if not getattr(check, "__wrapped_by_ledger__", False):
                checks[i] = self.wrap(check)

    def duplicates(self) -> list[tuple[str, str, list[str]]]:
        """``(predictor, check, sorted tests)`` for every run recorded by more than one test, sorted."""
        return sorted((self.labels[key], key[0], sorted(where)) for key, where in self.runs.items() if len(where) > 1)

    def report(self) -> str:
        """One line per duplicate: the predictor, the check and the tests that ran it."""
        return "\n".join(f"{name} {check} ran in {len(tests)} tests: {', '.join(tests)}"
                         for name, check, tests in self.duplicates())
