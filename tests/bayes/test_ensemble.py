"""Deep ensembles: the vectorised training gives the members that training them one by one gives."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from torch import nn
from torch.func import functional_call, stack_module_state

from bayes.ensemble import Ensemble, _grouped_template, member_configs, train_ensemble
from bayes.training import TrainConfig, train_network
from toolkit.errors import ConfigError

SIZES = {"lstm": {"hidden_size": 8}, "cnn": {"filters": [8, 8, 4]}, "cnn-lstm": {"filters": [8, 4], "hidden_size": 8}}


def _data(n, seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 8, 4, generator=g)
    y = 0.5 * x[:, -1:, :2].expand(-1, 12, -1) + 0.3 * torch.randn(n, 12, 2, generator=g)
    return x, y


@pytest.mark.parametrize("arch", sorted(SIZES))
def test_grouped_network_computes_every_member_on_its_own_rows(arch):
    ensemble = Ensemble.build(arch, 8, 12, 3, 0, dropout=0.0, n_outputs=5, **SIZES[arch])
    params, _ = stack_module_state(list(ensemble.members))
    x = torch.randn(3, 4, 8, 4)  # member, batch, step, feature
    with torch.no_grad():
        got = functional_call(_grouped_template(ensemble.members[0], 3), params, (x.reshape(12, 8, 4),))
        for m, member in enumerate(ensemble.members):
            torch.testing.assert_close(got[4 * m:4 * (m + 1)], member(x[m]), rtol=1e-5, atol=1e-6)


def test_grouping_refuses_layers_it_does_not_know():
    net = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2))
    with pytest.raises(ConfigError, match="BatchNorm1d"):
        _grouped_template(net, 2)


@pytest.mark.slow
@pytest.mark.parametrize("arch", sorted(SIZES))
def test_vectorised_training_gives_the_members_of_one_by_one_training(arch):
    x, y = _data(96, 1)
    x_val, y_val = _data(32, 2)
    # a high learning rate and patience 1 make the members stop at different epochs
    config = TrainConfig(epochs=6, batch_size=16, lr=3e-2, patience=1, lr_patience=0, seed=3, loss="gaussian_nll")
    ensemble = Ensemble.build(arch, 8, 12, 3, config.seed, dropout=0.0, n_outputs=5, **SIZES[arch])
    initial = [copy.deepcopy(member) for member in ensemble.members]
    report = train_ensemble(ensemble, x, y, x_val, y_val, config)
    stopped_at = [max(h["epoch"] for h in report.history if h["member_val_loss"][m] is not None) for m in range(3)]
    for m, (net, member_config) in enumerate(zip(initial, member_configs(config, 3))):
        alone = train_network(net, x, y, x_val, y_val, member_config)
        assert alone.epochs_run == stopped_at[m], f"member {m} stopped at another epoch"
        for (name, expected), got in zip(net.state_dict().items(), ensemble.members[m].state_dict().values()):
            torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5, msg=f"member {m}, {name}")
    assert min(stopped_at) < config.epochs, f"no member stopped early ({stopped_at}); the test checks freezing"


def test_members_have_their_own_initial_weights():
    ensemble = Ensemble.build("lstm", 8, 12, 3, 0, dropout=0.0, n_outputs=5, hidden_size=8)
    first = [m.output.weight.detach().numpy() for m in ensemble.members]
    assert not np.allclose(first[0], first[1]) and not np.allclose(first[1], first[2])
    again = Ensemble.build("lstm", 8, 12, 3, 0, dropout=0.0, n_outputs=5, hidden_size=8)
    np.testing.assert_array_equal(again.members[2].output.weight.detach().numpy(), first[2])


def test_members_with_dropout_are_refused():
    x, y = _data(16, 0)
    ensemble = Ensemble.build("cnn", 8, 12, 2, 0, dropout=0.2, n_outputs=5, filters=[4, 4, 4])
    with pytest.raises(ConfigError, match="without dropout"):
        train_ensemble(ensemble, x, y, None, None, TrainConfig(epochs=1, loss="gaussian_nll"))
