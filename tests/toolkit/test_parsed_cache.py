"""The parsed-rows cache: a large file is parsed once, later reads map it; a damaged entry is never served."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

import toolkit.data.parsed as parsed
from toolkit.data.recordings import _read_exact, read_trajectory_file


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv(parsed.PARSED_CACHE_ENV_VAR, str(tmp_path / "parsed"))
    monkeypatch.setattr(parsed, "PARSED_CACHE_MIN_BYTES", 0)  # every file counts as large here
    return tmp_path / "parsed"


@pytest.fixture
def data_file(tmp_path) -> Path:
    rng = np.random.default_rng(0)
    rows = [(10.0 * f, float(p), *rng.normal(size=2)) for f in range(30) for p in range(1, 6)]
    path = tmp_path / "big.txt"
    path.write_text("".join(f"{f:.1f}\t{p:.1f}\t{x:.6f}\t{y:.6f}\n" for f, p, x, y in rows))
    return path


def test_a_second_read_maps_the_rows_kept_by_the_first(cache, data_file, monkeypatch):
    first = read_trajectory_file(data_file)
    assert len(list(cache.glob("*.npy"))) == 1 and len(list(cache.glob("*.json"))) == 1
    monkeypatch.setattr("toolkit.data.recordings._parse", lambda p: pytest.fail("parsed again"))
    second = read_trajectory_file(data_file)
    assert isinstance(second, np.memmap) and not second.flags.writeable
    np.testing.assert_array_equal(second, first)
    np.testing.assert_array_equal(second, _read_exact(data_file))


@pytest.mark.parametrize("damage", ["rows", "meta", "truncated", "other_file"])
def test_a_damaged_entry_is_reported_moved_aside_and_parsed_again(damage, cache, data_file, caplog):
    expected = read_trajectory_file(data_file)
    npy, meta = next(cache.glob("*.npy")), next(cache.glob("*.json"))
    if damage == "rows":  # one value changed, the file still a valid .npy
        rows = np.load(npy)
        rows[7, 2] += 1.0
        np.save(npy, rows)
    elif damage == "meta":
        doc = json.loads(meta.read_text())
        doc["shape"] = [1, 4]
        meta.write_text(json.dumps(doc))
    elif damage == "truncated":
        npy.write_bytes(npy.read_bytes()[:200])
    else:
        doc = json.loads(meta.read_text())
        doc["source_sha256"] = "0" * 64
        meta.write_text(json.dumps(doc))
    with caplog.at_level(logging.WARNING, logger="toolkit.data.parsed"):
        again = read_trajectory_file(data_file)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "\n" not in warnings[0] and npy.name in warnings[0] and "moved aside" in warnings[0]
    np.testing.assert_array_equal(again, expected)
    assert len(list(cache.glob("*.damaged-*"))) == 2  # kept for inspection
    np.testing.assert_array_equal(read_trajectory_file(data_file), expected)  # a fresh entry, served


def test_small_files_and_a_disabled_cache_are_not_kept(tmp_path, data_file, monkeypatch):
    monkeypatch.setenv(parsed.PARSED_CACHE_ENV_VAR, str(tmp_path / "parsed"))
    read_trajectory_file(data_file)  # far below the size threshold
    monkeypatch.setattr(parsed, "PARSED_CACHE_MIN_BYTES", 0)
    monkeypatch.setenv(parsed.PARSED_CACHE_ENV_VAR, "off")
    read_trajectory_file(data_file)
    assert not (tmp_path / "parsed").exists()
