"""Behaviour of the six network predictors: MC sampling, deterministic variants, horizons, persistence.

The conformance suite runs on them with every other registered predictor
(``tests/test_conformance.py``); here it runs once more with training in
every fit (no cache).
"""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest
import torch

from bayes import cache
from bayes.predictors import CNNPredictor, LSTMPredictor
from toolkit.data.protocols import make_split
from toolkit.errors import ConfigError
from toolkit.forecast import moments_from_samples
from toolkit.predictors.conformance import check_predictor
from toolkit.predictors.registry import create_predictor, get_predictor, registered_predictors
from toolkit.scoring.evaluate import evaluate, score_forecast
from toolkit.windows import Windows

ARCHS = ["lstm", "cnn", "cnn-lstm"]
NAMES = ["lstm", "lstm-mc", "cnn", "cnn-mc", "cnn-lstm", "cnn-lstm-mc"]


def _fitted(name, data, cache_dir, **overrides):
    return create_predictor(name, tiny=True, overrides={"cache_dir": cache_dir, **overrides}).fit(data.train, data.val)


@pytest.mark.parametrize("arch", ARCHS)
def test_mc_samples_differ_between_passes_and_the_seed_reproduces_them(arch, data, cache_dir):
    p = _fitted(f"{arch}-mc", data, cache_dir, mc_samples=12)
    obs = data.test.observed()
    f1 = p.predict(obs, 12, seed=7)
    f2 = p.predict(obs, 12, seed=7)
    f3 = p.predict(obs, 12, seed=8)
    assert f1.samples.shape == (len(data.test), 12, 12, 2)
    np.testing.assert_array_equal(f1.samples, f2.samples)
    assert not np.allclose(f1.samples, f3.samples)
    # every pair of passes differs
    flat = f1.samples.transpose(1, 0, 2, 3).reshape(12, -1)
    gaps = np.abs(flat[:, None] - flat[None]).max(axis=-1)
    assert np.all(gaps[~np.eye(12, dtype=bool)] > 0)
    # mean and covariance are the paper's moments of the samples (population covariance)
    mean, cov = moments_from_samples(f1.samples)
    np.testing.assert_allclose(f1.mean, mean)
    np.testing.assert_allclose(f1.cov, cov)
    assert np.all(f1.cov[..., 0, 0] > 0) and np.any(np.abs(f1.cov[..., 0, 1]) > 0)


@pytest.mark.parametrize("arch", ARCHS)
def test_deterministic_variant_has_no_probabilistic_columns(arch, data, cache_dir):
    p = _fitted(arch, data, cache_dir)
    assert p.probabilistic is False and "mc_samples" not in p.get_params()
    f = p.predict(data.test.observed(), 12, seed=0)
    assert f.cov is None and f.samples is None
    scores = score_forecast(f, data.test.future)
    assert scores["cs_x"] is None and scores["ade"] is not None
    np.testing.assert_array_equal(f.mean, p.predict(data.test.observed(), 12, seed=99).mean)


def test_both_variants_share_one_trained_model(data, cache_dir):
    cache.clear_memory_cache()
    det = create_predictor("cnn", tiny=True, overrides={"cache_dir": cache_dir, "retrain": True}).fit(
        data.train, data.val)
    mc = create_predictor("cnn-mc", tiny=True, overrides={"cache_dir": cache_dir, "mc_samples": 3}).fit(
        data.train, data.val)
    assert det.describe_fit()["cache"] == "trained"
    assert mc.describe_fit()["cache"] == "memory"
    assert det.describe_fit()["cache_key"] == mc.describe_fit()["cache_key"]
    for a, b in zip(det.net_.state_dict().values(), mc.net_.state_dict().values()):
        assert torch.equal(a, b)
    # with retraining forced, the second variant still reuses the model trained in this process
    mc2 = create_predictor("cnn-mc", tiny=True, overrides={"cache_dir": cache_dir, "retrain": True}).fit(
        data.train, data.val)
    assert mc2.describe_fit()["cache"] == "memory"


@pytest.mark.parametrize("name", ["lstm-mc", "cnn-lstm"])
def test_shorter_horizon_truncates_and_longer_raises(name, data, cache_dir):
    p = _fitted(name, data, cache_dir)
    obs = data.test.observed()
    full, short = p.predict(obs, 12, seed=2), p.predict(obs, 5, seed=2)
    np.testing.assert_allclose(short.mean, full.mean[:, :5])
    if full.samples is not None:
        np.testing.assert_array_equal(short.samples, full.samples[:, :, :5])
    with pytest.raises(ConfigError, match="horizon 13"):
        p.predict(obs, 13)


def test_other_observation_length_raises(data, cache_dir):
    p = _fitted("lstm", data, cache_dir)
    obs = data.test.observed()
    shorter = Windows(obs=obs.obs[:, 2:], future=None, agent=obs.agent, start_frame=obs.start_frame,
                      source=obs.source)
    with pytest.raises(ConfigError, match="observe 6 steps"):
        p.predict(shorter, 12)


def test_empty_observations_give_empty_forecasts(data, cache_dir):
    p = _fitted("cnn-mc", data, cache_dir)
    f = p.predict(data.test.observed().subset(np.zeros(len(data.test), dtype=bool)), 4)
    assert f.mean.shape == (0, 4, 2) and f.samples.shape[0] == 0


@pytest.mark.parametrize("name, overrides", [("lstm", {}), ("cnn-mc", {}), ("cnn-lstm-mc", {}),
                                             ("lstm-mc", {"cv_residual": True, "relative": False})])
def test_save_load_gives_identical_forecasts_without_the_cache(name, overrides, data, cache_dir, tmp_path):
    p = _fitted(name, data, cache_dir, **overrides)
    before = p.predict(data.test.observed(), 12, seed=4)
    p.save(tmp_path / "model")
    meta = json.loads((tmp_path / "model" / "predictor.json").read_text())
    assert meta["params"]["dropout"] == 0.2 and "normaliser" in meta
    assert meta["params"]["mc"] == name.endswith("-mc") and meta["fitted"] is True
    cache.clear_memory_cache()
    q = type(p).load(tmp_path / "model")
    after = q.predict(data.test.observed(), 12, seed=4)
    np.testing.assert_array_equal(before.mean, after.mean)
    if before.samples is not None:
        np.testing.assert_array_equal(before.samples, after.samples)
    assert q.describe_fit()["epochs_run"] == p.describe_fit()["epochs_run"]


def test_describe_fit_is_json_able_and_reports_training(data, cache_dir):
    cache.clear_memory_cache()
    p = create_predictor("lstm", tiny=True, overrides={"cache_dir": cache_dir, "retrain": True}).fit(
        data.train, data.val)
    info = p.describe_fit()
    json.dumps(info)
    assert info["cache"] == "trained" and info["cache_hit"] is False
    assert info["epochs_run"] == 2 and info["train_seconds"] > 0
    assert np.isfinite(info["best_val_loss"]) and info["n_val"] == len(data.val)


def test_fit_without_validation_holds_out_training_pedestrians(data, cache_dir):
    p = create_predictor("cnn", tiny=True, overrides={"cache_dir": cache_dir}).fit(data.train, None)
    info = p.describe_fit()
    assert info["n_train"] + info["n_val"] == len(data.train) and info["n_val"] > 0


def test_tiny_predictors_evaluate_on_real_data(tmp_path, data_dir):
    split = make_split("eth", "within", data_dir=data_dir)
    for name in ("lstm", "lstm-mc"):
        p = create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path)})
        result = evaluate(p, split)
        assert result.status == "ok", result.error
        ade = float(np.mean(result.per_window["ade"]))
        assert 0 < ade < 5.0
        assert (result.per_window["cs_x"] is None) == (name == "lstm")
    assert result.fit_info["cache"] == "memory"


def test_all_six_are_registered_with_the_right_flag():
    infos = registered_predictors()
    for name in NAMES:
        assert name in infos, name
        assert infos[name].probabilistic == name.endswith("-mc"), name
        assert infos[name].source == "bayes.predictors"


@pytest.mark.parametrize("name", ["lstm-mc", "cnn", "cnn-lstm-mc"])
def test_conformance_when_every_fit_trains(name, tmp_path, data):
    """Idempotence and round trip must hold from training alone, not only through the cache."""

    def factory():
        cache.clear_memory_cache()
        return create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path), "retrain": True})

    report = check_predictor(factory, data, checks=["fit_idempotent", "save_load_roundtrip", "same_seed_same_forecast"])
    report.raise_if_failed()


# ------------------------------------------------------------------ variants
def test_one_class_per_architecture_and_the_mc_name_is_a_variant():
    det, mc = create_predictor("lstm"), create_predictor("lstm-mc")
    assert type(det) is type(mc) is LSTMPredictor
    assert (det.mc, det.probabilistic, mc.mc, mc.probabilistic) == (False, False, True, True)
    variant = get_predictor("lstm-mc").factory
    assert variant(hidden_size=8).hidden_size == 8 and variant().mc is True
    with pytest.raises(TypeError, match="mc"):
        variant(mc=False)


def test_the_signature_lists_every_parameter_once():
    params = CNNPredictor.init_signature().parameters
    assert list(params)[0] == "self"
    params = {k: v for k, v in params.items() if k != "self"}
    assert list(params)[:4] == ["filters", "kernel_size", "pool_size", "head"]
    assert {"dropout", "mc", "mc_samples", "inference_dropout", "epochs", "cache_dir"} <= set(params)
    # with the Laplace variant's laplace and laplace_hessian, speed_norm, and the mixture-density mdn, modes, mdn_rank
    assert len(params) == len(set(params)) == 4 + 26
    assert list(params)[-2:] == ["device", "compile"] and CNNPredictor.runtime_params == ("device", "compile")
    assert CNNPredictor.param_names() == CNNPredictor.param_names(mc=False)
    assert set(CNNPredictor.param_names(mc=True)) - set(CNNPredictor.param_names()) == {"mc_samples",
                                                                                       "inference_dropout"}
    assert set(CNNPredictor.param_names(gaussian=True, ensemble=True)) - set(CNNPredictor.param_names()) == {
        "members"}
    assert set(CNNPredictor.param_names(laplace=True)) - set(CNNPredictor.param_names()) == {"laplace_hessian"}


def test_the_params_recorded_per_row_are_those_of_before():
    """The deterministic variant reports no MC-only parameter, neither variant reports ``mc``."""
    common = ["batch_size", "cache_dir", "cv_residual", "dropout", "epochs", "lr", "lr_factor", "lr_patience",
              "patience", "relative", "retrain", "seed", "speed_norm"]
    own = {"lstm": ["hidden_size"], "cnn": ["filters", "head", "kernel_size", "pool_size"],
           "cnn-lstm": ["filters", "hidden_size", "kernel_size"]}
    for arch, names in own.items():
        assert sorted(create_predictor(arch).get_params()) == sorted(common + names)
        assert sorted(create_predictor(f"{arch}-mc").get_params()) == sorted(common + names + ["inference_dropout",
                                                                                               "mc_samples"])
    assert create_predictor("cnn").get_params()["filters"] == [128, 64, 64]


def test_an_architecture_with_its_own_full_signature_is_left_alone():
    class Wide(LSTMPredictor):
        def __init__(self, hidden_size: int = 128, dropout: float = 0.3):
            super().__init__(hidden_size=hidden_size, dropout=dropout)

    assert list(inspect.signature(Wide).parameters) == ["hidden_size", "dropout"]
    assert Wide.param_names() == ["hidden_size", "dropout"] and Wide().get_params() == {"hidden_size": 128,
                                                                                        "dropout": 0.3}
    assert Wide.arch_param_names() == ("hidden_size",) and Wide().dropout == 0.3
    assert LSTMPredictor.arch_param_names() == ("hidden_size",)
