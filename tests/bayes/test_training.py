"""Representation, normalisation, validation hold-out and the seeded training loop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from bayes.models import build_network
from bayes.training import Normaliser, TrainConfig, holdout_validation, train_network
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError


@pytest.fixture(scope="module")
def windows():
    return track_windows(synthetic_recording(n_agents=20, n_steps=30, seed=4), 8, 12, stride=2)


def _shifted(w, offset):
    return replace(w, obs=w.obs + offset, future=w.future + offset)


def test_normaliser_standardises_training_targets_and_round_trips(windows):
    norm = Normaliser.fit(windows, relative=True)
    y = norm.targets(windows).numpy().reshape(-1, 2)
    np.testing.assert_allclose(y.mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(y.std(axis=0), 1.0, atol=1e-4)
    x = norm.inputs(windows).numpy().reshape(-1, 4)
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=1e-5)
    back = norm.to_world(norm.targets(windows).numpy(), windows.obs)
    np.testing.assert_allclose(back, windows.future, atol=1e-4)
    again = Normaliser.from_dict(norm.to_dict())
    np.testing.assert_array_equal(again.target_std, norm.target_std)


def test_relative_representation_is_translation_invariant(windows):
    norm = Normaliser.fit(windows, relative=True)
    moved = _shifted(windows, np.array([100.0, -40.0]))
    np.testing.assert_allclose(norm.inputs(moved).numpy(), norm.inputs(windows).numpy(), atol=1e-4)
    outputs = np.random.default_rng(0).standard_normal((len(windows), 3, 12, 2))
    np.testing.assert_allclose(
        norm.to_world(outputs, moved.obs) - norm.to_world(outputs, windows.obs),
        np.broadcast_to([100.0, -40.0], outputs.shape),
        atol=1e-9,
    )
    absolute = Normaliser.fit(windows, relative=False)
    assert not np.allclose(absolute.inputs(moved).numpy(), absolute.inputs(windows).numpy())


def test_holdout_validation_holds_out_whole_pedestrians(windows):
    train, val = holdout_validation(windows, seed=0)
    assert len(train) + len(val) == len(windows)
    assert len(val) >= int(0.1 * len(windows))
    assert not set(train.agent) & set(val.agent)
    train2, val2 = holdout_validation(windows, seed=0)
    np.testing.assert_array_equal(val.obs, val2.obs)


def _train(windows, seed, epochs=3):
    norm = Normaliser.fit(windows)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = build_network("lstm", 8, 12, dropout=0.2, hidden_size=8)
    x, y = norm.inputs(windows), norm.targets(windows)
    report = train_network(net, x, y, x[:20], y[:20], TrainConfig(epochs=epochs, batch_size=16, seed=seed))
    return net, report


def test_same_seed_same_weights_and_global_rng_untouched(windows):
    state = torch.get_rng_state()
    net_a, report_a = _train(windows, seed=3)
    net_b, _ = _train(windows, seed=3)
    net_c, _ = _train(windows, seed=4)
    assert torch.equal(torch.get_rng_state(), state)
    for (k, a), b in zip(net_a.state_dict().items(), net_b.state_dict().values()):
        assert torch.equal(a, b), k
    assert any(not torch.equal(a, c) for a, c in zip(net_a.state_dict().values(), net_c.state_dict().values()))
    assert report_a.epochs_run == 3 and len(report_a.history) == 3


def test_training_lowers_the_loss_and_restores_the_best_epoch(windows):
    net, report = _train(windows, seed=0, epochs=8)
    losses = [h["val_loss"] for h in report.history]
    assert report.best_val_loss == pytest.approx(min(losses))
    assert report.best_epoch == 1 + int(np.argmin(losses))
    assert report.history[-1]["loss"] < report.history[0]["loss"]


def test_early_stopping_stops_when_validation_does_not_improve(windows):
    norm = Normaliser.fit(windows)
    net = build_network("cnn", 8, 12, filters=(4, 4, 4))
    x, y = norm.inputs(windows), norm.targets(windows)
    # a validation set with random targets cannot improve for long
    y_val = torch.from_numpy(np.random.default_rng(0).standard_normal((20, 12, 2)).astype(np.float32)) * 50
    report = train_network(net, x, y, x[:20], y_val, TrainConfig(epochs=200, patience=2, lr=0.05, seed=0))
    assert report.stopped_early and report.epochs_run < 200


def test_train_config_rejects_bad_values():
    with pytest.raises(ConfigError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ConfigError, match="epochs"):
        TrainConfig(epochs=-1)


def test_cv_residual_targets_are_corrections_to_constant_velocity(windows):
    norm = Normaliser.fit(windows, relative=True, cv_residual=True)
    back = norm.to_world(norm.targets(windows).numpy(), windows.obs)
    np.testing.assert_allclose(back, windows.future, atol=1e-4)
    step = windows.obs[:, -1] - windows.obs[:, -2]
    exact_cv = windows.obs[:, -1:] + step[:, None] * np.arange(1, 13)[None, :, None]
    zero_outputs = (np.zeros((len(windows), 12, 2)) - norm.target_mean) / norm.target_std
    np.testing.assert_allclose(norm.to_world(zero_outputs, windows.obs), exact_cv, atol=1e-9)
    assert Normaliser.from_dict(norm.to_dict()).cv_residual is True
