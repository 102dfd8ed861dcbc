"""The model cache: keys, disk hits, corrupt entries, atomic layout."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from bayes import cache
from toolkit.predictors.registry import create_predictor


@pytest.fixture(autouse=True)
def _fresh_memory():
    cache.clear_memory_cache()
    yield
    cache.clear_memory_cache()


def _fit(name, data, cache_dir, **overrides):
    return create_predictor(name, tiny=True, overrides={"cache_dir": str(cache_dir), **overrides}).fit(
        data.train, data.val
    )


@pytest.mark.slow
def test_second_fit_in_a_new_process_loads_from_disk(data, tmp_path):
    first = _fit("lstm-mc", data, tmp_path)
    assert first.describe_fit()["cache"] == "trained"
    key = first.describe_fit()["cache_key"]
    assert (tmp_path / key / "weights.pt").is_file() and (tmp_path / key / "entry.json").is_file()
    assert not list(tmp_path.rglob("*.tmp"))
    cache.clear_memory_cache()  # as a new process would start
    second = _fit("lstm", data, tmp_path)
    info = second.describe_fit()
    assert info["cache"] == "disk" and info["cache_hit"] is True
    assert info["epochs_run"] == first.describe_fit()["epochs_run"]
    obs = data.test.observed()
    a = first.predict(obs, 12)
    b = create_predictor("lstm-mc", tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(data.train, data.val)
    np.testing.assert_array_equal(a.samples, b.predict(obs, 12).samples)
    assert second.predict(obs, 12).mean.shape == a.mean.shape


def test_retrain_ignores_the_disk_cache(data, tmp_path):
    _fit("cnn", data, tmp_path)
    cache.clear_memory_cache()
    again = _fit("cnn", data, tmp_path, retrain=True)
    assert again.describe_fit()["cache"] == "trained"


@pytest.mark.parametrize("damage", ["garbage_weights", "truncated_weights", "bad_json", "missing_weights", "wrong_key"])
def test_a_corrupt_entry_is_reported_and_rebuilt(damage, data, tmp_path, caplog):
    first = _fit("cnn-lstm", data, tmp_path)
    key = first.describe_fit()["cache_key"]
    folder = tmp_path / key
    weights = folder / "weights.pt"
    if damage == "garbage_weights":
        weights.write_bytes(b"not a checkpoint")
    elif damage == "truncated_weights":
        weights.write_bytes(weights.read_bytes()[:100])
    elif damage == "bad_json":
        (folder / "entry.json").write_text("{")
    elif damage == "missing_weights":
        weights.unlink()
    else:
        record = json.loads((folder / "entry.json").read_text())
        record["key"] = "cnn-lstm-0000"
        (folder / "entry.json").write_text(json.dumps(record))
    cache.clear_memory_cache()
    with caplog.at_level(logging.WARNING, logger="bayes.cache"):
        rebuilt = _fit("cnn-lstm", data, tmp_path)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "unusable" in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()
    assert rebuilt.describe_fit()["cache"] == "trained"
    cache.clear_memory_cache()
    assert _fit("cnn-lstm", data, tmp_path).describe_fit()["cache"] == "disk"
    np.testing.assert_allclose(
        rebuilt.predict(data.test.observed(), 12).mean, first.predict(data.test.observed(), 12).mean
    )


def test_an_entry_that_does_not_fit_the_network_is_rebuilt(data, tmp_path, caplog):
    """A well-formed entry whose weights belong to another network shape."""
    first = _fit("lstm", data, tmp_path)
    key = first.describe_fit()["cache_key"]
    entry = cache.load_entry(tmp_path, key)
    bad = cache.CacheEntry(key, {"other.weight": next(iter(entry.state_dict.values()))}, entry.meta)
    cache.store_entry(tmp_path, bad)
    cache.clear_memory_cache()
    with caplog.at_level(logging.WARNING):
        rebuilt = _fit("lstm", data, tmp_path)
    assert rebuilt.describe_fit()["cache"] == "trained"
    assert any("does not fit" in r.getMessage() for r in caplog.records)


def test_key_excludes_inference_parameters_and_includes_training_ones(data, tmp_path):
    key = lambda name, **kw: _fit(name, data, tmp_path, **kw).describe_fit()["cache_key"]  # noqa: E731
    base = key("lstm")
    assert key("lstm-mc", mc_samples=3) == base
    other_dir = create_predictor("lstm", tiny=True, overrides={"cache_dir": str(tmp_path / "elsewhere")})
    assert other_dir.fit(data.train, data.val).describe_fit()["cache_key"] == base
    assert key("lstm", dropout=0.3) != base
    assert key("lstm", seed=1) != base
    assert key("lstm", hidden_size=8) != base
    assert key("lstm", cv_residual=True) != base
    assert key("cnn") != base
    other = create_predictor("lstm", tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(data.train, None)
    assert other.describe_fit()["cache_key"] != base


def test_cache_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv("TRAJ_CACHE_DIR", str(tmp_path / "env"))
    assert cache.resolve_cache_dir(None) == tmp_path / "env"
    assert cache.resolve_cache_dir(str(tmp_path / "arg")) == tmp_path / "arg"
    monkeypatch.delenv("TRAJ_CACHE_DIR")
    assert cache.resolve_cache_dir(None).parts[-2:] == ("traj-toolkit", "models")


def test_an_edited_normaliser_is_caught_moved_aside_and_retrained(data, tmp_path, caplog):
    """The checksum covers the metadata too: an edited entry.json is never served."""
    first = _fit("lstm", data, tmp_path)
    key = first.describe_fit()["cache_key"]
    folder = tmp_path / key
    record = json.loads((folder / "entry.json").read_text())
    record["meta"]["normaliser"]["target_std"] = [s * 40 for s in record["meta"]["normaliser"]["target_std"]]
    (folder / "entry.json").write_text(json.dumps(record, indent=2, sort_keys=True))
    edited = (folder / "entry.json").read_text()
    cache.clear_memory_cache()
    with caplog.at_level(logging.WARNING, logger="bayes.cache"):
        rebuilt = _fit("lstm", data, tmp_path)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "\n" not in warnings[0]
    assert key in warnings[0] and "checksum" in warnings[0] and "moved aside" in warnings[0]
    assert rebuilt.describe_fit()["cache"] == "trained"
    aside = [p for p in tmp_path.iterdir() if p.name.startswith(f"{key}.damaged-")]
    assert len(aside) == 1 and (aside[0] / "entry.json").read_text() == edited  # kept, not deleted
    np.testing.assert_allclose(rebuilt.predict(data.test.observed(), 12).mean,
                               first.predict(data.test.observed(), 12).mean)
    assert cache.load_entry(tmp_path, key) is not None  # the retrained entry vouches for itself


def test_edited_weights_or_key_fields_fail_the_checksum(tmp_path, caplog):
    import torch

    entry = cache.CacheEntry("lstm-0123", {"w": torch.ones(3)}, {"normaliser": {"target_std": [1.0, 1.0]}})
    for field, value in [("torch", "0.0"), ("meta", {"normaliser": {"target_std": [2.0, 1.0]}})]:
        folder = cache.store_entry(tmp_path, entry)
        record = json.loads((folder / "entry.json").read_text())
        record[field] = value
        (folder / "entry.json").write_text(json.dumps(record))
        with caplog.at_level(logging.WARNING, logger="bayes.cache"):
            assert cache.load_entry(tmp_path, "lstm-0123") is None
        assert not folder.exists()
    assert len([p for p in tmp_path.iterdir() if ".damaged-" in p.name]) == 2
    cache.store_entry(tmp_path, entry)
    assert cache.load_entry(tmp_path, "lstm-0123").meta == entry.meta


def test_an_ensembles_key_carries_its_architectures_training_revision(monkeypatch):
    from bayes import ensemble

    def params(name):
        return create_predictor(name, tiny=True)._training_params()

    assert params("cnn-ens")["ensemble_revision"] == ensemble.TRAINING_REVISION["cnn"]
    assert params("cnn-lstm-ens")["ensemble_revision"] == ensemble.TRAINING_REVISION["cnn-lstm"]
    before = {name: params(name) for name in ("lstm-ens", "cnn-ens", "cnn-lstm-ens", "cnn", "cnn-het")}
    assert "ensemble_revision" not in before["lstm-ens"]
    assert not {"ensemble", "ensemble_revision"} & (set(before["cnn"]) | set(before["cnn-het"]))
    # a revised arithmetic for the CNN moves the CNN ensemble's key alone
    monkeypatch.setitem(ensemble.TRAINING_REVISION, "cnn", ensemble.TRAINING_REVISION["cnn"] + 1)
    after = {name: params(name) for name in before}
    assert after["cnn-ens"] != before["cnn-ens"]
    assert all(after[name] == before[name] for name in before if name != "cnn-ens")
    data = {"train": "fingerprint"}
    assert cache.cache_key("cnn", after["cnn-ens"], data) != cache.cache_key("cnn", before["cnn-ens"], data)
