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
    # as in the CSV files; a tab or carriage return is shown as an escape on a terminal (and so starts no formula)
    shown = [t.replace("\t", "\\x09").replace("\r", "\\x0d") for t in FORMULAS]
    assert sorted(r["dataset"] for r in cells) == sorted(t if "\\x" in t else "'" + t for t in shown)
    assert all(not r["dataset"].startswith(("=", "+", "-", "@", "\t", "\r")) for r in cells)
    assert {r["ade"] for r in cells} == {"-1.25"}


# ----------------------------------------------------------------- outputs never overwrite inputs
ROOT = Path(__file__).resolve().parents[1]


def _tracks(path: Path, n_agents: int = 6, n_steps: int = 150) -> Path:
    """A CSV dataset of constant-velocity walkers (frame numbers at 25 fps, one row each 0.4 s)."""
    rng = np.random.default_rng(0)
    lines = ["frame,agent_id,x,y"]
    for a in range(n_agents):
        p, v = rng.uniform(-5, 5, 2), rng.uniform(-1, 1, 2)
        lines += [f"{t * 10},{a + 1},{p[0] + v[0] * 0.4 * t:.3f},{p[1] + v[1] * 0.4 * t:.3f}" for t in range(n_steps)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def _cli(*args: str):
    from typer.testing import CliRunner

    import cli

    return CliRunner().invoke(cli.app, [str(a) for a in args])


def _cv_predictions(data: Path, path: Path, *options: str) -> Path:
    """An NPZ prediction file (whatever ``path``'s suffix) of constant-velocity means for ``data``'s test windows."""
    windows = path.parent / "exported.npz"
    done = _cli("export-windows", "--datasets", data, *options, "--out", windows)
    assert done.exit_code == 0, done.output
    with np.load(windows) as w:
        obs, dt, ids, fingerprint = w["obs"], float(w["dt"]), w["window_id"], w["fingerprint"]
    velocity = (obs[:, -1] - obs[:, -2]) / dt
    mean = obs[:, -1][:, None] + velocity[:, None] * (dt * np.arange(1, 13))[None, :, None]
    cov = np.broadcast_to(np.eye(2) * 0.1, (len(obs), 12, 2, 2))
    with open(path, "wb") as fh:
        np.savez(fh, window_id=ids, mean=mean, cov=cov, fingerprint=fingerprint)
    return path


def _one_error_line(done, *words: str) -> None:
    assert done.exit_code == 2, done.output
    assert done.output.count("\n") == 1 and done.output.startswith("error: "), done.output
    assert all(w in done.output for w in words), done.output


def test_export_windows_never_overwrites_its_input_csv(tmp_path):
    data = _tracks(tmp_path / "tracks.csv")
    before = data.read_bytes()
    done = _cli("export-windows", "--datasets", data, "--fps", "25", "--out", data)
    _one_error_line(done, "--out", "tracks.csv", "input")
    assert data.read_bytes() == before and not (tmp_path / "tracks.json").exists()


def test_export_windows_never_writes_its_sidecar_over_an_input_dataset(tmp_path):
    import pandas as pd

    tracks = pd.read_csv(_tracks(tmp_path / "tracks.csv"))
    data = tmp_path / "campus.json"  # a Trajnet++ file: the sidecar of campus.npz would be this very file
    data.write_text("".join(json.dumps({"track": {"f": int(r.frame), "p": int(r.agent_id), "x": r.x, "y": r.y}})
                            + "\n" for r in tracks.itertuples()))
    before = data.read_bytes()
    done = _cli("export-windows", "--datasets", data, "--fps", "25", "--out", tmp_path / "campus.npz")
    _one_error_line(done, "sidecar", "campus.json", "input")
    assert data.read_bytes() == before and not (tmp_path / "campus.npz").exists()


def test_compare_never_overwrites_its_input_dataset(tmp_path):
    data = _tracks(tmp_path / "tracks.csv")
    before = data.read_bytes()
    done = _cli("compare", "--datasets", data, "--fps", "25", "--predictors", "cv", "--out", data,
                "--backend", "inline", "--bootstrap", "0", "--quiet")
    _one_error_line(done, "--out", "dataset 'tracks'", "input")
    assert data.read_bytes() == before


@pytest.mark.slow
def test_score_never_overwrites_the_prediction_file_it_scores(tmp_path):
    data = _tracks(tmp_path / "tracks.csv")
    preds = _cv_predictions(data, tmp_path / "mine.csv", "--fps", "25")  # an NPZ by its first bytes
    before = preds.read_bytes()
    done = _cli("score", preds, "--name", "mine", "--datasets", data, "--fps", "25", "--out", preds,
                "--backend", "inline", "--bootstrap", "0", "--quiet")
    _one_error_line(done, "--out", "mine.csv", "prediction file of 'mine'")
    assert preds.read_bytes() == before
    link = tmp_path / "lb.csv"  # another name of the same file
    link.hardlink_to(preds)
    done = _cli("score", preds, "--name", "mine", "--datasets", data, "--fps", "25", "--out", link,
                "--backend", "inline", "--bootstrap", "0", "--quiet")
    _one_error_line(done, "--out", "lb.csv", "prediction file")
    assert preds.read_bytes() == before


def test_a_sidecar_never_replaces_a_file_the_toolkit_did_not_write(tmp_path):
    data = _tracks(tmp_path / "tracks.csv")
    notes = tmp_path / "notes.json"
    notes.write_text('{"my": "notes"}\n')
    done = _cli("export-windows", "--datasets", data, "--fps", "25", "--out", tmp_path / "notes.npz")
    _one_error_line(done, "notes.json", "sidecar")
    assert notes.read_text() == '{"my": "notes"}\n' and not (tmp_path / "notes.npz").exists()
    # a sidecar it wrote itself is replaced by the next export, and a window file is never its own sidecar
    first = _cli("export-windows", "--datasets", data, "--fps", "25", "--out", tmp_path / "w.npz")
    again = _cli("export-windows", "--datasets", data, "--fps", "25", "--out", tmp_path / "w.npz")
    assert first.exit_code == 0 and again.exit_code == 0, again.output
    assert json.loads((tmp_path / "w.json").read_text())["window_id"] == "<source>:<agent>:<start_frame>"
    _one_error_line(_cli("export-windows", "--datasets", data, "--fps", "25", "--out", tmp_path / "x.json"),
                    "sidecar", "window file itself")
    assert not (tmp_path / "x.json").exists()


def test_data_synthetic_refuses_to_overwrite_data_unless_forced(tmp_path):
    real = tmp_path / "data" / "all_data" / "biwi_eth.txt"
    real.parent.mkdir(parents=True)
    real.write_text("0\t1\t2.0\t3.0\n")
    done = _cli("data", "synthetic", tmp_path / "data", "--agents", "2", "--steps", "4")
    _one_error_line(done, "biwi_eth.txt", "--force")
    assert real.read_text() == "0\t1\t2.0\t3.0\n" and not (tmp_path / "data" / "train").exists()  # nothing written
    done = _cli("data", "synthetic", tmp_path / "data", "--agents", "2", "--steps", "4", "--force")
    assert done.exit_code == 0, done.output
    assert real.read_text() != "0\t1\t2.0\t3.0\n" and (tmp_path / "data" / "train" / "biwi_eth_train.txt").is_file()


# ----------------------------------------------------------------- names never walk out of the output directory
def _files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file() or p.is_symlink()}


@pytest.mark.slow
def test_names_with_dot_dot_write_figures_and_records_only_under_out(tmp_path):
    deep = tmp_path / "a" / "b" / "c" / "d"
    _tracks(deep / "tracks.csv")
    (deep / "card.toml").write_text('name = "x/../../../../ESCAPED_CARD"\nfiles = ["tracks.csv"]\nfps = 25\n')
    _cv_predictions(deep / "card.toml", deep / "mine.npz")
    before = _files_under(tmp_path)
    out = deep / "out"
    done = _cli("compare", "--datasets", deep / "card.toml", "--predictors", "kalman-cv",
                "--predictions", f"x/../../../../ESCAPED={deep / 'mine.npz'}", "--out", out / "lb.csv",
                "--html", out / "lb.html", "--figure-format", "png", "--backend", "inline", "--bootstrap", "0",
                "--quiet")
    assert done.exit_code == 0, done.output
    written = _files_under(tmp_path) - before
    assert written and all(out in p.parents for p in written), sorted(map(str, written - _files_under(out)))
    figures = {p.name for p in (out / "lb.figures").iterdir()}
    assert any(n.startswith("window_") and "ESCAPED-" in n for n in figures)  # drawn, under a safe name
    assert all(".." not in n and "/" not in n for n in figures)


def test_every_file_name_part_is_safe_and_two_names_never_share_one(tmp_path):
    from toolkit.errors import ConfigError
    from toolkit.names import check_within, file_part, named_file

    hostile = ["..", ".", "", "../../etc/passwd", "a/b", "a\\b", "x\x1b]0;evil", "\u202egnp.exe", "é", "-" * 300,
               ".hidden", "a..b", "nul\x00byte"]
    parts = [file_part(n) for n in hostile]
    assert len(set(parts)) == len(parts)  # distinct names stay distinct
    for name, part in zip(hostile, parts):
        assert part and part not in (".", "..") and not part.startswith(".") and ".." not in part
        assert set(part) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.+")
        assert len(part) <= 100
        assert named_file(tmp_path, "window", name, suffix=".png").parent == tmp_path
    assert file_part("zara1") == "zara1" and file_part("lstm-mc+scale") == "lstm-mc+scale"  # plain names kept
    with pytest.raises(ConfigError, match="outside the output directory"):
        check_within(tmp_path / "out", tmp_path / "out" / ".." / "elsewhere.png")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "link").symlink_to(tmp_path)
    with pytest.raises(ConfigError, match="outside the output directory"):
        check_within(tmp_path / "out", tmp_path / "out" / "link" / "x.png")


# ----------------------------------------------------------------- names never drive the terminal
EVIL = "\x1b]0;evil"


def test_the_tables_show_control_characters_in_names_as_escapes():
    from toolkit.reporting.view import ViewOptions, render_baseline, render_leaderboard

    rows = [{"dataset": EVIL, "protocol": "within", "predictor": f"p{EVIL}", "n_windows": 3, "ade": 0.5,
             "status": "failed" if i else "ok", "error": f"boom {EVIL}\u202e"} for i in range(2)]
    for fmt in ("table", "markdown", "latex", "csv", "json"):
        text = render_leaderboard(rows, ViewOptions(fmt=fmt, metrics=["ade"]))
        assert "\x1b" not in text and "\u202e" not in text, fmt
        escaped = {"json": "\\u001b]0;evil", "latex": "\\textbackslash{}x1b]0;evil"}.get(fmt, "\\x1b]0;evil")
        assert escaped in text, fmt
    base = [{"baseline": f"b{EVIL}", "dataset": EVIL, "predictor": "p", "metric": "ade", "value": 0.5,
             "baseline_value": 0.4, "difference": 0.1, "lo": 0.0, "hi": 0.2, "excludes_zero": False}]
    text = render_baseline(base)
    assert "\x1b" not in text and "\\x1b]0;evil" in text


def test_the_progress_display_shows_control_characters_as_escapes(monkeypatch):
    import io

    from rich.console import Console

    from toolkit import progress
    from toolkit.runs.display import ProgressDisplay, RunProgress, job_label, render_progress
    from toolkit.runs.jobs import JobSpec

    spec = JobSpec(dataset=EVIL, protocol="within", predictor=f"cv{EVIL}", seed=0)
    state = RunProgress()
    state.add("k1", job_label(spec))
    state.add("k2", f"raw {EVIL}")  # a label made elsewhere is escaped when shown
    buf = io.StringIO()
    console = Console(file=buf, width=200, force_terminal=False, color_system=None)
    monkeypatch.setattr(progress, "_QUIET", False)
    with ProgressDisplay(state, "lines", console=console):
        state.started("k1")
        state.started("k2")
        live = io.StringIO()
        Console(file=live, width=200, color_system=None).print(render_progress(state))
        state.finished("k1")
        state.failed("k2", f"predictor said {EVIL}")
    shown = live.getvalue() + buf.getvalue()
    assert "\x1b" not in shown
    assert shown.count("\\x1b]0;evil") >= 4  # both labels while running, the failed label and its reason


def test_log_lines_show_control_characters_as_escapes():
    from toolkit.names import TerminalSafeFormatter

    record = logging.LogRecord("toolkit.x", logging.WARNING, __file__, 1, "dataset %s: bad\nnext", (EVIL,), None)
    text = TerminalSafeFormatter("%(levelname)s %(name)s: %(message)s").format(record)
    assert text == "WARNING toolkit.x: dataset \\x1b]0;evil: bad\nnext"


@pytest.mark.slow
def test_a_dataset_named_with_an_escape_sequence_reaches_no_terminal_raw(tmp_path):
    import os
    import subprocess
    import sys

    data = _tracks(tmp_path / f"{EVIL}.csv")
    env = {k: v for k, v in os.environ.items() if k != "TRAJ_QUIET"}  # the progress display prints its lines
    res = subprocess.run([sys.executable, str(ROOT / "cli.py"), "compare", "--datasets", str(data), "--fps", "25",
                          "--predictors", "cv", "--out", str(tmp_path / "lb.csv"), "--backend", "inline",
                          "--bootstrap", "0", "--verbose"],
                         cwd=ROOT, capture_output=True, text=True, env={**env, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "\x1b" not in res.stdout and "\x1b" not in res.stderr
    assert "\\x1b]0;evil" in res.stdout  # the table's title
    assert "done" in res.stderr and "\\x1b]0;evil" in res.stderr  # the progress line of the job


def test_names_the_toolkit_defines_refuse_control_characters(tmp_path, request):
    from toolkit.errors import RegistryError
    from toolkit.predictors.registry import register_predictor, unregister_predictor

    _tracks(tmp_path / "tracks.csv")
    (tmp_path / "card.toml").write_text('name = "campus\\u001b]0;evil"\nfiles = ["tracks.csv"]\nfps = 25\n')
    done = _cli("export-windows", "--datasets", tmp_path / "card.toml", "--out", tmp_path / "w.npz")
    _one_error_line(done, "card.toml", "control characters", "\\x1b")
    assert "\x1b" not in done.output and not (tmp_path / "w.npz").exists()

    (tmp_path / "p.npz").write_bytes(b"")
    done = _cli("compare", "--predictors", "cv", "--predictions", f"mine{EVIL}={tmp_path / 'p.npz'}",
                "--datasets", tmp_path / "tracks.csv", "--fps", "25", "--out", tmp_path / "lb.csv")
    _one_error_line(done, "--predictions name", "control characters")
    assert "\x1b" not in done.output

    request.addfinalizer(lambda: unregister_predictor(f"evil{EVIL}"))
    with pytest.raises(RegistryError, match="control characters"):
        register_predictor(f"evil{EVIL}")(type("Evil", (), {}))
