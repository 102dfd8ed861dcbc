"""Where a run's files go: every path of a leaderboard and of the reproduction report, built here only.

Next to a leaderboard ``<dir>/<stem>.csv`` (``compare``, ``sweep``)::

    <dir>/<stem>.csv              the leaderboard
    <dir>/<stem>.steps.csv        per-step curves
    <dir>/<stem>.baseline.csv     paired differences to a baseline (with --baseline)
    <dir>/<stem>.figures/         figures drawn from the saved results
    <dir>/<stem>.html             the HTML report (``report``; its figures in <stem>.figures/)
    <dir>/<stem>.runs/store/      the results store (one record per finished job)
    <dir>/<stem>.runs/logs/       per-job logs of the local backend
    <dir>/<stem>.runs/failed/<run>/   one run's failed jobs' records and its workers' hand-over files
    <dir>/<stem>.runs/manifest.json   which stored jobs make up the leaderboard
    <dir>/<stem>.runs/.lock       held by the run using the directory (one at a time)

The reproduction report's directory holds one such leaderboard per protocol
(``table1_<protocol>.csv``), ``figures/``, ``report.html`` and ``report.md``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from toolkit._io import ATOMIC_TEMP_PATTERN, atomic_write_text, sweep_stale_files
from toolkit.errors import DataMissingError
from toolkit.names import named_file

__all__ = ["RunDirectory", "ReportDirectory"]


@dataclass(frozen=True)
class RunDirectory:
    """Every path of the run behind one leaderboard CSV.

    Parameters
    ----------
    leaderboard : str or Path
        The leaderboard CSV (need not exist yet).
    """

    leaderboard: Path
    run_id: str = ""

    def __init__(self, leaderboard: str | Path, run_id: str = ""):
        object.__setattr__(self, "leaderboard", Path(leaderboard))
        object.__setattr__(self, "run_id", str(run_id))

    def for_new_run(self) -> RunDirectory:
        """The same directory for one new run: its own ``failed/<run id>/`` (UTC time and process id)."""
        return RunDirectory(self.leaderboard, f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{os.getpid()}")

    def _beside(self, suffix: str) -> Path:
        return self.leaderboard.parent / f"{self.leaderboard.stem}{suffix}"

    @property
    def steps(self) -> Path:
        """``<stem>.steps.csv``: the per-step curves."""
        return self._beside(".steps.csv")

    @property
    def baseline(self) -> Path:
        """``<stem>.baseline.csv``: the paired differences to a baseline."""
        return self._beside(".baseline.csv")

    @property
    def figures(self) -> Path:
        """``<stem>.figures/``: the default directory of figures."""
        return self._beside(".figures")

    @property
    def report(self) -> Path:
        """``<stem>.html``: the default HTML report of the leaderboard."""
        return self._beside(".html")

    @property
    def run_dir(self) -> Path:
        """``<stem>.runs/``: the store, logs, failed jobs and the manifest."""
        return self._beside(".runs")

    @property
    def store(self) -> Path:
        """``<stem>.runs/store/``: the results store."""
        return self.run_dir / "store"

    @property
    def logs(self) -> Path:
        """``<stem>.runs/logs/``: per-job logs."""
        return self.run_dir / "logs"

    @property
    def failed(self) -> Path:
        """``<stem>.runs/failed/<run id>/``: this run's records of failed jobs (retried by the next run).

        Each run has its own folder, so no run touches another's files.
        """
        base = self.run_dir / "failed"
        return base / self.run_id if self.run_id else base

    @property
    def lock(self) -> Path:
        """``<stem>.runs/.lock``: held by the run using the directory."""
        return self.run_dir / ".lock"

    def sweep_debris(self, older_than: float) -> list[Path]:
        """Delete what killed processes left behind before ``older_than`` (seconds since the epoch).

        Temporary files of interrupted atomic writes (in the run directory, the
        figures and beside the leaderboard), the local backend's job lists and
        progress files. Call it while holding :attr:`lock`.
        """
        removed = sweep_stale_files(self.run_dir, [ATOMIC_TEMP_PATTERN, ".jobs-*.json", ".*.progress.json"],
                                    older_than)
        removed += sweep_stale_files(self.figures, [ATOMIC_TEMP_PATTERN], older_than)
        beside = [f".{p.name}.*.tmp" for p in (self.leaderboard, self.steps, self.baseline)]
        removed += sweep_stale_files(self.leaderboard.parent, beside, older_than, recursive=False)
        runs = self.run_dir / "failed"
        for folder in sorted(runs.iterdir()) if runs.is_dir() else []:
            try:  # the folders of earlier runs that kept no failure record
                if folder.is_dir() and folder.stat().st_mtime < older_than and not any(folder.iterdir()):
                    folder.rmdir()
            except OSError:
                continue
        return removed

    @property
    def manifest(self) -> Path:
        """``<stem>.runs/manifest.json``: the job keys behind the leaderboard."""
        return self.run_dir / "manifest.json"

    def write_manifest(self, keys: list[str]) -> Path:
        """Record which stored jobs make up the leaderboard (read by the figures), atomically."""
        return atomic_write_text(self.manifest, json.dumps({"leaderboard": str(self.leaderboard), "jobs": keys},
                                                           indent=1))

    def read_manifest(self) -> list[str]:
        """The job keys behind the leaderboard.

        Raises
        ------
        DataMissingError
            When there is no manifest (the run never finished, or the files were moved apart).
        """
        if not self.manifest.is_file():
            raise DataMissingError(f"no job records for {self.leaderboard} (expected {self.manifest}); "
                                   "run the command again")
        return list(json.loads(self.manifest.read_text(encoding="utf-8"))["jobs"])


@dataclass(frozen=True)
class ReportDirectory:
    """Every path of the reproduction report under ``root``."""

    root: Path

    def __init__(self, root: str | Path):
        object.__setattr__(self, "root", Path(root))

    def leaderboard(self, protocol: str) -> RunDirectory:
        """The run of Table 1's setting under ``protocol``: ``table1_<protocol>.csv`` and its side files."""
        return RunDirectory(named_file(self.root, "table1", protocol, suffix=".csv"))

    @property
    def figures(self) -> Path:
        """``figures/``: the report's figures (the Markdown report links them)."""
        return self.root / "figures"

    @property
    def html(self) -> Path:
        """``report.html``: self-contained, figures embedded."""
        return self.root / "report.html"

    @property
    def markdown(self) -> Path:
        """``report.md``: figures as files next to it."""
        return self.root / "report.md"
