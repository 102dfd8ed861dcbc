"""The conditional VAE ``lstm-cvae``: its objectives against direct formulas, its parameters, its cache key, its
determinism, a fork it must split, and a real-data run through the CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from bayes.cvae import DEFAULT_CVAE_SAMPLES, DEFAULT_LATENT_DIM, TrajectoryCVAE, cvae_samples, gaussian_kl
from bayes.models import gaussian_parameters
from tests.bayes.test_mdn import fork_windows
from toolkit.errors import ConfigError
from toolkit.metrics.best_of_k import min_fde_k
from toolkit.predictors.registry import create_predictor, get_predictor

ROOT = Path(__file__).resolve().parents[2]


def _close(actual: torch.Tensor, expected: torch.Tensor) -> None:
    """float32 agreement (numpy's check: torch.testing imports torch.distributed, seconds of a fast test)."""
    np.testing.assert_allclose(actual.detach().numpy(), expected.detach().numpy(), rtol=1e-5, atol=1e-5)


def _path_log_prob(out: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``log p(path)`` per window of Gaussian-head outputs ``(b, h, 5)``: the bivariate normal density of each
    step, ``-d^T C^-1 d / 2 - log det(2 pi C) / 2`` with ``C = L L^T``, summed over the steps (float64)."""
    mean, chol = gaussian_parameters(out.detach())
    cov = (chol @ chol.transpose(-1, -2)).double().numpy()
    d = (y - mean).double().numpy()
    maha = np.einsum("...i,...ij,...j->...", d, np.linalg.inv(cov), d)
    log_p = -0.5 * maha - 0.5 * np.log(np.linalg.det(2 * np.pi * cov))
    return torch.from_numpy(log_p.sum(axis=-1)).float()


def _net(**kwargs) -> TrajectoryCVAE:
    torch.manual_seed(0)
    return TrajectoryCVAE(8, 12, hidden_size=8, latent_dim=3, **kwargs)


def test_the_elbo_is_the_path_nll_plus_the_weighted_kl_of_a_direct_formula():
    net, x, y = _net(kl_weight=0.7), torch.randn(5, 8, 4), torch.randn(5, 12, 2)
    loss = net.objective(x, y, "elbo", torch.Generator().manual_seed(4), reduction="none")
    # the same draw, by hand: z = mu_q + std_q * eps, eps the generator's first normals
    h = net.encode(x)
    mu_q, std_q = net.posterior(h, y)
    mu_p, std_p = net.prior(h)
    z = mu_q + std_q * torch.randn(mu_q.shape, generator=torch.Generator().manual_seed(4))
    kl = torch.distributions.kl_divergence(torch.distributions.Normal(mu_q, std_q),
                                           torch.distributions.Normal(mu_p, std_p)).sum(dim=-1)
    _close(gaussian_kl(mu_q, std_q, mu_p, std_p), kl)
    _close(loss, -_path_log_prob(net.decode(h, z), y) + 0.7 * kl)
    mean = net.objective(x, y, "elbo", torch.Generator().manual_seed(4))
    _close(mean, loss.sum() / (5 * 12))  # per step, as the other networks' NLL
    # stable: a future far from everything gives a finite loss and finite gradients
    far = net.objective(x, torch.full_like(y, 1e4), "elbo", torch.Generator().manual_seed(0))
    far.backward()
    assert torch.isfinite(far) and all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_the_variety_loss_is_the_best_of_k_prior_draws_and_has_no_recognition_network():
    net, x, y = _net(variety_k=4), torch.randn(3, 8, 4), torch.randn(3, 12, 2)
    loss = net.objective(x, y, "variety", torch.Generator().manual_seed(1), reduction="none")
    h = net.encode(x)
    mu_p, std_p = net.prior(h)
    z = mu_p + std_p * torch.randn((4, 3, 3), generator=torch.Generator().manual_seed(1))
    nll = torch.stack([-_path_log_prob(net.decode(h, z[k]), y) for k in range(4)])
    _close(loss, nll.min(dim=0).values)
    assert not any(name.startswith(("future_encoder", "recognition")) for name, _ in net.named_parameters())
    with pytest.raises(ConfigError, match="its objective is 'variety', not 'elbo'"):
        net.objective(x, y, "elbo", torch.Generator())


def test_samples_are_prior_draws_decoded_and_drawn_from_the_decoder():
    net, x = _net(), torch.randn(4, 8, 4)
    samples = cvae_samples(net, x, 6, seed=2)
    g = torch.Generator().manual_seed(2)
    h = net.encode(x)
    mu, std = net.prior(h)
    z = mu + std * torch.randn((6, 4, 3), generator=g)
    mean, chol = gaussian_parameters(net.decode(h.repeat(6, 1), z.reshape(24, 3)))
    paths = mean + (chol @ torch.randn((*mean.shape, 1), generator=g)).squeeze(-1)
    np.testing.assert_allclose(samples, paths.view(6, 4, 12, 2).transpose(0, 1).detach().numpy(), rtol=1e-5,
                               atol=1e-6)


@pytest.mark.parametrize(("param", "value", "message"), [
    ("latent_dim", 0, "latent_dim must be an integer >= 1, got 0"),
    ("variety_k", 0, "variety_k must be an integer >= 1"),
    ("kl_weight", 0.0, "kl_weight must be a positive number, got 0.0"),
    ("n_samples", 2, "n_samples must be an integer >= 3"),
])
def test_a_bad_parameter_is_one_line_naming_it(param, value, message, data, cache_dir):
    predictor = create_predictor("lstm-cvae", tiny=True, overrides={param: value, "cache_dir": cache_dir})
    with pytest.raises(ConfigError, match=message) as info:
        predictor.fit(data.train, data.val)
    assert "\n" not in str(info.value) and str(info.value).startswith("lstm-cvae: ")


def test_the_parameters_are_the_cvaes_and_the_networks_without_the_grids_modes():
    predictor = create_predictor("lstm-cvae")
    params = predictor.get_params()
    assert (params["latent_dim"], params["kl_weight"], params["variety_k"], params["n_samples"],
            params["dropout"]) == (DEFAULT_LATENT_DIM, 1.0, 1, DEFAULT_CVAE_SAMPLES, 0.0)
    assert {"cv_residual", "speed_norm", "hidden_size", "epochs"} <= set(params)
    assert not {"mc", "mc_samples", "modes", "members", "gaussian", "laplace_hessian"} & set(params)
    info = get_predictor("lstm-cvae")
    assert info.probabilistic and info.model_group == "lstm-cvae"
    with pytest.raises(ConfigError, match="'lstm-cvae' has no parameter 'mc_samples'"):
        create_predictor("lstm-cvae", overrides={"mc_samples": 5}, strict=True)


def test_the_cache_key_holds_every_training_parameter_and_not_the_sample_count(data):
    base = create_predictor("lstm-cvae", tiny=True)
    key = base.model_cache_key(data.train, data.val)
    changed = {"hidden_size": 8, "latent_dim": 3, "kl_weight": 0.5, "variety_k": 5, "dropout": 0.1,
               "cv_residual": True, "speed_norm": True, "seed": 1}
    keys = {name: create_predictor("lstm-cvae", tiny=True, overrides={name: value}).model_cache_key(
        data.train, data.val) for name, value in changed.items()}
    assert key not in keys.values() and len(set(keys.values())) == len(changed)
    same = create_predictor("lstm-cvae", tiny=True, overrides={"n_samples": 50}).model_cache_key(data.train, data.val)
    assert same == key  # prediction only: 50 paths from the same trained model


@pytest.mark.slow
def test_predictions_are_seeded_and_the_options_of_every_network_apply(data, cache_dir):
    test = data.test.subset(np.arange(6))
    predictor = create_predictor("lstm-cvae", tiny=True, overrides={"cache_dir": cache_dir}).fit(data.train, data.val)
    first = predictor.predict(test.observed(), test.pred_len, seed=5)
    again = predictor.predict(test.observed(), test.pred_len, seed=5)
    other = predictor.predict(test.observed(), test.pred_len, seed=6)
    assert first.sample_kind == "native" and first.samples.shape == (6, DEFAULT_CVAE_SAMPLES, test.pred_len, 2)
    np.testing.assert_array_equal(first.samples, again.samples)
    assert not np.allclose(first.samples, other.samples)
    # relative, constant-velocity residual and speed units: the normaliser maps the samples to metres
    residual = create_predictor("lstm-cvae", tiny=True, overrides={
        "cache_dir": cache_dir, "epochs": 0, "cv_residual": True, "speed_norm": True}).fit(data.train, data.val)
    forecast = residual.predict(test.observed(), test.pred_len, seed=5)
    forecast.check()
    raw = cvae_samples(residual.net_, residual.normaliser_.inputs(test), DEFAULT_CVAE_SAMPLES, 5)
    np.testing.assert_allclose(forecast.samples, residual.normaliser_.to_world(raw, test.obs, test.dt))


@pytest.mark.slow
def test_the_variety_option_trains_another_loss(data, cache_dir):
    elbo = create_predictor("lstm-cvae", tiny=True, overrides={"cache_dir": cache_dir}).fit(data.train, data.val)
    variety = create_predictor("lstm-cvae", tiny=True, overrides={"cache_dir": cache_dir, "variety_k": 3}).fit(
        data.train, data.val)
    assert (elbo._train_config().loss, variety._train_config().loss) == ("elbo", "variety")
    assert variety.describe_fit()["cache_key"] != elbo.describe_fit()["cache_key"]
    assert variety.describe_fit()["epochs_run"] >= 1
    assert np.isfinite(variety.describe_fit()["best_val_loss"])
    assert variety.describe_fit()["best_val_loss"] != elbo.describe_fit()["best_val_loss"]
    test = data.test.subset(np.arange(4))
    variety.predict(test.observed(), test.pred_len, seed=0).check()


@pytest.mark.slow
def test_on_a_fork_the_cvae_samples_both_branches_and_wins_best_of_20(tmp_path):
    train, test = fork_windows(160, seed=0), fork_windows(60, seed=1)
    budget = {"hidden_size": 16, "epochs": 20, "lr": 1e-2, "patience": 20, "dropout": 0.0, "cache_dir": str(tmp_path)}
    cvae = create_predictor("lstm-cvae", overrides=budget).fit(train)
    forecast = cvae.predict(test.observed(), test.pred_len, seed=0)
    left = forecast.samples[:, :, -1, 1] > test.obs[:, None, -1, 1]  # (n, samples): the path ends on the left
    assert 0.3 < left.mean() < 0.7 and np.mean(left.any(axis=1) & ~left.all(axis=1)) > 0.9
    het = create_predictor("lstm-het", overrides=budget).fit(train)
    cvae_best = min_fde_k(forecast, test.future, k=20).mean()
    het_best = min_fde_k(het.predict(test.observed(), test.pred_len, seed=0), test.future, k=20).mean()
    # a CVAE that ignores its latent is a Gaussian-head network like the -het one: measured 0.99 of its best-of-20
    # FDE with kl_weight=1000 (the latent made useless), 0.28 with the ELBO
    assert cvae_best < 0.5 * het_best


@pytest.mark.slow
def test_compare_on_real_zara1_gives_finite_best_of_20_and_kde_nll(tmp_path, data_dir):
    out = tmp_path / "lb.csv"
    res = subprocess.run(
        [sys.executable, str(ROOT / "cli.py"), "compare", "--datasets", "zara1", "--predictors", "lstm-cvae",
         "--quick", "--epochs", "1", "--stride", "10", "--bootstrap", "50", "--quiet", "--backend", "inline",
         "--data-dir", str(data_dir), "--cache-dir", str(tmp_path / "cache"), "--out", str(out)],
        capture_output=True, text=True, env={**os.environ, "TRAJ_QUIET": "1"}, timeout=600)
    assert res.returncode == 0, res.stderr
    row = pd.read_csv(out).query("dataset == 'zara1'").iloc[0]
    assert row["status"] == "ok" and row["predictor"] == "lstm-cvae"
    for column in ("ade", "fde", "min_ade_20", "min_fde_20", "kde_nll"):
        assert np.isfinite(row[column]), column
