"""Compare two leaderboard CSVs cell by cell: are the numbers the same?

Used to show that a change which should not move any number (a
restructuring, a new backend) did not: run the same ``compare`` with two
checkouts, then

    python bench/same_numbers.py before/leaderboard.csv after/leaderboard.csv

Rows are matched by their identity columns (every column whose values are not
numbers, plus the split columns); numeric cells are compared with a relative
tolerance (``--rtol``, default 0: bit for bit as printed in the CSV). Columns
that measure the clock, the machine, the toolkit's version or the forecast cache are left out
(``--ignore`` adds more). Prints one line per differing cell (up to
``--show``) and a summary; exits 1 when a cell differs or a row or column is
missing on one side, unless the column is named by ``--expect-new``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

# Columns that differ between two runs of the same computation by nature.
CLOCK_COLUMNS = {
    "fit_seconds",
    "predict_seconds",
    "score_seconds",
    "seconds",
    "fit_info",
    "created_at",
    "toolkit_version",
    "started_at",
    "finished_at",
    "cpu_seconds",
    "peak_rss_mb",
    "forecast_cached",
}


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _read(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        return list(reader.fieldnames or []), list(reader)


def _identity_columns(columns: list[str], rows: list[dict[str, str]], skip: set[str]) -> list[str]:
    keys = []
    for column in columns:
        if column in skip:
            continue
        values = [row[column] for row in rows if row[column] != ""]
        if values and all(_number(value) is None for value in values):
            keys.append(column)
    return keys


def compare(before: Path, after: Path, rtol: float, ignore: set[str], expect_new: set[str], show: int) -> int:
    columns_a, rows_a = _read(before)
    columns_b, rows_b = _read(after)
    skip = CLOCK_COLUMNS | ignore
    only_a = [c for c in columns_a if c not in columns_b and c not in skip]
    only_b = [c for c in columns_b if c not in columns_a and c not in skip]
    problems = 0
    for column in only_a:
        print(f"column only in {before}: {column}")
        problems += 1
    for column in only_b:
        print(f"column only in {after}: {column}" + (" (expected)" if column in expect_new else ""))
        problems += column not in expect_new
    shared = [c for c in columns_a if c in columns_b and c not in skip]
    keys = _identity_columns(shared, rows_a + rows_b, skip)

    def key(row: dict[str, str]) -> tuple[str, ...]:
        return tuple(row[c] for c in keys)

    index_b: dict[tuple[str, ...], dict[str, str]] = {}
    for row in rows_b:
        index_b[key(row)] = row
    seen = set()
    cells = same = differ = 0
    worst = 0.0
    for row_a in rows_a:
        k = key(row_a)
        row_b = index_b.get(k)
        if row_b is None:
            print(f"row only in {before}: {dict(zip(keys, k, strict=True))}")
            problems += 1
            continue
        seen.add(k)
        for column in shared:
            if column in keys:
                continue
            a, b = row_a[column], row_b[column]
            cells += 1
            if a == b:
                same += 1
                continue
            x, y = _number(a), _number(b)
            if x is not None and y is not None and (
                (math.isnan(x) and math.isnan(y)) or abs(x - y) <= rtol * max(abs(x), abs(y))
            ):
                same += 1
                continue
            differ += 1
            if x is not None and y is not None and max(abs(x), abs(y)) > 0:
                worst = max(worst, abs(x - y) / max(abs(x), abs(y)))
            if differ <= show:
                print(f"differs: {dict(zip(keys, k, strict=True))} {column}: {a!r} -> {b!r}")
    for k in index_b:
        if k not in seen:
            print(f"row only in {after}: {dict(zip(keys, k, strict=True))}")
            problems += 1
    print(
        f"{len(rows_a)} rows, {len(shared) - len(keys)} compared columns, {cells} cells: "
        f"{same} same, {differ} differ (largest relative difference {worst:.3g}); "
        f"identity columns: {', '.join(keys)}"
    )
    return 1 if differ or problems else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--rtol", type=float, default=0.0, help="relative tolerance per cell (default 0)")
    parser.add_argument("--ignore", default="", help="comma-separated columns to leave out")
    parser.add_argument("--expect-new", default="", help="comma-separated columns that only the second CSV has")
    parser.add_argument("--show", type=int, default=20, help="differing cells printed (default 20)")
    args = parser.parse_args(argv)
    split = lambda text: {part for part in text.split(",") if part}  # noqa: E731
    return compare(args.before, args.after, args.rtol, split(args.ignore), split(args.expect_new), args.show)


if __name__ == "__main__":
    sys.exit(main())
