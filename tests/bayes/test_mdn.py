"""Mixture-density heads (``-mdn``): the loss, the forecast's mixture, the variant's parameters, and a fork."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bayes.mdn import DEFAULT_CNN_RANK, DEFAULT_MODES, build_mdn, mdn_components, mdn_nll, mdn_outputs
from bayes.models import gaussian_parameters
from bayes.predictors import LSTMPredictor
from toolkit.errors import ConfigError
from toolkit.metrics.best_of_k import min_ade_k
from toolkit.metrics.scores import mixture_nll
from toolkit.mixture import mixture_moments
from toolkit.predictors.conformance import default_data
from toolkit.predictors.registry import create_predictor, get_predictor
from toolkit.windows import Windows


def _torch_mixture_log_prob(out: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``log p(path)`` per window by torch.distributions: a mixture of products of bivariate normals."""
    gaussians, logits = mdn_outputs(out)  # (b, h, K, 5), (b, K)
    mean, chol = gaussian_parameters(gaussians)
    steps = torch.distributions.MultivariateNormal(mean.transpose(1, 2), scale_tril=chol.transpose(1, 2))
    paths = torch.distributions.Independent(steps, 1)  # batch (b, K), event (h, 2)
    mixture = torch.distributions.MixtureSameFamily(torch.distributions.Categorical(logits=logits), paths)
    return mixture.log_prob(y)


def _random_outputs(batch=4, horizon=3, modes=3, seed=0) -> torch.Tensor:
    torch.manual_seed(seed)
    out = torch.randn(batch, horizon, 6 * modes)
    out[..., 5 * modes:] = torch.randn(batch, 1, modes)  # the logits repeat on every step
    return out


@pytest.mark.slow
def test_mdn_nll_is_the_negative_log_likelihood_of_the_whole_path_under_the_mixture():
    out, y = _random_outputs(), torch.randn(4, 3, 2)
    expected = -_torch_mixture_log_prob(out, y)
    torch.testing.assert_close(mdn_nll(out, y, reduction="none"), expected)
    torch.testing.assert_close(mdn_nll(out, y, reduction="sum"), expected.sum())
    torch.testing.assert_close(mdn_nll(out, y), expected.sum() / (4 * 3))  # per step, as the -het heads' NLL


def test_mdn_nll_is_stable_and_has_gradients_far_from_every_mode():
    out = _random_outputs().requires_grad_(True)
    y = torch.full((4, 3, 2), 1e4)  # every mode's likelihood underflows to zero in float32
    loss = mdn_nll(out, y)
    loss.backward()
    assert torch.isfinite(loss) and torch.all(torch.isfinite(out.grad))


def test_the_network_gives_k_modes_and_one_weight_per_mode_and_window():
    net = build_mdn("cnn", 8, 12, modes=4, filters=(8, 8, 8))
    out = net(torch.randn(5, 8, 4))
    assert out.shape == (5, 12, 24) and net.n_outputs == 24
    assert torch.equal(out[:, 0, 20:], out[:, 7, 20:])  # the logits are the window's, not the step's
    weights, means, covs = mdn_components(out.detach().numpy())
    assert weights.shape == (5, 4) and means.shape == (5, 4, 12, 2) and covs.shape == (5, 4, 12, 2, 2)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    with pytest.raises(ConfigError, match="modes must be >= 1"):
        build_mdn("lstm", 8, 12, modes=0)


@pytest.mark.slow
@pytest.mark.parametrize(("cv_residual", "speed_norm"), [(False, False), (True, False), (True, True)])
def test_the_forecast_is_the_networks_mixture_in_metres(cv_residual, speed_norm, tmp_path):
    data = default_data()
    predictor = create_predictor("lstm-mdn", tiny=True, overrides={
        "cache_dir": str(tmp_path), "modes": 3, "epochs": 0, "cv_residual": cv_residual,
        "speed_norm": speed_norm}).fit(data.train, data.val)
    test = data.test.subset(np.arange(4))
    forecast = predictor.predict(test.observed(), test.pred_len, seed=0)
    forecast.check()
    weights, means, covs = mdn_components(
        predictor.net_(predictor.normaliser_.inputs(test)).detach().numpy())
    mix = forecast.mixture  # (the network's float32 outputs round differently in a batch of other size)
    np.testing.assert_allclose(mix.weights, weights, rtol=1e-5)
    normaliser = predictor.normaliser_
    np.testing.assert_allclose(mix.means, normaliser.to_world(means, test.obs, test.dt), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(mix.covs, normaliser.cov_to_world(covs, test.obs, test.dt), rtol=1e-4, atol=1e-9)
    mean, cov = mixture_moments(mix.means, mix.covs, mix.weights)
    np.testing.assert_allclose(forecast.mean, mean)
    np.testing.assert_allclose(forecast.cov, cov)
    assert np.all(np.isfinite(mixture_nll(forecast, test.future)))


def test_modes_is_a_parameter_of_the_mdn_variants_only(tmp_path):
    mdn = create_predictor("cnn-lstm-mdn")
    assert mdn.get_params()["modes"] == DEFAULT_MODES == 5
    assert "modes" not in create_predictor("cnn-lstm-het").get_params()
    assert get_predictor("lstm-mdn").model_group == "lstm-mdn"
    with pytest.raises(ConfigError, match="not combined with gaussian"):
        LSTMPredictor(mdn=True, gaussian=True, epochs=0, cache_dir=str(tmp_path)).fit(default_data().train)
    with pytest.raises(ConfigError, match="modes must be >= 1, got 0"):
        LSTMPredictor(mdn=True, modes=0, epochs=0, cache_dir=str(tmp_path)).fit(default_data().train)


def test_the_cnn_flatten_head_reads_a_rank_64_bottleneck_by_default_and_the_others_keep_full_rank():
    cnn = create_predictor("cnn-mdn")
    assert cnn.get_params()["mdn_rank"] is None and cnn.resolved_mdn_rank() == DEFAULT_CNN_RANK == 64
    net = cnn._new_network(8, 12)
    assert (net.bottleneck.in_features, net.bottleneck.out_features) == (512, 64)
    assert (net.output.in_features, net.output.out_features) == (64, 12 * 5 * DEFAULT_MODES)
    assert net.weights_head.in_features == 64 and net.base.output is net.output
    composed = net.output.weight @ net.bottleneck.weight  # (300, 512): the rank-64 map of the last layer
    assert torch.linalg.matrix_rank(composed.detach()) == 64
    out = net(torch.randn(3, 8, 4))
    assert out.shape == (3, 12, 6 * DEFAULT_MODES)

    def n_weights(module):
        return sum(p.numel() for p in module.parameters())

    het = n_weights(create_predictor("cnn-het")._new_network(8, 12))
    full = create_predictor("cnn-mdn", overrides={"mdn_rank": 0})._new_network(8, 12)
    assert not hasattr(full, "bottleneck") and full.output.in_features == 512
    assert n_weights(net) < 1.25 * het < 2 * het < n_weights(full)  # 116 913, 95 036, 220 721
    assert create_predictor("cnn-mdn", overrides={"head": "time-distributed"}).resolved_mdn_rank() == 0
    for name in ("lstm-mdn", "cnn-lstm-mdn"):
        assert create_predictor(name).resolved_mdn_rank() == 0
        assert not hasattr(create_predictor(name)._new_network(8, 12), "bottleneck")


def test_mdn_rank_joins_the_cache_key_only_where_it_gives_a_bottleneck():
    train = default_data().train

    def key(name, **overrides):
        return create_predictor(name, overrides=overrides).model_cache_key(train)

    assert key("cnn-mdn") == key("cnn-mdn", mdn_rank=64) != key("cnn-mdn", mdn_rank=0)
    assert key("cnn-mdn", mdn_rank=32) not in {key("cnn-mdn"), key("cnn-mdn", mdn_rank=0)}
    # a full-rank head keeps the key it had before the option existed
    assert key("lstm-mdn") == key("lstm-mdn", mdn_rank=0)
    assert "mdn_rank" not in create_predictor("lstm-mdn")._training_params()
    assert create_predictor("cnn-mdn")._training_params()["mdn_rank"] == 64
    assert "mdn_rank" not in create_predictor("cnn-het").get_params()


@pytest.mark.parametrize("rank", [-1, 1.5, True, "64", "abc"])
def test_a_bad_mdn_rank_is_one_line_before_any_work(rank, tmp_path):
    with pytest.raises(ConfigError, match="mdn_rank must be") as err:
        create_predictor("cnn-mdn", tiny=True, overrides={"mdn_rank": rank, "cache_dir": str(tmp_path)}).fit(
            default_data().train)
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="mdn_rank must be"):  # the cache key is never computed from it
        create_predictor("cnn-mdn", overrides={"mdn_rank": rank}).model_cache_key(default_data().train)
    with pytest.raises(ConfigError, match="mdn_rank must be an integer >= 0"):
        build_mdn("cnn", 8, 12, modes=2, rank=-2)


# ----------------------------------------------------------------- the fork
def fork_windows(n: int, seed: int, obs_len: int = 8, pred_len: int = 12) -> Windows:
    """Walkers along +x at 0.4-0.6 m per step that turn left or right, with equal probability, when the future
    starts (0.3 m sideways per step): two branches of whole paths, 7 m apart at the last step."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0.4, 0.6, n)[:, None]
    start = rng.uniform(-5, 5, (n, 1, 2))
    side = rng.choice([-1.0, 1.0], n)[:, None]
    t_obs, t_fut = np.arange(1 - obs_len, 1), np.arange(1, pred_len + 1)
    obs = start + np.stack([speed * t_obs, 0 * speed * t_obs], -1) + rng.normal(scale=0.01, size=(n, obs_len, 2))
    fut = start + np.stack([speed * t_fut, side * 0.3 * t_fut], -1) + rng.normal(scale=0.02, size=(n, pred_len, 2))
    return Windows(obs=obs, future=fut, agent=np.array([f"fork:{i}" for i in range(n)]),
                   start_frame=np.zeros(n), source=np.array(["fork"] * n))


@pytest.mark.slow
@pytest.mark.parametrize(("arch", "size", "rank"), [("lstm", {"hidden_size": 16}, {}),
                                                    ("cnn", {"filters": [16, 8, 8]}, {"mdn_rank": 8})])
def test_on_a_fork_the_mdn_puts_half_its_weight_on_each_branch_and_wins_best_of_20(arch, size, rank, tmp_path):
    train, test = fork_windows(200, seed=0), fork_windows(100, seed=1)
    budget = {**size, "epochs": 25, "lr": 1e-2, "patience": 25, "cache_dir": str(tmp_path)}
    het = create_predictor(f"{arch}-het", overrides=budget).fit(train)
    mdn = create_predictor(f"{arch}-mdn", overrides={**budget, **rank, "modes": 2}).fit(train)
    assert getattr(mdn.net_, "rank", 0) == rank.get("mdn_rank", 0)
    forecast = mdn.predict(test.observed(), test.pred_len, seed=0)
    mix = forecast.mixture
    left = mix.means[:, :, -1, 1] > test.obs[:, None, -1, 1]  # (n, K): the mode ends on the left branch
    weight_left = (mix.weights * left).sum(axis=1)
    assert abs(weight_left.mean() - 0.5) < 0.1 and np.all((weight_left > 0.25) & (weight_left < 0.75))
    mdn_best = min_ade_k(forecast, test.future, k=20).mean()
    het_best = min_ade_k(het.predict(test.observed(), test.pred_len, seed=0), test.future, k=20).mean()
    assert mdn_best < 0.5 * het_best
