"""Every process a worker started, at any depth, even those that left its process group or session.

A plug-in may start a process in a session of its own (``start_new_session=True``,
``os.setsid``, ``os.setpgid``): killing the worker's process group then misses
it, and it outlives the run. The local backend therefore

- makes each worker a *child subreaper* (Linux ``prctl(PR_SET_CHILD_SUBREAPER)``):
  a descendant whose parent ends is re-parented to the worker, not to init,
  so it stays in the worker's process tree;
- records the worker's process tree while it runs (:class:`ProcessTree`,
  polled by the parent with the worker's progress), each process by its id and
  start time, so that a process id reused by an unrelated process is never
  killed;
- kills every recorded process still alive when the worker ends, is killed or
  times out (the worker kills its own descendants too when it ends normally).

A worker leads a session of its own, so whatever stayed in that session
(children that only left the process group) is killed with it too, recorded
or not. The record is as fresh as the last poll (every ``POLL_SECONDS`` of
:mod:`toolkit.runs.local`, 0.2 s; polls of several workers share one reading
of ``/proc``): a process started in a *session* of its own less than that
before its worker dies by itself (``os._exit``, a crash) can be missed, since
a dead worker's orphans go to init. A timeout or an interrupt polls once more
before it kills. (No cgroup is used: that needs a writable cgroup v2 subtree
delegated to the user, which hosts on cgroup v1 and many containers do not
have, and which a process cannot count on without systemd's help.)

The ``inline`` backend, which runs jobs in the runner's own process, ends each
group of jobs with :func:`ending_new_descendants`: the processes started
during the group (recorded while it runs) are killed when it ends; those that
were there before are left alone. (Dask workers run several tasks at once in
one process, so that the processes of one cannot be told from another's:
there nothing is killed.)

Processes are read from ``/proc`` (Linux), else through ``psutil`` when it is
installed; elsewhere only the process group is killed.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "SHARED_SECONDS", "ProcessTree", "become_subreaper", "descendants", "ending_new_descendants", "kill_descendants",
    "session_members",
]

_PR_SET_CHILD_SUBREAPER = 36
_PROC = Path("/proc")


def become_subreaper(on: bool = True) -> bool:
    """Make this process the reaper of its orphaned descendants (Linux), or no longer (``on=False``);
    ``False`` where that is not possible."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


SHARED_SECONDS = 0.15  # polls this close together share one reading of the process table
_shared_lock = threading.Lock()
_shared: tuple[float, dict[int, tuple[int, str]]] = (float("-inf"), {})


def _table(max_age: float = 0.0) -> dict[int, tuple[int, str]]:
    """Every living process: id to (parent id, start time), from ``/proc`` or psutil (``{}`` when neither answers).

    A reading at most ``max_age`` seconds old is reused: the runner polls the tree of each of its workers, and one
    reading of ``/proc`` (a few milliseconds per hundred processes) serves them all.
    """
    global _shared
    with _shared_lock:
        if max_age > 0 and time.monotonic() - _shared[0] <= max_age:  # 0: always a reading of now
            return _shared[1]
        out = _read_table()
        _shared = (time.monotonic(), out)
        return out


def _read_table() -> dict[int, tuple[int, str]]:
    out: dict[int, tuple[int, str]] = {}
    if _PROC.is_dir():
        with os.scandir(_PROC) as entries:
            for entry in entries:
                if not entry.name.isdigit():
                    continue
                try:
                    with open(f"/proc/{entry.name}/stat", "rb") as fh:
                        stat = fh.read()
                except OSError:  # ended meanwhile
                    continue
                fields = stat.rsplit(b")", 1)[-1].split()
                if len(fields) > 19 and fields[0] != b"Z":
                    out[int(entry.name)] = (int(fields[1]), fields[19].decode())
        return out
    try:
        import psutil  # optional: installed with the dask extra
    except ImportError:
        return out
    for p in psutil.process_iter(["ppid", "create_time", "status"]):
        if p.info["status"] != psutil.STATUS_ZOMBIE:
            out[p.pid] = (int(p.info["ppid"] or 0), repr(p.info["create_time"]))
    return out


def _tree(root: int, max_age: float = 0.0) -> dict[int, tuple[int, str]]:
    """The living descendants of process ``root``, at any depth: id to (parent id, start time)."""
    table = _table(max_age)
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    out: dict[int, tuple[int, str]] = {}
    todo = list(children.get(root, ()))
    while todo:
        pid = todo.pop()
        if pid in out or pid == root:
            continue
        out[pid] = table[pid]
        todo.extend(children.get(pid, ()))
    return out


def descendants(root: int, max_age: float = 0.0) -> dict[int, str]:
    """The living descendants of process ``root``, at any depth: id to start time (from a reading of the process
    table at most ``max_age`` seconds old)."""
    return {pid: started for pid, (_, started) in _tree(root, max_age).items()}


def _kill(processes: dict[int, str], reap: bool = False) -> int:
    """SIGKILL each process that still runs with the start time recorded; the number killed.

    With ``reap``, those that are this process's children are waited for (no zombies left).
    """
    if not processes:
        return 0
    now = _table()
    killed = 0
    for pid, started in processes.items():
        if pid in now and now[pid][1] == started:
            try:
                os.kill(pid, signal.SIGKILL)
                killed += 1
            except (ProcessLookupError, PermissionError):
                continue
            if reap and now[pid][0] == os.getpid():
                try:
                    os.waitpid(pid, 0)
                except ChildProcessError:  # reaped meanwhile (by its Popen)
                    pass
    return killed


def kill_descendants(root: int) -> int:
    """Kill every living descendant of ``root`` (this process's own, when it ends); the number killed."""
    return _kill(descendants(root))


def session_members(sid: int) -> dict[int, str]:
    """The living processes of session ``sid`` (but its leader): id to start time.

    A process stays in the session of its parent unless it starts one of its own (``setsid``), so the session a
    worker leads holds every descendant that merely left its process group (``os.setpgid``,
    ``process_group=0``), recorded or not, even after the worker died and they were handed to init.
    """
    out: dict[int, str] = {}
    for pid, (_, started) in _table().items():
        if pid == sid:
            continue
        try:
            if os.getsid(pid) == sid:
                out[pid] = started
        except OSError:  # ended meanwhile, or not ours to ask about
            continue
    return out


class ProcessTree:
    """The processes a worker started, recorded while it runs (see the module docstring).

    With ``session``, the worker leads a session of its own, and every process left in that session is killed
    with the recorded ones (see :func:`session_members`).
    """

    def __init__(self, root: int, *, session: bool = False) -> None:
        self.root = root
        self.session = session
        self.seen: dict[int, str] = {}  # id to start time
        self.parents: dict[int, int] = {}  # id to the parent it had when first seen

    def poll(self, max_age: float = 0.0) -> None:
        """Record the worker's descendants living now (from a reading of the process table at most ``max_age``
        seconds old: the runner's polls of several workers share one)."""
        for pid, (ppid, started) in _tree(self.root, max_age).items():
            if self.seen.get(pid) != started:
                self.seen[pid] = started
                self.parents[pid] = ppid

    def kill(self) -> int:
        """Kill every recorded process still alive, the worker's descendants living now and (with ``session``) what
        is left in its session; the number killed."""
        self.poll()
        if self.session:
            for pid, started in session_members(self.root).items():
                self.seen.setdefault(pid, started)
        return _kill(self.seen)


@contextmanager
def ending_new_descendants(poll_seconds: float = 0.2) -> Iterator[ProcessTree]:
    """Kill, on leaving, every descendant of this process started inside the block (recorded while it runs).

    Inside the block this process is the subreaper of its descendants (:func:`become_subreaper`), so that a
    process orphaned by its parent (a daemon) is still among them.
    """
    before = descendants(os.getpid())
    reaper = become_subreaper()
    tree = ProcessTree(os.getpid())
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(poll_seconds):
            tree.poll()

    watcher = threading.Thread(target=watch, name="job-processes", daemon=True)
    watcher.start()
    try:
        yield tree
    finally:
        stop.set()
        watcher.join()
        tree.poll()
        _kill({pid: started for pid, started in tree.seen.items() if before.get(pid) != started}, reap=True)
        if reaper:
            become_subreaper(False)
        me = os.getpid()
        for pid, parent in tree.parents.items():  # orphans handed to this process that ended by themselves
            if parent != me and before.get(pid) != tree.seen[pid]:
                try:
                    os.waitpid(pid, os.WNOHANG)
                except ChildProcessError:  # not a child of this process (or reaped already)
                    pass

