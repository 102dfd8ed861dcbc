"""The forecast cache: a hit only scores (bit for bit), keys cover what a forecast depends on, damage is rebuilt."""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import numpy as np
import pytest

from toolkit._io import entry_checksum
from toolkit.data.protocols import make_split
from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, build_jobs
from toolkit.predictors.registry import create_predictor
from toolkit.runs.jobs import JobSpec
from toolkit.scoring import forecast_cache as fc
from toolkit.scoring.evaluate import evaluate
from toolkit.scoring.job import execute_job, job_forecast_cache


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("data"), n_agents=12, n_steps=50, seed=4)


@pytest.fixture(scope="module")
def split(data):
    return make_split("eth", "within", data_dir=data, neighbours=True)


class _Counting:
    """Wraps a predictor and counts its fit and predict calls (the key sees the wrapped one's identity)."""

    def __init__(self, inner):
        self.inner, self.name, self.calls = inner, inner.name, {"fit": 0, "predict": 0}
        self.probabilistic = inner.probabilistic

    def get_params(self):
        return self.inner.get_params()

    def fit(self, train, val=None):
        self.calls["fit"] += 1
        self.inner.fit(train, val)
        return self

    def predict(self, obs, horizon, *, seed=0):
        self.calls["predict"] += 1
        return self.inner.predict(obs, horizon, seed=seed)

    def describe_fit(self):
        return self.inner.describe_fit()


def _same(a, b) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if a[k] is None:
            assert b[k] is None, k
        else:
            assert np.array_equal(a[k], b[k]), k  # bit for bit (NaN nowhere: ok results are finite)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["kalman-cv", "cv-sampler", "lstm-mc", "lstm-het-mc", "lstm-mdn"])
def test_a_hit_only_scores_and_gives_the_same_numbers_bit_for_bit(name, split, tmp_path) -> None:
    """Deterministic, sampling, MC-dropout and mixture predictors alike (the seed of predict is part of the key;
    a mixture's components are kept, so its mixture_nll is scored again)."""
    cache = fc.ForecastCache(tmp_path / "forecasts", {"predictor": name})

    def make():
        if name.startswith("lstm"):
            return _Counting(create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path / "models")}))
        return _Counting(create_predictor(name, quick=True))

    cold_p = make()
    cold = evaluate(cold_p, split, seed=3, forecast_cache=cache)
    assert cold.status == "ok" and not cold.forecast_cached and cold_p.calls == {"fit": 1, "predict": 1}
    warm_p = make()
    warm = evaluate(warm_p, split, seed=3, forecast_cache=cache)
    assert warm.status == "ok" and warm.forecast_cached and warm_p.calls == {"fit": 0, "predict": 0}
    _same(cold.per_window, warm.per_window)
    _same(cold.per_step, warm.per_step)
    assert warm.params == json.loads(json.dumps(cold.params)) and warm.fit_info == cold.fit_info
    assert warm.sample_kind == cold.sample_kind and warm.probabilistic == cold.probabilistic
    assert np.isnan(warm.fit_seconds) and np.isnan(warm.predict_seconds)  # nothing was fitted or predicted
    # another seed is another forecast: computed, not read
    other = make()
    again = evaluate(other, split, seed=4, forecast_cache=cache)
    assert not again.forecast_cached and other.calls["predict"] == 1


@pytest.mark.slow
def test_the_key_covers_seed_inference_parameters_variant_inner_predictor_and_windows(split, data) -> None:
    cache = fc.ForecastCache(Path("unused"), {"predictor": "x"})

    def key(name, seed=0, the_split=split, **overrides):
        return cache.key(create_predictor(name, tiny=True, overrides=overrides), the_split, seed=seed, online=False)

    base = key("lstm-mc")
    assert key("lstm-mc") == base
    assert key("lstm-mc", seed=1) != base                       # the seed given to predict
    assert key("lstm-mc", mc_samples=7) != base                 # an inference-only parameter
    assert key("lstm-mc", **{"seed": 5}) != base                # the training seed
    assert key("lstm") != base                                  # the deterministic variant of the same model
    assert key("lstm-mc", cache_dir="/elsewhere") == base       # where models are cached is not part of it
    assert key("lstm-mc+conformal") != key("lstm-het+conformal")  # a wrapper's inner variant
    assert key("kalman-cv+conformal") != key("kalman-cv+scale")  # the recalibration
    other_windows = make_split("eth", "within", data_dir=data, neighbours=True, stride=2)
    assert key("lstm-mc", the_split=other_windows) != base     # other test windows
    assert fc.ForecastCache(Path("unused"), {"predictor": "y"}).key(
        create_predictor("lstm-mc", tiny=True), split, seed=0, online=False) != base  # the job's facts
    # the networks' model cache key enters it
    network = create_predictor("lstm-mc", tiny=True)
    assert network.model_cache_key(split.train, split.val) == create_predictor("lstm", tiny=True).model_cache_key(
        split.train, split.val)
    assert create_predictor("kalman-cv").model_cache_key(split.train, split.val) is None


def test_a_wrappers_forecast_revision_enters_the_key(split, monkeypatch) -> None:
    from toolkit.predictors.recalibration import RecalibratedPredictor

    cache = fc.ForecastCache(Path("unused"), {"predictor": "x"})

    def key(name):
        return cache.key(create_predictor(name, tiny=True), split, seed=0, online=False)

    assert fc.predictor_identity(create_predictor("lstm-mdn+conformal", tiny=True))["revision"] == 2
    assert "revision" not in fc.predictor_identity(create_predictor("lstm-mdn", tiny=True))
    before, plain = key("lstm-mdn+conformal"), key("kalman-cv")
    monkeypatch.setattr(RecalibratedPredictor, "forecast_revision", 3)
    assert key("lstm-mdn+conformal") != before and key("kalman-cv") == plain


def test_the_windows_of_a_split_are_hashed_once_for_every_key_of_it(data, monkeypatch) -> None:
    """A worker keys each predictor's forecast of the split it keeps: the data's fingerprints are kept with it."""
    from toolkit.windows import Windows

    the_split = make_split("eth", "within", data_dir=data, neighbours=True)
    has_val = len(the_split.val) > 0
    want = {"train": the_split.train.fingerprint(), "val": the_split.val.fingerprint() if has_val else None,
            "windows": fc.split_fingerprint([the_split]).digest, "test": the_split.test.observed().fingerprint()}
    hashed = []
    fingerprint = Windows.fingerprint
    monkeypatch.setattr(Windows, "fingerprint", lambda self, **kw: hashed.append(len(self)) or fingerprint(self, **kw))
    cache = fc.ForecastCache(Path("unused"), {"predictor": "x"})
    keys = [cache.key(create_predictor(name), the_split, seed=0, online=False) for name in ("kalman-cv", "cv", "cv")]
    per_key = 2 + has_val  # train, val (when there is one) and test
    assert len(hashed) == per_key  # for the first key only
    assert keys[1] == keys[2] != keys[0]
    assert fc.split_data_keys(the_split, online=False) == want
    online = fc.split_data_keys(the_split, online=True)
    assert online["test"] == fingerprint(the_split.test) != want["test"]  # with the futures it learns from
    assert len(hashed) == 2 * per_key
    again = make_split("eth", "within", data_dir=data, neighbours=True)  # another object: hashed anew, same keys
    assert cache.key(create_predictor("cv"), again, seed=0, online=False) == keys[1] and len(hashed) == 3 * per_key


@pytest.mark.parametrize("damage", ["arrays", "flipped", "json", "checksum", "digest", "shape"])
def test_a_damaged_entry_is_recomputed_with_one_warning(damage, split, tmp_path, caplog) -> None:
    cache = fc.ForecastCache(tmp_path, {"predictor": "kalman-cv"})
    cold = evaluate(_Counting(create_predictor("kalman-cv", quick=True)), split, forecast_cache=cache)
    (json_path,) = tmp_path.glob("*.json")
    npz_path = json_path.with_suffix(".npz")
    if damage == "arrays":
        npz_path.write_bytes(npz_path.read_bytes()[:100])
    elif damage == "flipped":  # one bit of one array, the file's length and zip structure unchanged
        blob = bytearray(npz_path.read_bytes())
        blob[len(blob) // 2] ^= 0x10
        npz_path.write_bytes(bytes(blob))
    elif damage == "digest":
        record = json.loads(json_path.read_text())
        record["data_digest"] = "md4"
        json_path.write_text(json.dumps(record))
    elif damage == "json":
        json_path.write_text("{not json")
    elif damage == "checksum":
        record = json.loads(json_path.read_text())
        record["fit_info"]["meas_std"] = 1.0  # an edited fact is damage like an edited array
        json_path.write_text(json.dumps(record))
    else:
        key = json_path.stem
        buffer = io.BytesIO()
        np.savez(buffer, mean=np.zeros((3, split.test.pred_len, 2)))  # a valid entry of other windows
        npz_path.write_bytes(buffer.getvalue())
        record = json.loads(json_path.read_text())
        record["sha256"] = entry_checksum(buffer.getvalue(), record)
        json_path.write_text(json.dumps(record))
        assert key == record["key"]
    counting = _Counting(create_predictor("kalman-cv", quick=True))
    with caplog.at_level(logging.WARNING, logger="toolkit.scoring.forecast_cache"):
        again = evaluate(counting, split, forecast_cache=cache)
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "unusable" in warnings[0].getMessage() and "\n" not in warnings[0].getMessage()
    assert counting.calls == {"fit": 1, "predict": 1} and not again.forecast_cached
    _same(cold.per_window, again.per_window)
    assert len(list(tmp_path.glob("*.damaged-*"))) >= 1  # kept for inspection
    # the recomputed entry took its place: the next run reads it, silently
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="toolkit.scoring.forecast_cache"):
        warm = evaluate(_Counting(create_predictor("kalman-cv", quick=True)), split, forecast_cache=cache)
    assert warm.forecast_cached
    assert not caplog.records


def test_an_entry_vouched_for_by_sha256_is_read_then_rewritten_with_the_faster_digest(split, tmp_path, caplog,
                                                                                     monkeypatch):
    cache = fc.ForecastCache(tmp_path, {"predictor": "kalman-cv"})
    cold = evaluate(_Counting(create_predictor("kalman-cv", quick=True)), split, forecast_cache=cache)
    (json_path,) = tmp_path.glob("*.json")
    blob = json_path.with_suffix(".npz").read_bytes()
    record = json.loads(json_path.read_text())
    assert record["data_digest"] == fc.DATA_DIGEST == "crc32"
    assert record["sha256"] == entry_checksum(blob, record)
    # the record an earlier release wrote: no digest named, SHA-256 over the arrays
    old = {k: v for k, v in record.items() if k not in ("data_digest", "sha256")}
    old["sha256"] = entry_checksum(blob, old)
    assert old["sha256"] != record["sha256"]
    json_path.write_text(json.dumps(old))
    for _ in range(2):
        counting = _Counting(create_predictor("kalman-cv", quick=True))
        with caplog.at_level(logging.DEBUG, logger="toolkit.scoring.forecast_cache"):
            warm = evaluate(counting, split, forecast_cache=cache)
        assert warm.forecast_cached and counting.calls == {"fit": 0, "predict": 0}
        _same(cold.per_window, warm.per_window)
        assert json.loads(json_path.read_text()) == record  # vouched for again, with CRC-32
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    # a cache that cannot be written is read all the same, and left as it is
    json_path.write_text(json.dumps(old))

    def read_only(path, text):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(fc, "atomic_write_text", read_only)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="toolkit.scoring.forecast_cache"):
        warm = evaluate(_Counting(create_predictor("kalman-cv", quick=True)), split, forecast_cache=cache)
    assert warm.forecast_cached and not caplog.records
    _same(cold.per_window, warm.per_window)
    assert json.loads(json_path.read_text()) == old


def test_the_crc32_digest_names_the_length_and_refuses_unknown_schemes():
    from toolkit._io import data_digest

    assert data_digest(b"abc", "crc32") == b"crc32:352441c2:3"
    assert data_digest(memoryview(np.arange(4.0)), "crc32").endswith(b":32")
    assert data_digest(b"abc") == data_digest(b"abc", "sha256") != data_digest(b"abd")
    with pytest.raises(ValueError, match="unknown data digest 'md4'"):
        data_digest(b"abc", "md4")


def test_jobs_use_the_cache_beside_the_models_and_say_so_and_off_or_retrain_turn_it_off(data, tmp_path,
                                                                                          monkeypatch) -> None:
    monkeypatch.delenv(fc.FORECAST_CACHE_ENV_VAR, raising=False)
    monkeypatch.setenv("TRAJ_CACHE_DIR", str(tmp_path / "models"))
    (spec,) = build_jobs(CompareConfig(datasets=["eth"], predictors=["kalman-cv"], data_dir=data, quick=True))
    assert job_forecast_cache(spec).directory == tmp_path / "models" / "forecasts"
    cold, warm = execute_job(spec), execute_job(spec)
    assert cold.fact("forecast_cached") is False and warm.fact("forecast_cached") is True
    for key in cold.values:
        assert np.array_equal(cold.values[key], warm.values[key]), key
    retrain = JobSpec.from_dict({**spec.to_dict(), "overrides": {**spec.overrides, "retrain": True}})
    assert job_forecast_cache(retrain).read is False
    assert execute_job(retrain).fact("forecast_cached") is False
    elsewhere = JobSpec.from_dict({**spec.to_dict(), "overrides": {**spec.overrides, "cache_dir": str(tmp_path)}})
    assert job_forecast_cache(elsewhere).directory == tmp_path / "forecasts"
    monkeypatch.setenv(fc.FORECAST_CACHE_ENV_VAR, "off")
    assert job_forecast_cache(spec) is None and execute_job(spec).fact("forecast_cached") is False
    monkeypatch.setenv(fc.FORECAST_CACHE_ENV_VAR, str(tmp_path / "own"))
    assert job_forecast_cache(spec).directory == tmp_path / "own"


def test_a_plug_in_enters_the_key_by_its_code(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(fc.FORECAST_CACHE_ENV_VAR, str(tmp_path / "forecasts"))
    plugin = tmp_path / "mine.py"
    plugin.write_text("X = 1\n")
    spec = JobSpec(dataset="eth", protocol="loo", predictor="mine", plugins=(str(plugin),))
    before = job_forecast_cache(spec).extra
    plugin.write_text("X = 2\n")  # an edit of the plug-in: another forecast
    after = job_forecast_cache(spec).extra
    assert before["plugins"] == after["plugins"] == ["mine.py"] and before["plugin_code"] != after["plugin_code"]
