"""Heteroscedastic (Gaussian-head) networks: the head, its loss, the map to metres, sharing, learning."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bayes import cache
from bayes.models import CHOLESKY_FLOOR, gaussian_parameters
from bayes.training import Normaliser, gaussian_nll
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError
from toolkit.gaussian import mahalanobis_sq
from toolkit.predictors.conformance import default_data
from toolkit.predictors.registry import create_predictor

CHI2_2DOF_95 = 5.991464547107979


def test_gaussian_head_gives_a_floored_cholesky_factor():
    out = torch.tensor([[1.0, 2.0, -50.0, 0.0, 3.0]])
    mean, chol = gaussian_parameters(out)
    torch.testing.assert_close(mean, torch.tensor([[1.0, 2.0]]))
    assert chol[0, 0, 0] >= CHOLESKY_FLOOR and chol[0, 0, 1] == 0 and chol[0, 1, 0] == 3.0
    assert torch.allclose(chol[0, 1, 1], torch.nn.functional.softplus(torch.tensor(0.0)) + CHOLESKY_FLOOR)


def test_gaussian_nll_equals_the_bivariate_normal_log_density():
    torch.manual_seed(0)
    out, y = torch.randn(4, 3, 5), torch.randn(4, 3, 2)
    mean, chol = gaussian_parameters(out)
    expected = -torch.distributions.MultivariateNormal(mean, scale_tril=chol).log_prob(y)
    torch.testing.assert_close(gaussian_nll(out, y, reduction="none"), expected)
    torch.testing.assert_close(gaussian_nll(out, y), expected.mean())


@pytest.mark.parametrize("cv_residual", [False, True])
def test_covariance_maps_to_metres_as_the_outputs_do(cv_residual):
    data = default_data()
    normaliser = Normaliser.fit(data.train, cv_residual=cv_residual)
    obs = data.test.obs[:2]
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2, 12, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2)
    draws = rng.normal(size=(2, 20_000, 12, 2))
    outputs = np.einsum("nhij,nshj->nshi", np.linalg.cholesky(cov), draws)
    world = normaliser.to_world(outputs, obs)
    centred = world - world.mean(axis=1, keepdims=True)
    empirical = np.einsum("nshi,nshj->nhij", centred, centred) / draws.shape[1]
    mapped = normaliser.cov_to_world(cov)
    std = np.sqrt(np.diagonal(mapped, axis1=-2, axis2=-1))
    # sampling error of a covariance entry is about sqrt(2 / S) of the product of the standard deviations
    assert np.all(np.abs(mapped - empirical) < 0.06 * std[..., :, None] * std[..., None, :])


def test_het_and_het_mc_share_one_model_apart_from_the_point_network(tmp_path):
    cache.clear_memory_cache()
    data = default_data()
    fit = {}
    for name in ("lstm-het", "lstm-het-mc", "lstm"):
        fit[name] = create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(
            data.train, data.val).describe_fit()
    assert fit["lstm-het"]["cache_key"] == fit["lstm-het-mc"]["cache_key"] != fit["lstm"]["cache_key"]
    assert fit["lstm-het-mc"]["cache"] == "memory"
    point = create_predictor("lstm", tiny=True)
    assert not {"gaussian", "ensemble", "members"} & set(point._training_params())


def test_het_det_forecast_is_gaussian_and_het_mc_a_mixture(tmp_path):
    data = default_data()
    det = create_predictor("cnn-het", tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(data.train, data.val)
    mc = create_predictor("cnn-het-mc", tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(data.train, data.val)
    obs = data.test.observed()
    gaussian, mixture = det.predict(obs, 12, seed=0), mc.predict(obs, 12, seed=0)
    assert gaussian.samples is None and gaussian.cov.shape == (len(obs), 12, 2, 2)
    assert mixture.samples.shape[1] == 100
    # MC dropout adds the spread of the pass means to the predicted covariances
    assert np.linalg.det(mixture.cov).mean() > 0


@pytest.mark.parametrize("overrides, message", [
    ({"dropout": 0.2}, "without dropout"),
    ({"members": 0}, "members must be >= 1"),
])
def test_ensemble_refuses_what_it_cannot_train(overrides, message, tmp_path):
    data = default_data()
    predictor = create_predictor("lstm-ens", tiny=True, overrides={"cache_dir": str(tmp_path), **overrides})
    with pytest.raises(ConfigError, match=message):
        predictor.fit(data.train, data.val)


# ------------------------------------------------------------------ learning
SCENE = dict(n_steps=36, measurement_std=0.05, process_std=0.05)
#: A short, fast training; without dropout, so that the predicted variance is not widened to cover dropout noise.
BUDGET = dict(epochs=40, patience=40, lr=1e-2, batch_size=32, dropout=0.0)


@pytest.fixture(scope="module")
def walkers():
    train = track_windows(synthetic_recording(n_agents=40, seed=11, **SCENE), 8, 12, stride=2)
    val = track_windows(synthetic_recording(n_agents=10, seed=12, **SCENE), 8, 12, stride=4)
    test = track_windows(synthetic_recording(n_agents=20, seed=13, **SCENE), 8, 12, stride=4)
    return train, val, test


def _ade_and_coverage(predictor, windows):
    forecast = predictor.predict(windows.observed(), windows.pred_len, seed=0)
    diff = windows.future - forecast.mean
    coverage = 100 * float((mahalanobis_sq(diff, forecast.cov) <= CHI2_2DOF_95).mean())
    return float(np.linalg.norm(diff, axis=-1).mean()), coverage


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lstm-het", "lstm-ens"])
def test_gaussian_head_learns_and_covers_held_out_walkers(name, walkers, tmp_path):
    train, val, test = walkers
    budget = {k: v for k, v in BUDGET.items() if not (name.endswith("-ens") and k == "dropout")}
    overrides = {"cache_dir": str(tmp_path), **budget}
    untrained = create_predictor(name, overrides={**overrides, "epochs": 0}).fit(train, val)
    trained = create_predictor(name, overrides=overrides).fit(train, val)
    (before, _), (after, coverage) = _ade_and_coverage(untrained, test), _ade_and_coverage(trained, test)
    assert after < 0.2 * before, f"{name}: ADE {after:.3f} after training vs {before:.3f} before"
    low = 85.0 if name == "lstm-het" else 90.0
    assert low <= coverage <= 99.9, f"{name}: 95 % coverage {coverage:.1f} % on held-out walkers"
