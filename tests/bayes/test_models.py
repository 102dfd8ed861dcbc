"""Shapes, causality and dropout of the three networks."""

from __future__ import annotations

import pytest
import torch

from bayes.models import ARCHITECTURES, CNN1D, build_network, seeded_dropout
from toolkit.errors import ConfigError

SMALL = {
    "lstm": {"hidden_size": 8},
    "cnn": {"filters": (8, 6, 6)},
    "cnn-lstm": {"filters": (8, 6), "hidden_size": 8},
}


def _net(arch, **kw):
    torch.manual_seed(0)
    return build_network(arch, 8, 12, dropout=0.3, **{**SMALL[arch], **kw})


@pytest.mark.parametrize("arch", list(ARCHITECTURES))
def test_output_shape(arch):
    out = _net(arch)(torch.randn(5, 8, 4))
    assert out.shape == (5, 12, 2)


@pytest.mark.parametrize("arch", list(ARCHITECTURES))
def test_no_generator_is_deterministic_and_a_generator_is_reproducible(arch):
    net = _net(arch)
    x = torch.randn(4, 8, 4)
    with torch.no_grad():
        assert torch.equal(net(x), net(x))
        a = net(x, torch.Generator().manual_seed(5))
        b = net(x, torch.Generator().manual_seed(5))
        c = net(x, torch.Generator().manual_seed(6))
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    assert not torch.allclose(a, net(x))


def test_seeded_dropout_scales_kept_elements_and_leaves_global_rng_alone():
    x = torch.ones(10_000)
    state = torch.get_rng_state()
    y = seeded_dropout(x, 0.2, torch.Generator().manual_seed(0))
    assert torch.equal(torch.get_rng_state(), state)
    kept = y[y != 0]
    assert torch.allclose(kept, torch.full_like(kept, 1 / 0.8))
    assert 0.17 < float((y == 0).float().mean()) < 0.23
    assert torch.equal(seeded_dropout(x, 0.2, None), x)


@pytest.mark.parametrize("head", ["flatten", "time-distributed"])
def test_cnn_convolutions_are_causal(head):
    """Changing the last observed step must not change the convolution outputs of earlier steps."""
    net = _net("cnn", head=head)
    x = torch.randn(3, 8, 4)
    x2 = x.clone()
    x2[:, -1] += 5.0
    h1 = net.conv3(torch.relu(net.conv2(torch.relu(net.conv1(x.transpose(1, 2))))))
    h2 = net.conv3(torch.relu(net.conv2(torch.relu(net.conv1(x2.transpose(1, 2))))))
    assert torch.allclose(h1[..., :-1], h2[..., :-1])
    assert not torch.allclose(h1[..., -1], h2[..., -1])
    assert net(x).shape == (3, 12, 2)


def test_bad_architecture_parameters_raise_config_error():
    with pytest.raises(ConfigError, match="unknown architecture"):
        build_network("transformer", 8, 12)
    with pytest.raises(ConfigError, match="dropout"):
        build_network("lstm", 8, 12, dropout=1.0)
    with pytest.raises(ConfigError, match="filters"):
        CNN1D(8, 12, filters=(8, 8))
    with pytest.raises(ConfigError, match="head"):
        CNN1D(8, 12, head="dense")
