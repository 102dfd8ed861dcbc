"""File plumbing: the output lock and the sweep of stale temporary files."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from toolkit._io import ATOMIC_TEMP_PATTERN, exclusive_lock, sweep_stale_files
from toolkit.errors import BusyError

HOLD = "import sys, time; from toolkit._io import exclusive_lock\n" \
       "with exclusive_lock(sys.argv[1], what='x'):\n    print('held', flush=True); time.sleep(30)\n"


def test_a_second_holder_is_refused_in_one_line_and_a_killed_holder_frees_the_lock(tmp_path: Path) -> None:
    lock = tmp_path / "run" / ".lock"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(lock)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(BusyError) as err:
            with exclusive_lock(lock, what="the run directory run", wait=0.5):
                pass
        message = str(err.value)
        assert "\n" not in message and "in use by another run" in message and f"process {holder.pid}" in message
    finally:
        holder.kill()
        holder.wait()
    with exclusive_lock(lock, what="the run directory run"):  # the kernel dropped the dead holder's lock
        pass


def test_sweep_removes_only_old_matching_files(tmp_path: Path) -> None:
    old, new = time.time() - 3600, time.time()
    files = {
        "store/.k.json.abc.tmp": old, "store/k.json": old, ".jobs-1.json": old,
        "failed/.k.progress.json": old, "store/.k2.npz.xyz.tmp": new,
    }
    for rel, mtime in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x")
        os.utime(tmp_path / rel, (mtime, mtime))
    removed = sweep_stale_files(tmp_path, [ATOMIC_TEMP_PATTERN, ".jobs-*.json", ".*.progress.json"], new - 60)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in removed) == [
        ".jobs-1.json", "failed/.k.progress.json", "store/.k.json.abc.tmp"]
    assert (tmp_path / "store/k.json").exists() and (tmp_path / "store/.k2.npz.xyz.tmp").exists()


def test_sweep_can_stay_in_one_folder(tmp_path: Path) -> None:
    old = time.time() - 3600
    for rel in (".a.csv.1.tmp", "sub/.b.csv.2.tmp"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x")
        os.utime(tmp_path / rel, (old, old))
    removed = sweep_stale_files(tmp_path, [ATOMIC_TEMP_PATTERN], time.time(), recursive=False)
    assert removed == [tmp_path / ".a.csv.1.tmp"] and (tmp_path / "sub/.b.csv.2.tmp").exists()
