"""``cli.py predictors`` answers before Typer builds the command line, and says exactly what Typer's run says.

The listing without Typer (:func:`cli._answer_at_once`) and the listing run by
Typer (``cli.app()``, as every other command line is) are compared byte for
byte in fresh interpreters, with plug-ins installed (a package declaring a
table and a single entry point) and given by ``--plugin``. Its start-up time
is measured by ``bench/startup.py``, not here.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import cli

ROOT = Path(__file__).resolve().parents[1]
#: The command line run by Typer, as ``python cli.py`` would run it without the early answer.
BY_TYPER = ["-c", "import sys, cli; sys.argv[0] = 'cli.py'; cli.app()"]


def run(interpreter_args: list[str], args: list[str], env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *interpreter_args, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "TRAJ_QUIET": "1", **(env or {})})


def both(args: list[str], env: dict | None = None) -> tuple[subprocess.CompletedProcess, subprocess.CompletedProcess]:
    """``python cli.py ARGS`` and the same arguments run by Typer."""
    return run(["cli.py"], args, env), run(BY_TYPER, args, env)


def same(early: subprocess.CompletedProcess, typer: subprocess.CompletedProcess) -> None:
    assert (early.returncode, early.stdout, early.stderr) == (typer.returncode, typer.stdout, typer.stderr)


@pytest.fixture
def installed_plugins(tmp_path: Path) -> dict:
    """A package on the path declaring a table (one predictor) and a single entry point, as ``pip install``
    would leave it; the environment of a subprocess that sees it."""
    (tmp_path / "startup_table.py").write_text(
        "from toolkit.predictors.declaration import PredictorDeclaration\n"
        "TABLE = (PredictorDeclaration('from-a-table', 'baselines.constant_velocity:ConstantVelocity', "
        "'Declared by an installed table', False),)\n")
    dist = tmp_path / "startup_plugins-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: startup-plugins\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[traj_toolkit.predictor_tables]\nstartup = startup_table:TABLE\n"
        "[traj_toolkit.predictors]\nfrom-an-entry-point = startup_single:Still\n")
    return {"PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT), os.environ.get("PYTHONPATH", "")])}


PLUGIN_FILE = """
from toolkit.predictors.registry import register_predictor


@register_predictor("from-a-file", description="Registered by a --plugin file", probabilistic=False)
def make(**params):
    raise NotImplementedError
"""


def listed(stdout: str) -> list[str]:
    return [line.split()[0] for line in stdout.split("\n\n")[0].splitlines()]


def test_the_early_listing_is_the_listing_typer_prints(installed_plugins: dict) -> None:
    early, typer = both(["predictors"], installed_plugins)
    same(early, typer)
    assert early.returncode == 0, early.stderr
    assert {"cv", "from-a-table", "from-an-entry-point"} <= set(listed(early.stdout))


@pytest.mark.slow
@pytest.mark.parametrize("form", ["--plugin {}", "--plugin={}", "--plugin {} --plugin=startup_plugin"])
def test_the_early_listing_with_plugin_files_is_the_listing_typer_prints(form: str, installed_plugins: dict,
                                                                         tmp_path: Path) -> None:
    plugin = tmp_path / "startup_plugin.py"
    plugin.write_text(PLUGIN_FILE)
    args = ["predictors", *form.format(plugin).split()]
    env = {**installed_plugins, "PYTHONPATH": os.pathsep.join([str(tmp_path), installed_plugins["PYTHONPATH"]])}
    early, typer = both(args, env)
    same(early, typer)
    # the file loaded twice (by path, then by module name) registers its name twice: one line, exit 2
    assert early.returncode == (2 if form.count("--plugin") == 2 else 0), early.stderr
    if early.returncode == 0:
        assert {"cv", "from-a-table", "from-an-entry-point", "from-a-file"} <= set(listed(early.stdout))


def test_the_listing_answers_before_typer_builds_the_command_line() -> None:
    """``python cli.py predictors`` never builds the Typer application nor imports the registry."""
    code = ("import atexit, sys, cli\n"
            "atexit.register(lambda: print('loaded:', [m for m in ('pydantic', 'toolkit.predictors.registry') "
            "if m in sys.modules], file=sys.stderr))\n"
            "cli.app = None  # building or calling it would fail\n"
            "sys.argv = ['cli.py', 'predictors']\n"
            "cli.main()\n")
    res = run(["-c", code], [])
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip() == "loaded: []"
    assert res.stdout.startswith("cnn ") and "every predictor listed above" in res.stdout


@pytest.mark.parametrize(("args", "plugins"), [
    (["predictors"], []),
    (["predictors", "--plugin", "a", "--plugin=b.py", "--plugin", "c"], ["a", "b.py", "c"]),
    (["predictors", "-h"], None),
    (["predictors", "--help"], None),
    (["predictors", "--bogus"], None),
    (["predictors", "extra"], None),
    (["predictors", "--plugin"], None),
    (["predictors", "--plugin="], None),
    (["predictors", "--plugin", "--bogus"], None),
    (["predictors", "--plugin", "a", "--"], None),
    (["predictors", "--plug", "a"], None),
    (["--version", "predictors"], None),
    (["compare"], None),
    ([], None),
])
def test_only_the_listing_and_its_plugins_are_answered_early(args: list[str], plugins: list[str] | None) -> None:
    assert cli._plugins_of_bare_listing(args) == plugins


def test_any_other_argument_is_parsed_by_typer() -> None:
    res = run(["cli.py"], ["predictors", "--bogus"])
    assert (res.returncode, res.stdout) == (2, "")
    assert res.stderr == "error: No such option: --bogus (see 'cli.py predictors -h')\n"


@pytest.mark.slow
def test_errors_and_a_closed_pipe_end_as_typer_ends_them(tmp_path: Path, installed_plugins: dict) -> None:
    same(*both(["predictors", "--plugin", "no_such_module_anywhere"]))
    broken = tmp_path / "broken_startup_plugin.py"
    broken.write_text("raise RuntimeError('weights not found')\n")
    early, typer = both(["predictors", "--plugin", str(broken)])
    same(early, typer)
    assert early.returncode == 2 and "weights not found" in early.stderr
    (tmp_path / "startup_table.py").write_text("raise ImportError('a broken table')\n")
    early, typer = both(["predictors"], installed_plugins)  # a warning on stderr, the rest listed
    same(early, typer)
    assert early.returncode == 0 and "a broken table" in early.stderr
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first line is written
    try:
        closed = [subprocess.run([sys.executable, *how, "predictors"], cwd=ROOT, stdout=write, stderr=subprocess.PIPE,
                                 text=True, timeout=120).returncode for how in (["cli.py"], BY_TYPER)]
    finally:
        os.close(write)
    assert closed == [1, 1]


@pytest.mark.parametrize("given, expected", [(None, "4"), ("12", "12")])
def test_the_command_line_sets_openblas_thread_timeout_before_numpy_loads(given: str | None, expected: str) -> None:
    """OpenBLAS reads ``OPENBLAS_THREAD_TIMEOUT`` when numpy loads it: importing cli must not load numpy, and
    ``main`` sets the variable (a value the user set wins) before any command runs."""
    code = ("import os, sys, cli; loaded = 'numpy' in sys.modules; sys.argv = ['cli.py', '--version']\n"
            "try:\n    cli.main()\nexcept SystemExit:\n    pass\n"
            "print(loaded, os.environ.get('OPENBLAS_THREAD_TIMEOUT'))")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}
    if given is not None:
        env["OPENBLAS_THREAD_TIMEOUT"] = given
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={**env, "TRAJ_QUIET": "1"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-2:] == ["False", expected]
