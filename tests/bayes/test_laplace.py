"""Last-layer Laplace variants (``-la``, ``-het-la``): sharing, the joint Gaussian, learning, coverage, persistence,
and the listing and errors without laplace-torch."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from bayes.laplace import LAPLACE_PACKAGE, oas_covariance
from toolkit.data.cutting import track_windows
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError
from toolkit.gaussian import mahalanobis_sq
from toolkit.metrics.trajectory import path_coverage
from toolkit.predictors.conformance import default_data
from toolkit.predictors.declared import predictor_listing
from toolkit.predictors.registry import check_installed, create_predictor, installed_predictors

ROOT = Path(__file__).resolve().parents[2]
CHI2_2DOF_95 = 5.991464547107979
LA_NAMES = ["lstm-la", "cnn-la", "cnn-lstm-la", "lstm-het-la", "cnn-het-la", "cnn-lstm-het-la"]
SCENE = dict(n_steps=36, measurement_std=0.05, process_std=0.05)
BUDGET = dict(epochs=40, patience=40, lr=1e-2, batch_size=32, dropout=0.0)


@pytest.fixture(scope="module")
def walkers():
    train = track_windows(synthetic_recording(n_agents=40, seed=11, **SCENE), 8, 12, stride=2)
    val = track_windows(synthetic_recording(n_agents=10, seed=12, **SCENE), 8, 12, stride=4)
    test = track_windows(synthetic_recording(n_agents=20, seed=13, **SCENE), 8, 12, stride=4)
    return train, val, test


@pytest.mark.slow
def test_laplace_variant_reuses_its_base_model_and_keeps_its_cache_key(tmp_path):
    data = default_data()
    train, val, test = data.train, data.val, data.test
    for base, la in (("lstm", "lstm-la"), ("cnn-het", "cnn-het-la")):
        plain = create_predictor(base, tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(train, val)
        laplace = create_predictor(la, tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(train, val)
        assert laplace.describe_fit()["cache_key"] == plain.describe_fit()["cache_key"]
        assert laplace.describe_fit()["cache"] in ("memory", "disk")  # not retrained
        assert "laplace_hessian" not in plain.get_params()
        assert laplace.get_params()["laplace_hessian"] == "auto"
        mean = plain.predict(test.observed(), test.pred_len).mean
        np.testing.assert_allclose(laplace.predict(test.observed(), test.pred_len).mean, mean, atol=1e-5)


@pytest.mark.parametrize("name", ["lstm-la", "cnn-het-la"])
def test_joint_covariance_is_psd_and_its_blocks_are_the_marginals(name, tmp_path):
    data = default_data()
    train, val, test = data.train, data.val, data.test
    predictor = create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(train, val)
    forecast = predictor.predict(test.observed(), 5)
    joint = forecast.joint_cov
    assert joint.shape == (len(test), 10, 10)
    np.testing.assert_allclose(joint, joint.transpose(0, 2, 1), atol=1e-12)
    assert np.linalg.eigvalsh(joint).min() > 0
    blocks = joint.reshape(len(test), 5, 2, 5, 2)
    for t in range(5):
        np.testing.assert_allclose(forecast.cov[:, t], blocks[:, t, :, t, :], rtol=1e-12)
    cross = np.abs(blocks[:, 0, :, 4, :]).max()
    if name == "lstm-la":
        # one last layer shared by every step, residual paths from validation: the steps are correlated
        assert cross > 1e-6
    else:
        # a dense layer with its own weights per step, the Gaussian head's noise independent across steps:
        # independent posteriors of the steps' weights
        assert cross == 0.0
    # a shorter horizon is the leading block of the longer one
    np.testing.assert_allclose(predictor.predict(test.observed(), 3).joint_cov, joint[:, :6, :6], rtol=1e-12)


def test_oas_shrinkage_matches_scikit_learn():
    from sklearn.covariance import oas

    rng = np.random.default_rng(0)
    for n, p in ((30, 24), (500, 24), (5, 4)):
        x = rng.normal(size=(n, p)) @ rng.normal(size=(p, p))
        np.testing.assert_allclose(oas_covariance(x), oas(x, assume_centered=True)[0], rtol=1e-10, atol=1e-12)


def test_a_bad_hessian_choice_or_mc_is_one_line_before_work(tmp_path):
    data = default_data()
    train, val = data.train, data.val
    with pytest.raises(ConfigError, match="laplace_hessian must be one of auto, full, kron"):
        create_predictor("lstm-la", tiny=True, overrides={"cache_dir": str(tmp_path), "laplace_hessian": "diag"}
                         ).fit(train, val)


def _ade_and_coverages(predictor, windows):
    forecast = predictor.predict(windows.observed(), windows.pred_len, seed=0)
    diff = windows.future - forecast.mean
    step = 100 * float((mahalanobis_sq(diff, forecast.cov) <= CHI2_2DOF_95).mean())
    path = 100 * float(path_coverage(forecast, windows.future).mean())
    return float(np.linalg.norm(diff, axis=-1).mean()), step, path


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lstm-la"])
def test_laplace_learns_and_covers_held_out_walkers(name, walkers, tmp_path):
    train, val, test = walkers
    overrides = {"cache_dir": str(tmp_path), **BUDGET}
    untrained = create_predictor(name, overrides={**overrides, "epochs": 0}).fit(train, val)
    trained = create_predictor(name, overrides=overrides).fit(train, val)
    (before, _, _), (after, coverage, path) = _ade_and_coverages(untrained, test), _ade_and_coverages(trained, test)
    assert after < 0.2 * before, f"{name}: ADE {after:.3f} after training vs {before:.3f} before"
    # measured on these 100 windows: lstm-la 88.9 % per step, 95 % whole path (lstm-het-la: 93.8 %, 76 %)
    assert 80.0 <= coverage <= 99.9, f"{name}: 95 % coverage {coverage:.1f} % on held-out walkers"
    assert 60.0 <= path <= 100.0, f"{name}: 95 % whole-path coverage {path:.1f} % on held-out walkers"


def test_fitted_laplace_state_round_trips(tmp_path):
    data = default_data()
    train, val, test = data.train, data.val, data.test
    predictor = create_predictor("cnn-lstm-la", tiny=True, overrides={"cache_dir": str(tmp_path / "c")}
                                 ).fit(train, val)
    predictor.save(tmp_path / "saved")
    meta = json.loads((tmp_path / "saved" / "predictor.json").read_text())
    assert meta["laplace"]["structure"] == "full" and (tmp_path / "saved" / "laplace.pt").exists()
    loaded = type(predictor).load(tmp_path / "saved")
    assert loaded.laplace_.prior_precision() == pytest.approx(predictor.laplace_.prior_precision(), rel=0)
    torch.testing.assert_close(loaded.laplace_.la.H, predictor.laplace_.la.H, rtol=0, atol=0)
    np.testing.assert_array_equal(loaded.predict(test.observed(), 4).joint_cov,
                                  predictor.predict(test.observed(), 4).joint_cov)


# ----------------------------------------------------------- without laplace-torch
@pytest.fixture
def no_laplace(monkeypatch):
    """laplace-torch hidden from the import system, as on an install without the ``laplace`` extra."""
    monkeypatch.setitem(sys.modules, "laplace", None)


def test_without_laplace_torch_the_la_predictors_are_listed_left_out_and_refused(no_laplace, caplog):
    hint = LAPLACE_PACKAGE["laplace"]
    listing = predictor_listing()
    assert all(listing[n].needs == hint for n in LA_NAMES)
    assert listing["lstm"].needs is None
    with pytest.raises(ConfigError, match=r"predictor 'lstm-la' needs laplace-torch: pip install torch==2\.13\.0"):
        create_predictor("lstm-la", tiny=True)
    with pytest.raises(ConfigError, match=r"'cnn-la\+scale' needs laplace-torch"):
        check_installed(["lstm", "cnn-la+scale"])
    caplog.clear()
    kept = installed_predictors(["cv", "lstm", *LA_NAMES])
    assert kept == ["cv", "lstm"]
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [f"left out {', '.join(LA_NAMES)}: they need {hint}"]


def _cli_without_laplace(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; sys.modules['laplace'] = None; import cli; sys.argv = ['cli.py', *sys.argv[1:]]; cli.main()"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_cli_without_laplace_torch_lists_them_and_refuses_one_in_a_line(tmp_path):
    listed = _cli_without_laplace("predictors")
    assert listed.returncode == 0
    line = next(ln for ln in listed.stdout.splitlines() if ln.startswith("lstm-la "))
    assert 'needs laplace-torch: pip install torch==2.13.0 -e ".[laplace]"' in line
    asked = _cli_without_laplace("compare", "--predictors", "cv,lstm-la", "--datasets", "zara1",
                                 "--out", str(tmp_path / "x.csv"))
    assert asked.returncode != 0
    lines = [ln for ln in asked.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "lstm-la" in lines[0] and "laplace-torch: pip install" in lines[0], asked.stderr
    assert not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize("arch, n_outputs, structure", [("lstm", 2, "full"), ("cnn-lstm", 5, "full"),
                                                        ("cnn", 2, "kron"), ("cnn", 5, "kron")])
def test_predictive_equals_laplace_torch_own_glm_predictive(arch, n_outputs, structure):
    from bayes.laplace import LastLayerLaplace, _features, residual_covariance
    from bayes.models import build_network

    torch.manual_seed(0)
    sizes = {"lstm": {"hidden_size": 8}, "cnn": {"filters": [8, 8, 4]},
             "cnn-lstm": {"filters": [8, 4], "hidden_size": 8}}
    net = build_network(arch, 8, 12, dropout=0.0, n_outputs=n_outputs, **sizes[arch]).eval()
    x, y = torch.randn(200, 8, 4), torch.randn(200, 12, 2)
    noise = residual_covariance(net, x, y) if n_outputs == 2 else None
    la = LastLayerLaplace(net, structure, noise).fit(x, y)
    xt = torch.randn(37, 8, 4)
    packed = la.head.pack(_features(net, xt), torch.eye(24).expand(37, 24, 24))
    _, expected = la.la(packed, pred_type="glm")  # laplace-torch's Jacobians and predictive
    ours = la.la.functional_variance(la._jacobians(packed))
    torch.testing.assert_close(ours, expected, rtol=1e-5, atol=1e-7)
    assert float(expected.abs().max()) > 0
    dense = la._kron_dense_variance(_features(net, xt))
    if structure == "kron":  # the CNN's dense head: the closed form without Jacobians
        torch.testing.assert_close(dense, expected, rtol=1e-4, atol=1e-6)
    else:
        assert dense is None
    _, joint = la.predict(xt)
    noise = la.residual_cov if n_outputs == 2 else None
    assert joint.shape == (37, 24, 24) and np.all(np.linalg.eigvalsh(joint) > 0)
    if noise is not None:
        np.testing.assert_allclose(joint - noise, expected.double().numpy(), rtol=1e-4, atol=1e-6)
