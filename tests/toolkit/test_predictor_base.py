"""The base class (toolkit.predictors.base): parameters, variants, capabilities and the persistence template."""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np
import pytest

from toolkit.errors import ConfigError, NotFittedError, PredictorError
from toolkit.forecast import Forecast
from toolkit.predictors.base import (
    HEADER_KEYS,
    PREDICTOR_FILE,
    BasePredictor,
    Capabilities,
    PredictorVariant,
)
from toolkit.predictors.conformance import default_data
from toolkit.predictors.registry import accepted_params


class Shift(BasePredictor):
    """Last position plus a learned offset; a ``noisy`` variant adds a seeded jitter of size ``jitter``."""

    variant_params = ("noisy",)
    model_group = "shift"

    def __init__(self, scale: float = 1.0, noisy: bool = False, jitter: float = 0.1):
        self.scale = scale
        self.noisy = noisy
        self.jitter = jitter

    @classmethod
    def _unused_params(cls, variant: Mapping[str, Any]) -> Collection[str]:
        return () if variant["noisy"] else ("jitter",)

    def _fit(self, train, val):
        self.offset_ = np.mean(train.future[:, 0] - train.obs[:, -1], axis=0) * self.scale
        self.n_train_ = len(train)

    def _predict(self, obs, horizon, seed):
        mean = np.repeat(obs.obs[:, -1:] + self.offset_, horizon, axis=1)
        if self.noisy:
            mean = mean + np.random.default_rng(seed).normal(scale=self.jitter, size=mean.shape)
        return Forecast(mean=mean)


class WithFile(Shift):
    """Keeps a note in a file of its own beside ``predictor.json``."""

    def _save_state(self, directory):
        (directory / "note.txt").write_text(f"{self.n_train_}")
        return {**super()._save_state(directory), "note": "note.txt"}

    def _load_state(self, directory, state):
        super()._load_state(directory, state)
        self.note_ = (directory / state["note"]).read_text()


class ClaimsTheHeader(Shift):
    def _save_state(self, directory):
        return {"params": {}}


@pytest.fixture(scope="module")
def data():
    return default_data()


# ------------------------------------------------------------ parameters
def test_variant_parameters_are_not_hyper_parameters():
    assert Shift.param_names() == ["scale"]
    assert Shift.param_names(noisy=True) == ["scale", "jitter"]
    assert Shift().get_params() == {"scale": 1.0}
    assert Shift(noisy=True, jitter=0.5).get_params() == {"scale": 1.0, "jitter": 0.5}
    with pytest.raises(ConfigError, match="jitter"):
        Shift().set_params(jitter=0.3)
    with pytest.raises(ConfigError, match="noisy"):
        Shift().set_params(noisy=True)
    assert Shift(noisy=True).set_params(jitter=0.3).jitter == 0.3


def test_a_variant_is_the_class_with_other_defaults():
    noisy = PredictorVariant(Shift, {"noisy": True, "jitter": 0.2}, description="noisy shift", stochastic=False)
    p = noisy(scale=2.0)
    assert type(p) is Shift and p.noisy and (p.scale, p.jitter) == (2.0, 0.2)
    assert noisy.param_names() == ["scale", "jitter"] and accepted_params(noisy) == {"scale", "jitter"}
    assert accepted_params(Shift) == {"scale"}  # the class alone: its default variant
    assert (noisy.probabilistic, noisy.stochastic, noisy.model_group) == (True, False, "shift")
    with pytest.raises(TypeError, match="noisy"):
        noisy(noisy=False)
    with pytest.raises(ConfigError, match="depth"):
        PredictorVariant(Shift, {"depth": 3})


def test_capabilities_read_from_attributes_with_defaults():
    assert Capabilities.of(Shift) == Capabilities(True, True, "shift")
    assert Capabilities.of(lambda: None) == Capabilities()
    assert Capabilities.of(Shift, probabilistic=False).probabilistic is False
    assert (BasePredictor.probabilistic, BasePredictor.stochastic, BasePredictor.model_group) == (True, True, None)


# ------------------------------------------------------------ persistence
def test_the_header_is_written_once_for_every_predictor(tmp_path, data):
    p = Shift(noisy=True, jitter=0.3).fit(data.train)
    p.name = "shift-noisy"
    p.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / PREDICTOR_FILE).read_text())
    assert list(meta)[: len(HEADER_KEYS)] == list(HEADER_KEYS)
    assert meta["name"] == "shift-noisy" and meta["class"] == f"{__name__}:Shift" and meta["fitted"] is True
    assert meta["params"] == {"noisy": True, "scale": 1.0, "jitter": 0.3}  # the variant too, to rebuild it
    assert meta["state"] == {"n_train_": len(data.train)} and (tmp_path / "m" / "state.npz").is_file()
    q = Shift.load(tmp_path / "m")
    assert q.name == "shift-noisy" and q.noisy and q.fitted_
    np.testing.assert_array_equal(q.offset_, p.offset_)
    obs = data.test.observed()
    np.testing.assert_array_equal(q.predict(obs, 4, seed=1).mean, p.predict(obs, 4, seed=1).mean)


def test_an_unfitted_predictor_loads_unfitted(tmp_path, data):
    Shift(scale=3.0).save(tmp_path / "m")
    assert json.loads((tmp_path / "m" / PREDICTOR_FILE).read_text())["fitted"] is False
    q = Shift.load(tmp_path / "m")
    assert q.scale == 3.0
    with pytest.raises(NotFittedError):
        q.predict(data.test.observed(), 4)


def test_a_subclass_adds_state_and_files_of_its_own(tmp_path, data):
    p = WithFile().fit(data.train)
    p.save(tmp_path / "m")
    q = WithFile.load(tmp_path / "m")
    assert q.note_ == str(len(data.train)) and q.n_train_ == len(data.train)


def test_state_may_not_take_a_header_key(tmp_path):
    with pytest.raises(PredictorError, match="header key.*params"):
        ClaimsTheHeader().save(tmp_path / "m")


def test_loading_what_is_not_a_saved_predictor_names_the_file(tmp_path):
    with pytest.raises(ConfigError, match="predictor.json"):
        Shift.load(tmp_path / "nothing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / PREDICTOR_FILE).write_text("[1]")
    with pytest.raises(ConfigError, match="not a saved predictor"):
        Shift.load(tmp_path / "bad")


def test_files_written_before_the_template_still_load(tmp_path, data):
    """The layout of the former ``BasePredictor.save``: no ``fitted`` key, ``fitted_`` in the state."""
    (tmp_path / "m").mkdir()
    old = {"name": "shift", "class": f"{__name__}:Shift", "params": {"scale": 1.0},
           "state": {"fitted_": True, "n_train_": 5, "offset_": [0.5, 0.0]}}
    (tmp_path / "m" / PREDICTOR_FILE).write_text(json.dumps(old))
    q = Shift.load(tmp_path / "m")
    assert q.fitted_ and q.n_train_ == 5
    assert q.predict(data.test.observed(), 2).mean.shape == (len(data.test), 2, 2)


class Placed(BasePredictor):
    """A predictor with a runtime parameter: where it would run, not what it computes."""

    runtime_params = ("device",)

    def __init__(self, sigma: float = 1.0, device: str = "cpu"):
        self.sigma = sigma
        self.device = device

    def _predict(self, obs, horizon, seed):
        mean = np.repeat(obs.obs[:, -1:], horizon, axis=1)
        return Forecast(mean=mean, cov=np.broadcast_to(self.sigma * np.eye(2), mean.shape[:2] + (2, 2)).copy())


def test_runtime_params_are_accepted_but_not_hyper_parameters(tmp_path):
    p = Placed(device="auto")
    assert p.get_params() == {"sigma": 1.0} and "device" in accepted_params(Placed)
    p.set_params(device="cuda")
    assert p.device == "cuda"
    data = default_data()
    p.fit(data.train, data.val).save(tmp_path / "p")
    saved = json.loads((tmp_path / "p" / "predictor.json").read_text())
    assert "device" not in saved["params"] and Placed.load(tmp_path / "p").device == "cpu"
