"""Whether a process still runs, for the tests of runs that must end every process they start."""

from __future__ import annotations


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is no zombie (read from ``/proc``)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
