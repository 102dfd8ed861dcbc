"""The machine's state at this moment, to read a timing taken beside it: memory first touch, compute speed, steal.

A warm rerun of the grid is scoring only, so its time follows two things of
the moment that the code does not control:

* **first touch**: the kernel zeroes every page a process touches for the
  first time, in the process's system time (the runner's and each worker's
  memory up to its peak are first touches). On the shared two-core virtual
  machine this was measured on, it cost 0.05 to 0.07 s per GB just after a
  run had freed its memory, and 1.1 to 3.4 s per GB before a run;
* **compute speed**: on a shared host the same single-threaded numpy work
  takes more CPU-seconds at one moment than at another (this script's
  workload: 0.46 to 0.71 CPU-s on that machine within an hour).

This prints, measured now in this process: the CPU-seconds (user and
system) of touching ``--gb`` GB of new memory and of writing it again; the
best-of-``--repeats`` CPU time of a fixed numpy workload of the kind
scoring does (pairwise distances of samples and their sum); and the
machine's steal time and load while it ran. Run it just before and just
after a timing, as in::

    python bench/machine.py && python cli.py compare ... && python bench/machine.py

Usage::

    python bench/machine.py [--gb 1.0] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402


def cpu_times() -> tuple[float, float]:
    """User and system CPU seconds of this process so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime, r.ru_stime


def machine_ticks() -> dict[str, int] | None:
    """The machine's CPU time so far from ``/proc/stat`` (user, system, idle, steal; clock ticks), if readable."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    values = [int(f) for f in fields]
    return {"user": values[0] + values[1], "system": values[2], "idle": values[3],
            "steal": values[7] if len(values) > 7 else 0}


def first_touch(gb: float) -> dict[str, float]:
    """User and system CPU-seconds per GB of touching new memory, then of writing the same memory again."""
    n = int(gb * 1e9) // 8
    u0, s0 = cpu_times()
    block = np.empty(n)  # pages are the kernel's until touched
    block.fill(1.0)
    u1, s1 = cpu_times()
    block.fill(2.0)
    u2, s2 = cpu_times()
    del block
    return {"first_user": (u1 - u0) / gb, "first_system": (s1 - s0) / gb,
            "again_user": (u2 - u1) / gb, "again_system": (s2 - s1) / gb}


def compute_workload(repeats: int) -> float:
    """Best CPU seconds of a fixed workload: Euclidean distances between 100 samples of 2 000 windows, summed."""
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(2000, 100, 2))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        total = 0.0
        for chunk in np.array_split(samples, 20):
            d = chunk[:, :, None, :] - chunk[:, None, :, :]
            total += float(np.sqrt((d * d).sum(axis=-1)).sum())
        best = min(best, time.process_time() - t0)
    assert np.isfinite(total)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gb", type=float, default=1.0, help="new memory to touch (GB)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats of the compute workload (the best counts)")
    args = parser.parse_args(argv)
    if args.gb <= 0 or args.repeats < 1:
        parser.error("--gb must be > 0 and --repeats >= 1")
    ticks0, t0 = machine_ticks(), time.perf_counter()
    touch = first_touch(args.gb)
    workload = compute_workload(args.repeats)
    wall, ticks1 = time.perf_counter() - t0, machine_ticks()
    print(f"first touch of {args.gb:g} GB of new memory: {touch['first_system']:.2f} s system + "
          f"{touch['first_user']:.2f} s user per GB; written again: {touch['again_system']:.2f} s system + "
          f"{touch['again_user']:.2f} s user per GB")
    print(f"fixed compute workload (sample distances, one thread): {workload:.3f} CPU-s, best of {args.repeats}")
    if ticks0 is not None and ticks1 is not None:
        hz = os.sysconf("SC_CLK_TCK")
        delta = {k: (ticks1[k] - ticks0[k]) / hz for k in ticks0}
        cores = os.cpu_count() or 1
        print(f"machine over these {wall:.1f} s on {cores} cores: steal {delta['steal']:.2f} s, "
              f"idle {delta['idle']:.1f} s, load average (1 min) {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
