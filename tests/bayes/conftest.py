"""Fixtures of the network tests: the conformance suite's small windows and a model cache per test module."""

from __future__ import annotations

import pytest

from toolkit.predictors.conformance import default_data


@pytest.fixture(scope="module")
def data():
    """The conformance suite's default windows (small, seeded), once per module."""
    return default_data()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """A model cache of the module's own, so that its tests share trained networks and no other module's."""
    return str(tmp_path_factory.mktemp("models"))
