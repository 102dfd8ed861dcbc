"""Start-up time of the command line: how long the commands that do no work take to answer.

Each command runs in a fresh interpreter, as a user types it; the figure is
the best wall time of ``--repeats`` runs (the least disturbed by other load):

* ``python -c "import typer"`` (the floor: the interpreter and Typer alone),
* ``python cli.py --version``, ``python cli.py -h``, ``python cli.py compare -h``,
* ``python cli.py predictors`` (the listing reads the registry without importing the predictors),

then which heavy modules ``import cli`` leaves out of ``sys.modules``.

Usage::

    python bench/startup.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.common import best_of  # noqa: E402

COMMANDS = {
    'python -c "import typer"': ["-c", "import typer"],
    "python cli.py --version": ["cli.py", "--version"],
    "python cli.py -h": ["cli.py", "-h"],
    "python cli.py compare -h": ["cli.py", "compare", "-h"],
    "python cli.py predictors": ["cli.py", "predictors"],
}
HEAVY = ("torch", "scipy", "sklearn", "matplotlib", "pandas", "numpy", "toolkit.metrics")


def run(args: list[str]) -> None:
    """One command in a fresh interpreter from the repository root; it must succeed."""
    subprocess.run([sys.executable, *args], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)


def imported_by_cli() -> list[str]:
    """The modules of :data:`HEAVY` that ``import cli`` loads."""
    code = f"import json, sys, cli; print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per command; the best is kept")
    args = parser.parse_args()
    width = max(map(len, COMMANDS))
    for label, command in COMMANDS.items():
        seconds = best_of(args.repeats, lambda command=command: run(command))
        print(f"{label.ljust(width)}  {seconds * 1000:7.0f} ms")
    loaded = imported_by_cli()
    print(f"heavy modules after 'import cli': {', '.join(loaded) if loaded else 'none'}")


if __name__ == "__main__":
    main()
