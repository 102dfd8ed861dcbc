"""The conformance suite on every registered predictor: one test per predictor and check (tiny budgets).

Ids read ``<predictor>-<check>``, e.g. ``kalman-cv-check_fit_idempotent``;
``pytest tests/test_conformance.py -k lstm-mc`` runs one predictor's checks.
The networks share one model cache for the whole module, as in a run: the
deterministic and the MC variant of an architecture train once.
"""

from __future__ import annotations

import pytest

from toolkit.predictors.conformance import CHECKS, check_predictor, default_data
from toolkit.predictors.registry import (
    create_predictor,
    get_predictor,
    registered_predictors,
)

NAMES = sorted(registered_predictors())
DATA = default_data()


def _tiny(name):
    return lambda: create_predictor(name, tiny=True)


CASES = [check for name in NAMES for check in check_predictor(_tiny(name), DATA, generate_only=True)]


@pytest.fixture(scope="module", autouse=True)
def _one_model_cache(tmp_path_factory):
    """Every network of this module caches its models in one temporary directory."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("TRAJ_CACHE_DIR", str(tmp_path_factory.mktemp("models")))
        yield


@pytest.mark.parametrize("check", CASES, ids=lambda check: check.id)
def test_conformance(check):
    check()


def test_every_registered_predictor_gets_every_check():
    ids = {check.id for check in CASES}
    assert len(NAMES) >= 11 and len(CHECKS) >= 10
    assert ids == {f"{name}-{check.__name__}" for name in NAMES for check in CHECKS}


@pytest.mark.parametrize("name", NAMES)
def test_registered_capabilities_match_the_instances(name):
    """The tag read at registration says what the predictor itself says (and the checks verify)."""
    assert get_predictor(name).probabilistic == create_predictor(name, tiny=True).probabilistic
