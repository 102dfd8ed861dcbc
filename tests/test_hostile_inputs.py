"""The hostile-input corpus (``tests/fixtures/hostile/``) through every reader.

Every corpus file goes through every reader of :data:`READERS`. Where the
file is valid for that reader (:data:`VALID`), it must read correctly (the
check says what "correctly" means); everywhere else the reader must raise
the toolkit's own error, a :class:`~toolkit.errors.ToolkitError`, with a
one-line message naming the file: never another exception type, never a
wrong number with no error. A new reader inherits the corpus by being added
to :data:`READERS`; a new corpus file (see ``make_corpus.py`` there) by
existing.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from toolkit.data import load_recording
from toolkit.errors import ToolkitError
from toolkit.predictors.prediction_files import read_predictions

CORPUS = Path(__file__).resolve().parent / "fixtures" / "hostile"
FILES = sorted(p for p in CORPUS.iterdir() if p.is_file() and p.suffix != ".py")

#: Reader name to a function reading a path (every trajectory format, auto-detection, prediction files).
READERS: dict[str, Callable[[Path], object]] = {
    "social-gan": lambda p: load_recording(p, format="social-gan"),
    "csv": lambda p: load_recording(p, format="csv"),
    "trajnet": lambda p: load_recording(p, format="trajnet"),
    "sdd": lambda p: load_recording(p, format="sdd", scale=0.05),
    "auto": lambda p: load_recording(p, format="auto"),
    "predictions": read_predictions,
}


def two_walkers(recording) -> None:
    """The corpus' valid data: two walkers of five rows each, walking towards each other."""
    tracks = recording.tracks()
    assert len(tracks) == 2 and [len(t.frames) for t in tracks] == [5, 5]
    np.testing.assert_allclose(tracks[0].xy[:, 0], [1.0, 1.5, 2.0, 2.5, 3.0])
    np.testing.assert_allclose(tracks[1].xy[:, 0], [8.0, 7.5, 7.0, 6.5, 6.0])


def two_windows_of_three_steps(table) -> None:
    assert table.ids.tolist() == ["w:1", "w:2"] and table.mean.shape == (2, 3, 2)
    np.testing.assert_allclose(table.mean.reshape(-1), np.arange(12) / 10)


def one_window_of_three_steps(table) -> None:
    assert table.ids.tolist() == ["w:1"] and table.samples is None
    np.testing.assert_array_equal(table.mean, np.broadcast_to([1.0, 2.0], (1, 3, 2)))


def huge_scene_ids(table) -> None:
    assert table.ids.tolist() == ["w:1", "w:2"]
    np.testing.assert_array_equal(table.mean[:, :, 0], [[0.0, 0.0], [1.0, 1.0]])


#: File name to {reader: check} where the file is valid for that reader; every other pair must fail cleanly.
VALID: dict[str, dict[str, Callable]] = {
    "huge_ids.txt": {"social-gan": two_walkers, "auto": two_walkers},
    "huge_ids.csv": {"csv": two_walkers, "social-gan": two_walkers, "auto": two_walkers},
    "huge_ids.ndjson": {"trajnet": two_walkers, "auto": two_walkers},
    "bom.csv": {"csv": two_walkers, "social-gan": two_walkers, "auto": two_walkers},
    "bom.ndjson": {"trajnet": two_walkers, "auto": two_walkers},
    "pred_ok.npz": {"predictions": two_windows_of_three_steps},
    "pred_upper_suffix.NPZ": {"predictions": two_windows_of_three_steps},
    "pred_ok_tracks.ndjson": {"predictions": one_window_of_three_steps},
    "pred_bom_tracks.ndjson": {"predictions": one_window_of_three_steps},
    "pred_huge_scene_ids.ndjson": {"predictions": huge_scene_ids},
}


def test_the_corpus_is_there_and_tiny():
    assert len(FILES) >= 30 and set(VALID) <= {p.name for p in FILES}
    assert all(p.stat().st_size < 4096 for p in FILES)


@pytest.mark.parametrize("reader", sorted(READERS))
@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_every_reader_reads_it_right_or_refuses_it_in_one_line_naming_it(path, reader):
    check = VALID.get(path.name, {}).get(reader)
    if check is not None:
        check(READERS[reader](path))
        return
    with pytest.raises(ToolkitError) as info:
        READERS[reader](path)
    message = str(info.value)
    assert "\n" not in message and path.name in message, message
