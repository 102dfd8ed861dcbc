"""The window rules of ``loo`` (``--windows sgan|trajectron|cvm``) and the scoring of futures cut short.

Hand-made scene (frame step 10, step index ``t``, frame ``10 t``), windows of
3 observed and 4 future steps (``seq_len`` 7; ``cvm`` keeps 3 + 2 = 5 steps
and more):

    pedestrian 1: t = 0..11  (12 positions), walks along x (x = t)
    pedestrian 2: t = 0..6   (7 positions), stands at (0, 1)
    pedestrian 3: t = 14..22 (9 positions), alone
    pedestrian 4: t = 30..34 (5 positions), alone

By hand:

- ``sgan``: the 26 unique frames give 20 runs of 7; only the run t = 0..6
  holds more than one pedestrian present throughout (1 and 2): 2 windows.
- ``trajectron``: every start with 7 steps of its own track: 6 + 1 + 3 + 0 = 10.
- ``cvm`` (test windows): every start with at least 5 steps: 8 + 3 + 5 + 1 =
  17, of which 7 are cut short (2 per pedestrian 1..3 with 3 and 2 future
  steps, and pedestrian 4's single window with 2); training windows are whole
  (10, as ``trajectron``).
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.cutting import track_windows
from toolkit.data.protocols import CVM_MIN_FUTURE, check_window_rule, make_split, split_from_recordings
from toolkit.data.recordings import Recording
from toolkit.data.splits import SplitSettings
from toolkit.errors import ConfigError
from toolkit.experiments.config import CompareConfig
from toolkit.forecast import Forecast
from toolkit.results.result import check_record
from toolkit.results.step_rows import step_rows
from toolkit.runs.jobs import JobSpec, job_key
from toolkit.scoring.evaluate import score_test_windows
from toolkit.scoring.job import showcase_arrays

OBS, PRED, STEP = 3, 4, 10.0
SPANS = {1: range(0, 12), 2: range(0, 7), 3: range(14, 23), 4: range(30, 35)}


def hand_recording() -> Recording:
    rows = []
    for ped, span in SPANS.items():
        for t in span:
            x, y = {1: (float(t), 0.0), 2: (0.0, 1.0), 3: (float(t), 5.0), 4: (-float(t), 9.0)}[ped]
            rows.append((t * STEP, ped, x, y))
    arr = np.array(rows)
    return Recording("hand", arr[np.lexsort((arr[:, 1], arr[:, 0]))], STEP)


def hand_split(rule: str, **kw):
    rec = hand_recording()
    return split_from_recordings("hand", "loo", train=[rec], val=[rec], test=[rec], obs_len=OBS, pred_len=PRED,
                                 windows=rule, **kw)


def test_window_counts_of_each_rule_match_the_hand_count():
    sgan, trajectron, cvm = (hand_split(rule) for rule in ("sgan", "trajectron", "cvm"))
    assert sgan.counts() == {"train": 2, "val": 2, "test": 2}
    assert sorted(sgan.test.agent.tolist()) == ["hand:1", "hand:2"]
    assert trajectron.counts() == {"train": 10, "val": 10, "test": 10}
    assert cvm.counts() == {"train": 10, "val": 10, "test": 17}
    assert (sgan.windows, trajectron.windows, cvm.windows) == ("sgan", "trajectron", "cvm")
    steps = cvm.test.future_steps
    assert int((steps < PRED).sum()) == 7 and steps.min() == CVM_MIN_FUTURE
    # pedestrian 4 has only the 5 positions of one window cut short after 2 steps
    assert steps[cvm.test.agent == "hand:4"].tolist() == [2]
    assert not trajectron.test.cut_short and cvm.test.cut_short and not cvm.train.cut_short


def test_a_short_future_holds_its_steps_then_nan():
    test = hand_split("cvm").test
    i = int(np.flatnonzero((test.agent == "hand:1") & (test.start_frame == 7 * STEP))[0])
    # observed t = 7, 8, 9; the track ends at t = 11: two future steps, then NaN
    assert test.future_steps[i] == 2
    np.testing.assert_array_equal(test.obs[i], [[7.0, 0.0], [8.0, 0.0], [9.0, 0.0]])
    np.testing.assert_array_equal(test.future[i, :2], [[10.0, 0.0], [11.0, 0.0]])
    assert np.isnan(test.future[i, 2:]).all()
    groups = dict(test.horizon_groups())
    assert sorted(groups) == [2, 3, 4] and sum(len(v) for v in groups.values()) == len(test)
    assert test.first_steps(2).future.shape == (len(test), 2, 2)


def test_windows_cut_short_by_the_end_of_the_recording_get_neighbours():
    test = hand_split("cvm", neighbours=True, max_neighbours=2).test
    i = int(np.flatnonzero((test.agent == "hand:4") & (test.start_frame == 30 * STEP))[0])
    # the recording ends at t = 34: the future frames t = 35, 36 are nobody's
    assert test.future_steps[i] == 2
    assert not test.neighbours.mask[i].any()


def test_ade_and_fde_are_over_the_steps_that_exist():
    test = hand_split("cvm").test
    steps = test.future_steps
    # the truth plus 0.1 (t + 1) m along y at step t; far off where the future does not exist
    err = 0.1 * np.arange(1, PRED + 1)
    mean = np.where(np.isnan(test.future), 100.0, test.future)
    mean[..., 1] += np.where(np.arange(PRED)[None] < steps[:, None], err[None], 0.0)
    per_window, per_step, bad = score_test_windows(Forecast(mean=mean), test)
    assert bad == ""
    np.testing.assert_allclose(per_window["ade"], 0.1 * (steps + 1) / 2)
    np.testing.assert_allclose(per_window["fde"], 0.1 * steps)
    curve = per_step["ade"]
    for row, h in zip(curve, steps):
        np.testing.assert_allclose(row[:h], err[:h])
        assert np.isnan(row[h:]).all()
    # the per-step summary of step t counts the windows that reach it
    rows = step_rows(per_step, test.agent, n_resamples=0)
    assert [r["ade"] for r in rows] == pytest.approx(err.tolist())


def test_a_probabilistic_forecast_is_scored_and_ranked_over_the_steps_that_exist():
    test = hand_split("cvm").test
    rng = np.random.default_rng(0)
    mean = np.nan_to_num(test.future, nan=0.0) + rng.normal(0, 0.1, test.future.shape)
    cov = np.broadcast_to(0.05 * np.eye(2), (*mean.shape[:2], 2, 2)).copy()
    f = Forecast(mean=mean, cov=cov)
    per_window, per_step, bad = score_test_windows(f, test)
    assert bad == ""
    for key in ("ade", "fde", "nll", "coverage_95", "energy", "min_ade_20", "min_fde_20", "energy_path"):
        assert per_window[key].shape == (len(test),) and np.isfinite(per_window[key]).all(), key
    # the NLL of a window is its mean over its own steps
    short = np.flatnonzero(test.future_steps == 2)
    again, _, _ = score_test_windows(f.subset(short).first_steps(2), test.subset(short).first_steps(2))
    np.testing.assert_allclose(per_window["nll"][short], again["nll"])
    shown = showcase_arrays(f, test)
    assert np.isfinite(shown["r_rank"]).all() and shown["r_rank"].shape == (len(test),)
    assert np.isnan(shown["p_truth"]).any() or not np.isin(shown["p_index"], short).any()


def test_an_evaluated_job_on_futures_cut_short_is_stored_whole():
    """evaluate -> job_result -> the store's checks: NaN past a short future is kept, infinity never."""
    from toolkit.predictors.registry import create_predictor
    from toolkit.scoring.evaluate import evaluate
    from toolkit.scoring.job import job_result

    split = hand_split("cvm")
    result = evaluate(create_predictor("cv-sampler"), split, keep_forecast=True)
    assert result.status == "ok", result.error
    assert np.isfinite(result.per_window["ade"]).all() and np.isfinite(result.per_window["min_fde_20"]).all()
    spec = JobSpec("hand", "loo", "cv-sampler", obs_len=OBS, pred_len=PRED, windows="cvm")
    record = job_result(spec, result, split.test, seconds=0.0)
    check_record(record)
    assert np.isnan(record.arrays["s_ade"]).any()
    record.arrays["s_ade"] = np.where(np.isnan(record.arrays["s_ade"]), np.inf, record.arrays["s_ade"])
    with pytest.raises(ValueError, match="s_ade.*infinite"):
        check_record(record)


def test_job_keys_and_split_settings_include_the_rule():
    base = JobSpec("zara1", "loo", "cv")
    keys = {rule: job_key(JobSpec("zara1", "loo", "cv", windows=rule)) for rule in ("sgan", "trajectron", "cvm")}
    assert keys["sgan"] == job_key(base)  # the default rule keeps the keys (and stored records) of before
    assert len(set(keys.values())) == 3
    assert "windows" not in base.to_dict() and JobSpec.from_dict(base.to_dict()) == base
    cvm = JobSpec("zara1", "loo", "cv", windows="cvm")
    assert JobSpec.from_dict(cvm.to_dict()) == cvm
    settings = {SplitSettings("zara1", "loo", windows=rule) for rule in ("sgan", "trajectron", "CVM")}
    assert len(settings) == 3 and SplitSettings("zara1", "loo", windows="CVM").windows == "cvm"


def test_unknown_rules_and_rules_outside_loo_are_config_errors():
    with pytest.raises(ConfigError, match="unknown window rule 'cvn'.*did you mean 'cvm'"):
        check_window_rule("cvn")
    with pytest.raises(ConfigError, match="applies to the loo protocol"):
        check_window_rule("cvm", "within")
    with pytest.raises(ConfigError, match="applies to the loo protocol"):
        CompareConfig(datasets=["zara1"], protocol="within", windows="trajectron")
    with pytest.raises(ConfigError, match="applies to the loo protocol"):
        make_split("zara1", "random", windows="cvm")
    assert check_window_rule("sgan", "within") == "sgan"
    assert CompareConfig(protocol="loo", windows="cvm").tags == {"windows": "cvm"}
    assert CompareConfig(protocol="loo").tags == {}


def test_track_windows_min_pred_len_is_checked():
    with pytest.raises(ValueError, match="min_pred_len"):
        track_windows(hand_recording(), OBS, PRED, min_pred_len=PRED + 1)
    whole = track_windows(hand_recording(), OBS, PRED)
    same = track_windows(hand_recording(), OBS, PRED, min_pred_len=PRED)
    np.testing.assert_array_equal(whole.future, same.future)


def test_the_fingerprint_names_the_rule_and_keeps_the_default_digest():
    """The default rule's digest is the one of before (golden, from the code before window rules existed)."""
    from toolkit.data.exchange import split_fingerprint

    prints = {rule: split_fingerprint([hand_split(rule)]) for rule in ("sgan", "trajectron", "cvm")}
    assert prints["sgan"].digest == "1058e5f9d11ab4c0"
    assert "windows" not in prints["sgan"].to_dict()
    assert prints["trajectron"].to_dict()["windows"] == "trajectron" and prints["cvm"].windows == "cvm"
    assert len({p.digest for p in prints.values()}) == 3
    with pytest.raises(ConfigError, match="window rule"):
        split_fingerprint([hand_split("sgan"), hand_split("cvm")])
