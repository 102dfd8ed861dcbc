"""Start-up time of the command line: how long the commands that do no work take to answer.

Each command runs in a fresh interpreter, as a user types it; the figures are
the best wall time and the best CPU time (user + system, which other load on
a shared machine disturbs far less) of ``--repeats`` runs:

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
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMMANDS = {
    'python -c "import typer"': ["-c", "import typer"],
    "python cli.py --version": ["cli.py", "--version"],
    "python cli.py -h": ["cli.py", "-h"],
    "python cli.py compare -h": ["cli.py", "compare", "-h"],
    "python cli.py predictors": ["cli.py", "predictors"],
}
HEAVY = ("torch", "scipy", "sklearn", "matplotlib", "pandas", "numpy", "toolkit.metrics")


def run(args: list[str], root: Path) -> tuple[float, float]:
    """Wall and CPU seconds of one command in a fresh interpreter from the checkout ``root``; it must succeed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], cwd=root, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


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
    print(" " * width + "".join(f"  {name + ' wall':>12}  {name + ' CPU':>12}" for name in roots))
    for label, command in COMMANDS.items():
        best = {name: [float("inf"), float("inf")] for name in roots}
        for _ in range(args.repeats):  # interleaved: both checkouts see the same load
            for name, root in roots.items():
                best[name] = [min(b, s) for b, s in zip(best[name], run(command, root))]
        print(label.ljust(width) + "".join(f"  {w * 1000:9.0f} ms  {c * 1000:9.0f} ms" for w, c in best.values()))
    for name, root in roots.items():
        loaded = imported_by_cli(root)
        print(f"heavy modules after 'import cli' ({name}): {', '.join(loaded) if loaded else 'none'}")
    if os.environ.get("PYTHONDONTWRITEBYTECODE"):  # the script cli.py itself is compiled on every run anyway
        print("PYTHONDONTWRITEBYTECODE is set: every module of the checkout is compiled on every run")


if __name__ == "__main__":
    main()
