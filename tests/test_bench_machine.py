"""bench/machine.py: the machine's state printed beside a timing."""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import machine  # noqa: E402


def test_it_prints_first_touch_compute_and_steal(capsys) -> None:
    assert machine.main(["--gb", "0.05", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    touch = re.search(r"first touch of 0.05 GB of new memory: ([\d.]+) s system \+ ([\d.]+) s user per GB; "
                      r"written again: ([\d.]+) s system \+ ([\d.]+) s user per GB", out)
    assert touch, out
    assert float(touch[1]) + float(touch[2]) > 0.0  # touching 50 MB is not free
    work = re.search(r"fixed compute workload \(sample distances, one thread\): ([\d.]+) CPU-s, best of 1", out)
    assert work and float(work[1]) > 0.0, out
    if Path("/proc/stat").exists():
        assert re.search(r"steal [\d.]+ s, idle [\d.]+ s, load average \(1 min\) [\d.]+", out), out


def test_the_machine_ticks_count_up() -> None:
    if not Path("/proc/stat").exists():
        pytest.skip("no /proc/stat on this system")
    a = machine.machine_ticks()
    start = time.process_time()
    while time.process_time() - start < 0.1:  # ten clock ticks of this process's CPU at least
        sum(i * i for i in range(10_000))
    b = machine.machine_ticks()
    assert set(a) == {"user", "system", "idle", "steal"}
    assert all(b[k] >= a[k] for k in a)
    assert b["user"] + b["system"] > a["user"] + a["system"]


@pytest.mark.parametrize("args", [["--gb", "0"], ["--repeats", "0"]])
def test_bad_sizes_are_refused(args) -> None:
    with pytest.raises(SystemExit) as exc:
        machine.main(args)
    assert exc.value.code == 2
