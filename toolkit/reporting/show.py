"""Show saved results again, without recomputing: the leaderboard and, where it was written, the baseline table."""

from __future__ import annotations

from pathlib import Path

from toolkit.errors import ConfigError
from toolkit.reporting.view import ViewOptions, render_baseline, render_leaderboard
from toolkit.results.layout import RunDirectory
from toolkit.results.leaderboard import read_leaderboard

__all__ = ["show_results"]


def show_results(csv_path: str | Path, options: ViewOptions | None = None, *, baseline: bool = True) -> str:
    """The printed form of a saved leaderboard (or sweep) CSV, as ``compare`` printed it.

    Parameters
    ----------
    csv_path : str or Path
        A CSV written by ``compare``, ``sweep`` or ``reproduce``.
    options : ViewOptions, optional
        Format, metrics, intervals, width.
    baseline : bool
        In the ``table`` format, add the paired differences of
        ``<out>.baseline.csv`` when that file exists.

    Raises
    ------
    DataMissingError
        When the CSV does not exist.
    ConfigError
        When it has no rows.
    """
    options = options or ViewOptions()
    rows = read_leaderboard(csv_path)
    if not rows:
        raise ConfigError(f"{csv_path} has no rows to show")
    text = render_leaderboard(rows, options)
    base_csv = RunDirectory(csv_path).baseline
    if baseline and options.fmt == "table" and base_csv.is_file():
        text += "\n\n" + render_baseline(read_leaderboard(base_csv), width=options.width, color=options.color)
    return text
