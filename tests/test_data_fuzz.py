"""Property-based tests of the loader and the windowing on generated malformed files.

Whatever the bytes, the loader either returns windows that are valid (finite,
of the promised shapes) or raises the toolkit's DataError naming the file and
a line number; never any other exception.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from toolkit.data.cutting import social_gan_windows, track_windows
from toolkit.data.recordings import load_recording
from toolkit.errors import DataError

LINE_REF = re.compile(r"\.(txt|csv):\d+: ")

frames = st.one_of(
    st.integers(-50, 400).map(lambda k: float(10 * k)),
    st.sampled_from([1e18, -1e18, 1e300, -0.0, 2.5e9]),
)
coords = st.one_of(st.floats(-1e3, 1e3, allow_nan=False, width=32), st.sampled_from([0.0, 1e-300, 1e250]))
rows = st.lists(st.tuples(frames, st.integers(0, 6).map(float), coords, coords), min_size=0, max_size=60)


def render(rs, sep: str) -> list[str]:
    return [sep.join(f"{v!r}" for v in r) for r in rs]


corruptions = st.sampled_from(
    ["none", "truncate", "mixed_sep", "dup", "bad_bytes", "extra_col", "text", "nan", "blank", "single_row_track"]
)


def corrupt(lines: list[str], how: str, where: int, sep: str) -> bytes:
    lines = list(lines)
    i = where % (len(lines) + 1)
    if how == "truncate" and lines:
        j = min(i, len(lines) - 1)
        lines[j] = lines[j][: max(1, len(lines[j]) // 2)]
    elif how == "mixed_sep" and lines:
        j = min(i, len(lines) - 1)
        lines[j] = lines[j].replace(sep, "," if sep != "," else "\t", 1)
    elif how == "dup" and lines:
        lines.insert(i, lines[min(i, len(lines) - 1)])
    elif how == "extra_col":
        lines.insert(i, sep.join(["10.0", "1.0", "2.0", "3.0", "4.0"]))
    elif how == "text":
        lines.insert(i, sep.join(["10.0", "one", "2.0", "3.0"]))
    elif how == "nan":
        lines.insert(i, sep.join(["10.0", "1.0", "nan", "3.0"]))
    elif how == "blank":
        lines.insert(i, "   ")
    elif how == "single_row_track":
        lines.insert(i, sep.join(["990.0", "99.0", "1.0", "1.0"]))
    data = ("\n".join(lines) + "\n").encode("utf-8")
    if how == "bad_bytes":
        k = (where * 7) % (len(data) + 1)
        data = data[:k] + b"\xff\xfe\x80" + data[k:]
    return data


@pytest.mark.slow
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rs=rows, how=corruptions, where=st.integers(0, 1000), fmt=st.sampled_from(["tab", "space", "csv"]),
       obs_len=st.integers(2, 4), pred_len=st.integers(1, 3))
def test_loader_returns_valid_windows_or_a_data_error(rs, how, where, fmt, obs_len, pred_len):
    sep = {"tab": "\t", "space": "  ", "csv": ","}[fmt]
    lines = render(rs, sep)
    if fmt == "csv":
        lines = ["frame,agent_id,x,y"] + lines
    data = corrupt(lines, how, where, sep)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("rec.csv" if fmt == "csv" else "rec.txt")
        path.write_bytes(data)
        try:
            rec = load_recording(path)
        except DataError as exc:
            msg = str(exc)
            assert "\n" not in msg
            assert LINE_REF.search(msg), f"no line number in {msg!r}"
            return
        assert rec.rows.ndim == 2 and rec.rows.shape[1] == 4 and np.isfinite(rec.rows).all()
        for windows in (track_windows(rec, obs_len, pred_len), social_gan_windows(rec, obs_len, pred_len)):
            n = len(windows)
            assert windows.obs.shape == (n, obs_len, 2)
            assert windows.future.shape == (n, pred_len, 2)
            assert np.isfinite(windows.obs).all() and np.isfinite(windows.future).all()
            assert windows.agent.shape == (n,)


def test_duplicate_rows_name_both_lines(tmp_path: Path) -> None:
    p = tmp_path / "dup.txt"
    p.write_text("10\t1\t0.0\t0.0\n20\t1\t1.0\t0.0\n10\t1\t5.0\t5.0\n")
    try:
        load_recording(p)
    except DataError as exc:
        assert "dup.txt:3:" in str(exc) and "line 1" in str(exc)
    else:
        raise AssertionError("duplicate rows were accepted")


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rs=rows, how=corruptions, where=st.integers(0, 100), fmt=st.sampled_from(["tab", "space", "csv", "csv_header"]))
def test_the_fast_reader_gives_exactly_the_rows_of_the_line_by_line_reader(rs, how, where, fmt):
    from toolkit.data.recordings import _read_exact, _read_plain_numeric

    sep = {"tab": "\t", "space": " ", "csv": ",", "csv_header": ","}[fmt]
    data = corrupt(render(rs, sep), how, where, sep)
    if fmt == "csv_header":
        data = b"frame,agent_id,x,y\n" + data
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("f.csv" if fmt.startswith("csv") else "f.txt")
        path.write_bytes(data)
        fast = _read_plain_numeric(path)
        try:
            exact = _read_exact(path)
        except DataError:
            exact = None
        if fast is not None:  # the fast path only ever accepts what the exact reader reads, identically
            assert exact is not None
            np.testing.assert_array_equal(fast, exact)
        elif how == "none" and rs and exact is not None and len(set((r[0], r[1]) for r in rs)) == len(rs):
            raise AssertionError("a plain numeric file should take the fast path")
