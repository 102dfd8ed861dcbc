"""Every command of the README (and of docs/) runs: the cheap ones for real, the long ones as dry runs.

The commands are read from the fenced ``bash`` blocks, so none can drift from
the code: a renamed option, a command that no longer exists or an example file
that changed shape fails here. ``compare``, ``sweep`` and ``reproduce`` go
through ``--dry-run`` (every option, name and data file checked, the jobs
planned, nothing trained) unless a compare has only cheap predictors; those,
``export-windows``, ``score``, ``check``, ``report`` and ``predictors`` run as
written (in the order the documents give them), in a scratch directory, with the README's own
plug-in file and a prediction file made from the exported windows as the
README's "your model" would. Commands that name a place only the reader has
(a Dask scheduler, a shared mount) must stop at that place with one line.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Commands that need something the toolkit cannot have in a test (what they must still name in their error).
PLACEHOLDERS = {"SCHEDULER_HOST": "/shared/eth_ucy"}
#: Subcommands that plan their jobs without running them under --dry-run.
PLANNED = {"compare", "sweep", "reproduce"}
RUN = {"export-windows", "score", "check", "predictors", "show", "data", "report", "plot"}
#: Predictors cheap enough that a compare of only these runs for real (its CSV feeds report, show, plot).
CHEAP = {"cv", "kalman-cv", "stand-still"}

pytestmark = pytest.mark.slow


def fenced_commands(path: Path) -> list[tuple[int, str]]:
    """``(line, command)`` of every ``cli.py`` command in the file's bash blocks (continuations joined)."""
    commands, fenced, shell, pending, start = [], False, False, "", 0
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.startswith("```"):
            fenced = not fenced
            shell = fenced and line[3:].strip() in ("bash", "sh", "")
            continue
        if not shell:
            continue
        if not pending:
            start = number
        pending += line.rstrip("\\").rstrip() + " " if line.endswith("\\") else line
        if line.endswith("\\"):
            continue
        if re.search(r"\S*python3?\s+cli\.py\b", pending) and not pending.lstrip().startswith("#"):
            commands.append((start, pending.strip()))
        pending = ""
    return commands


def cli_arguments(command: str) -> list[str]:
    """The arguments after ``cli.py`` of a command line (its last ``&&`` part that runs cli.py)."""
    part = next(p for p in reversed(command.split("&&")) if "cli.py" in p)
    words = shlex.split(part)
    return words[words.index("cli.py") + 1:]


def all_commands() -> list[tuple[str, list[str]]]:
    found = []
    for path in DOCUMENTS:
        for line, command in fenced_commands(path):
            found.append((f"{path.name}:{line}", cli_arguments(command)))
    return found


COMMANDS = all_commands()


def test_the_readme_has_the_commands_this_test_knows():
    names = {args[0] for _, args in COMMANDS}
    assert {"compare", "export-windows", "score", "check"} <= names
    assert names <= PLANNED | RUN, names - (PLANNED | RUN)  # a new kind of command needs a rule here
    assert not [where for where, args in COMMANDS if any("../shared" in a for a in args)]


def readme_plugin() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(# my_predictors\.py\n.*?)```", text, flags=re.DOTALL)
    assert len(blocks) == 1
    return blocks[0]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory, data_dir) -> Path:
    """A scratch directory holding what the README's reader would have made: the plug-in file."""
    work = tmp_path_factory.mktemp("readme")
    (work / "my_predictors.py").write_text(readme_plugin(), encoding="utf-8")
    return work


def run(args: list[str], cwd: Path, data_dir: Path) -> subprocess.CompletedProcess:
    env = {"TRAJ_DATA_DIR": str(data_dir), "TRAJ_QUIET": "1", "PATH": "/usr/bin:/bin",
           "TRAJ_CACHE_DIR": str(cwd / "cache"), "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def cv_predictions(windows: Path, out: Path) -> None:
    """What "your model" does in the README: read the exported windows, write constant-velocity forecasts."""
    horizon = int(json.loads(windows.with_suffix(".json").read_text(encoding="utf-8"))["pred_len"])
    with np.load(windows) as data:
        obs, ids, fingerprint = data["obs"], data["window_id"], data["fingerprint"]
    velocity = obs[:, -1] - obs[:, -2]
    mean = obs[:, -1:, :] + velocity[:, None, :] * np.arange(1, horizon + 1)[None, :, None]
    np.savez(out, window_id=ids, mean=mean, fingerprint=fingerprint)


@pytest.mark.parametrize(("where", "args"), COMMANDS, ids=[where for where, _ in COMMANDS])
def test_readme_command_runs(where, args, workdir, data_dir):
    args = list(args)
    placeholder = next((p for p in PLACEHOLDERS if any(p in a for a in args)), None)
    dry = args[0] in PLANNED and not (args[0] == "compare" and "--predictors" in args
                                      and set(args[args.index("--predictors") + 1].split(",")) <= CHEAP)
    if dry:
        args.append("--dry-run")
    if args[0] == "score" and not (workdir / args[1]).exists():
        windows = workdir / "windows.npz"
        if not windows.exists():
            made = run(["export-windows", "--datasets", "eth", "--protocol", "within", "--out", str(windows)],
                       workdir, data_dir)
            assert made.returncode == 0, made.stderr
        cv_predictions(windows, workdir / args[1])
    if "--predictions" in args:
        file = args[args.index("--predictions") + 1].split("=", 1)[1]
        if not (workdir / file).exists():
            cv_predictions(workdir / "windows.npz", workdir / file)
    result = run(args, workdir, data_dir)
    if placeholder:
        lines = result.stderr.strip().splitlines()
        assert result.returncode != 0 and len(lines) == 1, result.stderr
        assert PLACEHOLDERS[placeholder] in lines[0] or placeholder in lines[0], lines[0]
        return
    assert result.returncode == 0, f"{where}: {' '.join(args)}\n{result.stdout}\n{result.stderr}"
    if dry:
        assert "dry run:" in result.stdout + result.stderr
    elif args[0] == "compare":
        out = workdir / args[args.index("--out") + 1] if "--out" in args else workdir / "results/leaderboard.csv"
        assert out.exists() and "leaderboard written" in result.stdout + result.stderr
