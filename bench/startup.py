"""Start-up time of the command line: how long the commands that do no work take to answer.

Each command runs in a fresh interpreter, as a user types it; the figure is
the best wall time of ``--repeats`` runs (the least disturbed by other load):

* ``python -c "import typer"`` (the floor: the interpreter and Typer alone),
* ``python cli.py --version``, ``python cli.py -h``, ``python cli.py compare -h``,
* ``python cli.py predictors`` (the listing reads the registry without importing the predictors),

then which heavy modules ``import cli`` loads. ``--against DIR`` times another
checkout (e.g. an older commit unpacked with ``git archive``) in the same
run, its runs interleaved with this one's so that both see the same load.

Usage::

    python bench/startup.py [--repeats 5] [--against DIR]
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


def run(args: list[str], root: Path) -> None:
    """One command in a fresh interpreter from the checkout ``root``; it must succeed."""
    subprocess.run([sys.executable, *args], cwd=root, check=True, stdout=subprocess.DEVNULL)


def imported_by_cli(root: Path) -> list[str]:
    """The modules of :data:`HEAVY` that ``import cli`` loads in the checkout ``root``."""
    code = f"import json, sys, cli; print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], cwd=root, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per command; the best is kept")
    parser.add_argument("--against", type=Path, help="another checkout to time in the same run")
    args = parser.parse_args()
    roots = {"this": ROOT} | ({"against": args.against.resolve()} if args.against else {})
    width = max(map(len, COMMANDS))
    print(" " * width + "".join(f"  {name:>10}" for name in roots) + "   (best wall time)")
    for label, command in COMMANDS.items():
        best = dict.fromkeys(roots, float("inf"))
        for _ in range(args.repeats):  # interleaved: both checkouts see the same load
            for name, root in roots.items():
                best[name] = min(best[name], best_of(1, lambda command=command, root=root: run(command, root)))
        print(label.ljust(width) + "".join(f"  {best[name] * 1000:7.0f} ms" for name in roots))
    for name, root in roots.items():
        loaded = imported_by_cli(root)
        print(f"heavy modules after 'import cli' ({name}): {', '.join(loaded) if loaded else 'none'}")


if __name__ == "__main__":
    main()
