"""Shared fixtures of the test suite.

The real ETH/UCY data is read from ``$TRAJ_DATA_DIR`` when it is set, else
from the copy embedded in the package (so a fresh clone needs nothing beside
it); a ``$TRAJ_DATA_DIR`` without data fails the tests that need it, never
skips them.
"""

from __future__ import annotations

import os
from pathlib import Path

# Keep every test run on one thread per process and free of progress bars;
# set before numerical libraries are imported.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("TRAJ_QUIET", "1")
# No forecast cache unless a test asks for one: a test that runs a job twice expects it computed twice, and
# nothing of a test run should land in the user cache (tests/toolkit/test_forecast_cache.py tests the cache).
os.environ.setdefault("TRAJ_FORECAST_CACHE", "off")

import pytest  # noqa: E402

FIXTURES_DIR = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The real ETH/UCY data directory (see :func:`real_data_dir`); fails, never skips, when missing."""
    from toolkit.errors import DataError

    try:
        return real_data_dir()
    except DataError as exc:
        pytest.fail(str(exc))


def real_data_dir() -> Path:
    """``$TRAJ_DATA_DIR`` when set, else the package's embedded copy (unpacked into the user cache), never a
    download left in the user cache: the suite reads the same files on every machine."""
    from toolkit.data.scenes import DATA_ENV_VAR, embedded_data_dir, resolve_data_dir

    if os.environ.get(DATA_ENV_VAR):
        return resolve_data_dir()
    return embedded_data_dir()


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    """The folder of small hand-made data files."""
    return FIXTURES_DIR


def pytest_runtest_setup(item):
    """Limit torch to one thread once a test has loaded it (the machines are shared)."""
    import sys

    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


@pytest.fixture(scope="session")
def saved_run(tmp_path_factory, data_dir: Path):
    """A small saved run on real data, built once: cv, kalman-cv and gp-time on ETH (within), quick budgets.

    Returns ``(csv_path, output)``: the leaderboard CSV (its steps CSV, baseline
    CSV to ``cv`` and run directory lie beside it) and the in-memory
    :class:`toolkit.experiments.compare.CompareOutput`. Views, figures and
    reports read it without recomputing.
    """
    from toolkit.experiments.compare import CompareConfig, run_compare
    from toolkit.results.aggregate import AggregateOptions
    from toolkit.runs.runner import RunOptions

    out = tmp_path_factory.mktemp("saved_run") / "leaderboard.csv"
    config = CompareConfig(datasets=["eth"], predictors=["cv", "kalman-cv", "gp-time"], protocol="within",
                           data_dir=data_dir, quick=True)
    output = run_compare(config, out=out, baseline="cv", run=RunOptions(backend="inline", progress=False),
                         aggregate=AggregateOptions(n_resamples=200, seed=0))
    return out, output


@pytest.fixture(scope="session")
def saved_leaderboard(saved_run) -> Path:
    """The leaderboard CSV of :func:`saved_run`."""
    return saved_run[0]


# ------------------------------------------------------- conformance, once
#: The checks every conformance run of this session goes through (see ``tests/conformance_ledger.py``).
LEDGER = None


def pytest_configure(config):
    """Record every conformance check run on a built-in predictor, to refuse a second run of the same one."""
    global LEDGER
    from tests.conformance_ledger import ConformanceLedger
    from toolkit.predictors import conformance

    LEDGER = ConformanceLedger()
    LEDGER.install(conformance.CHECKS)


def pytest_sessionfinish(session, exitstatus):
    """Fail the session when a built-in predictor went through the same conformance check in two tests."""
    if LEDGER is not None and LEDGER.duplicates() and session.exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter):
    if LEDGER is not None and LEDGER.duplicates():
        terminalreporter.section("conformance checks run twice", red=True)
        terminalreporter.line("tests/test_conformance.py runs every check on every registered predictor; run them "
                              "elsewhere only on other data or another configuration:")
        terminalreporter.line(LEDGER.report())
