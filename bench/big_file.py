"""Parse time and peak memory of one very large trajectory file.

Usage::

    python bench/big_file.py [--rows 10000000] [--exact]

Writes a seeded file of ``--rows`` rows (``frame ped_id x y``, tab separated,
200 frames per pedestrian; 10 million rows are about 330 MB) into a temporary
directory, then reads it in fresh processes and prints the wall time and the
peak resident memory of each: the reader without the parsed-rows cache, then
with a cold cache (parse and keep the rows) and a warm one (map the kept
rows, as every further process of a run does); the cache lives in the
temporary directory. ``--exact`` also times the line-by-line reader alone
(the reader used for every file before the vectorised path; with 10 million
rows it needs over a minute and several GB).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

ROWS_PER_CHUNK = 1_000_000

_CHILD = """
import json, resource, sys, time
sys.path.insert(0, {root!r})
from pathlib import Path
from toolkit.data import recordings
path, how = Path(sys.argv[1]), sys.argv[2]
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
t0 = time.perf_counter()
rows = recordings._read_exact(path) if how == "exact" else recordings.read_trajectory_file(path)
seconds = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({{"seconds": seconds, "peak_bytes": peak, "base_bytes": base, "rows": int(rows.shape[0])}}))
"""


def write_big_file(path: Path, n_rows: int, seed: int = 0) -> None:
    """A seeded file of ``n_rows`` rows: ``n_rows // 200`` pedestrians walking 200 frames each."""
    rng = np.random.default_rng(seed)
    peds = max(1, n_rows // 200)
    with open(path, "w") as fh:
        for start in range(0, n_rows, ROWS_PER_CHUNK):
            i = np.arange(start, min(n_rows, start + ROWS_PER_CHUNK))
            frame, ped = (i // peds) * 10.0, (i % peds) + 1.0
            xy = rng.normal(0.0, 5.0, (len(i), 2)) + 0.05 * (i // peds)[:, None]
            np.savetxt(fh, np.column_stack([frame, ped, xy]), fmt=["%.1f", "%.1f", "%.6f", "%.6f"], delimiter="\t")


def measure(path: Path, how: str, cache: str) -> dict:
    """Read ``path`` in a fresh process; its wall time and peak resident memory."""
    env = {**os.environ, "TRAJ_PARSED_CACHE": cache}
    out = subprocess.run([sys.executable, "-c", _CHILD.format(root=str(ROOT)), str(path), how],
                         check=True, capture_output=True, text=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=10_000_000, help="rows of the generated file")
    parser.add_argument("--exact", action="store_true", help="also time the line-by-line reader alone")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="traj-big-") as tmp:
        path = Path(tmp) / "big.txt"
        t0 = time.perf_counter()
        write_big_file(path, args.rows)
        size = path.stat().st_size
        print(f"file: {args.rows:,} rows, {size / 1e6:.0f} MB (written in {time.perf_counter() - t0:.1f} s)")
        cache = str(Path(tmp) / "parsed")
        runs = [("read_trajectory_file, no cache", "toolkit", "off"), ("... cold parsed cache", "toolkit", cache),
                ("... warm parsed cache", "toolkit", cache)]
        if args.exact:
            runs.append(("line-by-line reader", "exact", "off"))
        for label, how, where in runs:
            m = measure(path, how, where)
            extra = m["peak_bytes"] - m["base_bytes"]
            print(f"{label:>31}: {m['seconds']:7.1f} s, peak memory {m['peak_bytes'] / 1e6:7.0f} MB, "
                  f"{extra / 1e6:6.0f} MB above the bare process ({extra / size:.1f} x the file), {m['rows']:,} rows")
    return 0


if __name__ == "__main__":
    sys.exit(main())
