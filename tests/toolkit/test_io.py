"""File plumbing: the output lock, the sweep of stale temporary files and reading .npz arrays in one pass."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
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


# ------------------------------------------------------------ read_npz_arrays
def _npz_file(path, compressed=False, **arrays):
    (np.savez_compressed if compressed else np.savez)(path, **arrays)
    return path


NPZ_ARRAYS = {
    "big": np.random.default_rng(0).normal(size=(300, 7, 2)),
    "fortran": np.asfortranarray(np.arange(12.0).reshape(3, 4)),
    "small32": np.arange(5, dtype=np.float32),
    "ints": np.arange(7, dtype=np.int64),
    "flags": np.array([True, False, True]),
    "scalar": np.float64(2.5),
    "empty": np.zeros((0, 3)),
}


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_arrays_are_those_np_load_reads(tmp_path, compressed):
    from toolkit._io import NPZ_ALIGNMENT, read_npz_arrays

    path = _npz_file(tmp_path / "a.npz", compressed, **NPZ_ARRAYS)
    got = read_npz_arrays(path, [*NPZ_ARRAYS, "absent"])
    assert set(got) == set(NPZ_ARRAYS)  # a name the file lacks is left out
    with np.load(path) as npz:
        for name in NPZ_ARRAYS:
            want = npz[name]
            assert got[name].dtype == want.dtype and got[name].shape == want.shape
            np.testing.assert_array_equal(got[name], want)
            assert got[name].flags.f_contiguous == want.flags.f_contiguous
            assert got[name].flags.writeable and got[name].flags.aligned
    got["big"][0, 0, 0] = 7.0  # writable: the caller owns it
    if not compressed:
        assert got["big"].ctypes.data % NPZ_ALIGNMENT == 0  # the largest array is aligned for vector loops
        assert got["big"].base is not None  # a view into the one buffer the file was read into, not a copy


def test_npz_arrays_are_made_only_after_the_check_passes(tmp_path):
    from toolkit._io import read_npz_arrays

    path = _npz_file(tmp_path / "a.npz", **NPZ_ARRAYS)
    seen = []

    def refuse(buffer):
        seen.append(bytes(buffer))
        raise ValueError("checksum does not match")

    with pytest.raises(ValueError, match="checksum"):
        read_npz_arrays(path, NPZ_ARRAYS, check=refuse)
    assert seen == [path.read_bytes()]  # it saw the whole file, byte for byte
    (tmp_path / "bad.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(Exception) as info:
        read_npz_arrays(tmp_path / "bad.npz", ["big"])
    assert isinstance(info.value, (ValueError, OSError))


def test_npz_arrays_without_names_are_every_member_in_the_files_order(tmp_path):
    from toolkit._io import read_npz_arrays

    path = _npz_file(tmp_path / "a.npz", **NPZ_ARRAYS)
    got = read_npz_arrays(path, None)
    assert list(got) == list(NPZ_ARRAYS)
    for name, want in NPZ_ARRAYS.items():
        np.testing.assert_array_equal(got[name], want)
