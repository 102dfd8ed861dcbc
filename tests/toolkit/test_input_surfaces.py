"""Hostile inputs at the toolkit's input surfaces: the exact refusals and the numbers that must not change.

The corpus test (``tests/test_hostile_inputs.py``) checks that every reader
refuses bad files cleanly; these tests pin what each refusal says and that
the traps of valid files (ids beyond 2**53, a byte-order mark) read right.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import pytest

import toolkit.data.parsed as parsed
from toolkit.data import load_recording
from toolkit.data.datasets import MEAN_DATASET, RESERVED_DATASET_NAMES, read_card
from toolkit.data.recordings import read_trajectory_file
from toolkit.errors import ConfigError, DataError
from toolkit.predictors.prediction_files import read_predictions

CORPUS = Path(__file__).resolve().parents[1] / "fixtures" / "hostile"


def _refusal(path: Path, reader=read_predictions) -> str:
    with pytest.raises((ConfigError, DataError)) as info:
        reader(path)
    return str(info.value)


# ------------------------------------------------------------------ NPZ files
def test_an_unused_member_declaring_2_gib_is_refused_by_name_without_allocating_it():
    path = CORPUS / "pred_zip_bomb_unused_member.npz"
    assert path.stat().st_size < 2048
    tracemalloc.start()
    try:
        message = _refusal(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "unknown array 'padding'" in message and "window_id, mean" in message
    assert peak < 16 << 20, f"{peak / 2**20:.0f} MiB allocated to refuse a {path.stat().st_size}-byte file"


def test_a_huge_declared_mean_is_refused_from_its_header():
    tracemalloc.start()
    try:
        message = _refusal(CORPUS / "pred_zip_bomb_mean_header.npz")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "'mean' has shape (2, 1099511627776, 2), expected (2, H <= 1000, 2)" in message
    assert peak < 16 << 20


def test_the_npz_suffix_is_case_insensitive_and_a_string_mean_is_called_not_numeric():
    assert read_predictions(CORPUS / "pred_upper_suffix.NPZ").mean.shape == (2, 3, 2)
    assert "'mean' is not numeric (dtype <U3)" in _refusal(CORPUS / "pred_string_mean.npz")
    assert "'window_id' must be strings or integers" in _refusal(CORPUS / "pred_float_window_ids.npz")


def test_a_tiny_indefinite_covariance_and_a_single_sample_are_refused():
    message = _refusal(CORPUS / "pred_non_psd_tiny_cov.npz")
    assert "'cov' is not positive semi-definite in window w:1 (step 0" in message and "-1e-14" in message
    message = _refusal(CORPUS / "pred_one_sample.npz")
    assert "'samples' holds 1 sample(s) per window, fewer than the 3" in message


# --------------------------------------------------------------- ndjson files
def test_a_repeated_track_line_is_refused_with_both_line_numbers():
    message = _refusal(CORPUS / "pred_duplicate_track.ndjson")
    assert "pred_duplicate_track.ndjson:6: repeats the track of scene 0, prediction 0, frame 20" in message
    assert "(first at line 4)" in message


@pytest.mark.parametrize("what, says", [
    ("integer_line", "expected a JSON object, got 5"),
    ("null_line", "expected a JSON object, got null"),
    ("string_number", "track 'f' must be a number, got \"a\""),
    ("scene_id_list", "scene 'id' must be a string or an integer, got [1]"),
    ("track_integer", "'track' must be an object, got 5"),
    ("x_null", "track 'x' must be a number, got null"),
    ("x_string", "track 'x' must be a number, got \"a\""),
])
def test_malformed_prediction_lines_name_file_line_and_field(what, says):
    path = CORPUS / f"pred_malformed_{what}.ndjson"
    message = _refusal(path)
    assert message.startswith(f"{path}:6: ") and says in message, message


@pytest.mark.parametrize("what, says", [
    ("integer_line", 'expected a {"scene": ...} or {"track": ...} object'),
    ("null_line", 'expected a {"scene": ...} or {"track": ...} object'),
    ("string_number", "f is not a number: 'a'"),
    ("scene_id_list", "p is not a number or a string: [1]"),
    ("track_integer", "a track needs the keys f, p, x and y"),
    ("x_null", "x is not a number: null"),
    ("x_string", "x is not a number: 'a'"),
])
def test_malformed_data_lines_name_file_line_and_field(what, says):
    path = CORPUS / f"malformed_{what}.ndjson"
    message = _refusal(path, lambda p: load_recording(p, format="trajnet"))
    assert f"{path}:" in message and says in message, message


def test_a_prediction_file_with_a_byte_order_mark_reads_like_one_without():
    plain = read_predictions(CORPUS / "pred_ok_tracks.ndjson")
    bom = read_predictions(CORPUS / "pred_bom_tracks.ndjson")
    assert bom.ids.tolist() == plain.ids.tolist() and (bom.mean == plain.mean).all()


def test_a_non_numeric_forecast_array_is_named_for_what_it_is():
    message = _refusal(CORPUS / "pred_string_mean.ndjson")
    assert message.endswith(":2: 'mean' holds \"a\" at [0][0], not a number"), message


@pytest.mark.parametrize("mean, says", [
    ('[["a", 2], [3, 4]]', "'mean' holds \"a\" at [0][0], not a number"),
    ('[[1, 2], ["1", 4]]', "'mean' holds \"1\" at [1][0], not a number"),  # numpy would read it as 1.0
    ('[[1, 2], [true, 4]]', "'mean' holds true at [1][0], not a number"),  # and this as 1.0
    ('[[1, 2], [null, 4]]', "'mean' holds null at [1][0], not a number"),  # and this as NaN
    ('[[1, 2], [3]]', "'mean' is ragged: [1] has 1 item(s) where [0] has 2"),
    ('[[1, 2], 3]', "'mean' is ragged: [1] is 3 where [0] is a list"),
    ('"abc"', "'mean' is \"abc\", not a nested list of numbers"),
])
def test_each_bad_forecast_array_names_its_first_culprit(tmp_path, mean, says):
    path = tmp_path / "preds.ndjson"
    path.write_text('{"fingerprint": "0123456789abcdef"}\n{"window_id": "w:1", "mean": ' + mean + "}\n")
    assert _refusal(path) == f"{path}:2: {says}"


# ---------------------------------------------------------- ids beyond 2**53
@pytest.mark.parametrize("name, fmt", [("huge_ids.txt", "social-gan"), ("huge_ids.csv", "csv"),
                                       ("huge_ids.csv", "social-gan"), ("huge_ids.ndjson", "trajnet")])
def test_ids_2_53_and_2_53_plus_1_stay_two_walkers(name, fmt):
    tracks = load_recording(CORPUS / name, format=fmt).tracks()
    assert len(tracks) == 2 and [len(t.frames) for t in tracks] == [5, 5]


def test_the_parsed_rows_cache_keeps_huge_ids_apart(tmp_path, monkeypatch):
    monkeypatch.setenv(parsed.PARSED_CACHE_ENV_VAR, str(tmp_path / "parsed"))
    monkeypatch.setattr(parsed, "PARSED_CACHE_MIN_BYTES", 0)
    first = read_trajectory_file(CORPUS / "huge_ids.txt")
    again = read_trajectory_file(CORPUS / "huge_ids.txt")  # mapped from the cache
    assert list((tmp_path / "parsed").glob(f"*-v{parsed.PARSED_FORMAT}.npy"))
    assert len(set(first[:, 1])) == 2 and (again == first).all()


# ------------------------------------------------------------ dataset cards
def _card(tmp_path: Path, line: str) -> Path:
    (tmp_path / "walk.csv").write_bytes((CORPUS / "huge_ids.csv").read_bytes())
    card = tmp_path / "walk.toml"
    card.write_text(f'files = ["walk.csv"]\n{line}\n')
    return card


@pytest.mark.parametrize("split", ["{file = 'walk.csv', start = nan}", "{file = 'walk.csv', end = inf}"])
def test_a_card_split_bound_that_is_not_finite_is_refused_by_name(tmp_path, split):
    card = _card(tmp_path, f"[split]\ntrain = ['walk.csv']\nval = ['walk.csv']\ntest = [{split}]")
    with pytest.raises(ConfigError) as info:
        read_card(card)
    assert str(info.value).startswith(f"{card}: split.test ") and "must be a finite number" in str(info.value)
    assert str(info.value).endswith("(leave it out for an open range)")


@pytest.mark.parametrize("line, field", [
    ("dt = inf", "dt"), ("fps = inf", "fps"), ("fps = nan", "fps"), ("fps = -10", "fps"), ("dt = 0", "dt"),
])
def test_a_card_with_a_clock_that_is_not_positive_and_finite_is_refused_when_read(tmp_path, line, field):
    card = _card(tmp_path, line)
    with pytest.raises(ConfigError) as info:
        read_card(card)
    assert str(info.value).startswith(f"{card}: {field} must be a positive finite number")


@pytest.mark.parametrize("name, says", [
    ("mean", "is reserved"), ("Mean", "is reserved"), ("eth", "is a built-in scene"), ("zara2 ", "is a built-in scene"),
])
def test_a_dataset_may_not_take_a_reserved_or_built_in_name(tmp_path, name, says):
    card = _card(tmp_path, f'name = "{name}"')
    with pytest.raises(ConfigError) as info:
        read_card(card)
    assert str(info.value).startswith(f"{card}: dataset name {name!r} {says}") and "\n" not in str(info.value)
    assert read_card(_card(tmp_path, 'name = "campus"')).name == "campus"


def test_the_mean_row_label_is_the_reserved_name():
    assert MEAN_DATASET == "mean" and MEAN_DATASET in RESERVED_DATASET_NAMES


@pytest.mark.parametrize("option", [{"dt": float("inf")}, {"fps": float("inf")}, {"fps": float("nan")}])
def test_load_recording_refuses_a_clock_that_is_not_finite(option):
    with pytest.raises(ConfigError, match="must be a positive finite number"):
        load_recording(CORPUS / "huge_ids.csv", format="csv", **option)
