"""What the toolkit writes and shows, under attack: records, files, paths, terminals and spreadsheets.

Each test names the break it guards against: a stored record that serves
JSON its checksum does not cover, an output that overwrites an input of the
same run (or a file the toolkit did not write), a name that walks out of the
output directory, a name that drives the terminal, and a name that a
spreadsheet runs as a formula.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from toolkit.results.result import make_result
from toolkit.results.store import ResultStore


# ----------------------------------------------------------------- the record's checksum covers its JSON
def _stored(tmp_path: Path) -> tuple[ResultStore, str, Path]:
    """A store holding one record whose ADE and FDE differ in every window."""
    peds = np.array(["a", "a", "b", "c"])
    record = make_result("eth", "within", "p", agents=peds, n_windows=4, fit_seconds=1.0,
                         values={"ade": np.array([0.1, 0.2, 0.3, 0.4]), "fde": np.array([1.0, 2.0, 3.0, 4.0])})
    record.status = "ok"
    store = ResultStore(tmp_path / "store")
    store.put(record)
    return store, record.key, tmp_path / "store" / f"{record.key}.json"


def _edit(path: Path, change) -> None:
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("edit", ["swap_metric_arrays", "fit_seconds", "error", "seconds"])
def test_an_edited_record_json_is_refused_as_damaged(edit, tmp_path, caplog):
    store, key, path = _stored(tmp_path)
    assert store.get(key).values["ade"].tolist() == [0.1, 0.2, 0.3, 0.4]  # served as written

    def change(doc):
        if edit == "swap_metric_arrays":
            doc["metric_arrays"]["ade"], doc["metric_arrays"]["fde"] = doc["metric_arrays"]["fde"], \
                doc["metric_arrays"]["ade"]
        elif edit == "fit_seconds":
            doc["facts"]["fit_seconds"] = 0.001
        elif edit == "error":
            doc["error"] = "=HYPERLINK(\"http://example.com\")"
        else:
            doc["seconds"] = 12345.0

    _edit(path, change)
    with caplog.at_level(logging.WARNING, logger="toolkit.results.store"):
        assert store.get(key) is None
    assert any("damaged" in r.getMessage() and "checksum" in r.getMessage() for r in caplog.records)
    assert not path.exists() and any((tmp_path / "store" / "damaged").iterdir())  # moved aside, kept


def test_a_record_read_back_untouched_is_served_whole(tmp_path):
    store, key, _ = _stored(tmp_path)
    back = store.get(key)
    assert back.values["fde"].tolist() == [1.0, 2.0, 3.0, 4.0] and back.fact("fit_seconds") == 1.0


# ----------------------------------------------------------------- CSV cells a spreadsheet would run
FORMULAS = ["=1+1", "+cmd|' /C calc'!A0", "-2+3", "@SUM(A1:A2)", "\tTAB", "\rCR", "'quoted", "=HYPERLINK(\"x\")"]


def _formula_rows() -> list[dict]:
    return [{"dataset": text, "protocol": "within", "predictor": f"p{i}", "sweep_value": -0.5, "ade": -1.25,
             "error": text, "seeds": "-1"} for i, text in enumerate(FORMULAS)]


COLUMNS = ["dataset", "protocol", "predictor", "sweep_value", "ade", "error", "seeds"]


def test_text_cells_that_start_a_formula_are_quoted_and_numbers_stay_numbers(tmp_path):
    import csv
    import io

    from toolkit.results.leaderboard import csv_text

    cells = list(csv.reader(io.StringIO(csv_text(_formula_rows(), COLUMNS), newline="")))[1:]
    for text, row in zip(FORMULAS, cells):
        assert row[0] == "'" + text and row[5] == "'" + text  # a text cell, as spreadsheets expect
        assert (row[3], row[4]) == ("-0.5", "-1.25")  # negative numbers are numbers, unquoted
        assert row[6] == "-1"  # text that is a number stays a number
    assert all(not c.startswith(("=", "+", "-", "@", "\t", "\r")) for row in cells for c in (row[0], row[5]))


def test_the_toolkits_reader_gives_the_original_text_back(tmp_path):
    from toolkit.results.leaderboard import read_leaderboard, write_csv

    path = write_csv(_formula_rows(), tmp_path / "lb.csv", COLUMNS)
    back = read_leaderboard(path)
    assert [r["dataset"] for r in back] == FORMULAS and [r["error"] for r in back] == FORMULAS
    assert all(r["sweep_value"] == -0.5 and r["ade"] == -1.25 and r["seeds"] == "-1" for r in back)


def test_the_printed_csv_quotes_formulas_too():
    import csv
    import io

    from toolkit.reporting.view import ViewOptions, render_leaderboard

    rows = [{**r, "n_windows": 3, "status": "ok"} for r in _formula_rows()]
    text = render_leaderboard(rows, ViewOptions(fmt="csv", metrics=["ade"]))
    cells = list(csv.DictReader(io.StringIO(text, newline="")))
    assert sorted(r["dataset"] for r in cells) == sorted("'" + t for t in FORMULAS)
    assert {r["ade"] for r in cells} == {"-1.25"}
