"""Windows out, predictions in: export, prediction files scored beside predictors, and their one-line errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from toolkit.data.exchange import window_ids
from toolkit.errors import ConfigError
from toolkit.experiments.compare import CompareConfig, run_compare
from toolkit.experiments.prediction_jobs import (
    config_splits,
    export_config_windows,
    prediction_jobs,
)
from toolkit.predictors.prediction_files import read_predictions
from toolkit.runs.runner import RunOptions

#: Columns that differ between two rows of equal forecasts: who, how configured, how long, when.
NOT_METRICS = {"predictor", "params", "fit_info", "fit_seconds", "predict_seconds", "created_at"}


@pytest.fixture(scope="module")
def config(data_dir) -> CompareConfig:
    return CompareConfig(datasets=["eth"], protocol="within", data_dir=data_dir)


@pytest.fixture(scope="module")
def exported(config, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "windows.npz"
    export_config_windows(config, out)
    return out


def constant_velocity(obs: np.ndarray, dt: float, horizon: int) -> np.ndarray:
    """Outside the toolkit: extrapolate the last observed velocity, (n, obs_len, 2) -> (n, horizon, 2)."""
    velocity = (obs[:, -1] - obs[:, -2]) / dt
    return obs[:, -1][:, None] + velocity[:, None] * (dt * np.arange(1, horizon + 1))[None, :, None]


def write_predictions(path: Path, exported: Path, **changes) -> Path:
    with np.load(exported) as w:
        arrays = {"window_id": w["window_id"], "mean": constant_velocity(w["obs"], float(w["dt"]), 12),
                  "fingerprint": w["fingerprint"]}
    arrays.update(changes)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def test_export_has_no_test_futures_and_a_fingerprint(config, exported):
    split = config_splits(config)[0]
    with np.load(exported) as w:
        assert "future" not in w.files and not any(k.startswith("train_") for k in w.files)
        assert w["obs"].shape == (len(split.test), 8, 2)
        assert list(w["window_id"]) == list(window_ids(split.test))
        assert len(set(w["window_id"])) == len(split.test)
        np.testing.assert_array_equal(w["obs"], split.test.obs)
        fingerprint = str(w["fingerprint"])
    sidecar = json.loads(exported.with_suffix(".json").read_text())
    assert sidecar["fingerprint"] == fingerprint
    assert sidecar["datasets"] == ["eth"] and sidecar["protocol"] == "within" and sidecar["counts"] == {"test": 99}


def test_export_with_train_and_ndjson(config, tmp_path):
    split = config_splits(config)[0]
    export_config_windows(config, tmp_path / "w.npz", with_train=True)
    with np.load(tmp_path / "w.npz") as w:
        assert w["train_future"].shape == (len(split.train), 12, 2) and "future" not in w.files
        assert w["val_obs"].shape == (len(split.val), 8, 2)
    export_config_windows(config, tmp_path / "w.ndjson", fmt="ndjson")
    lines = [json.loads(x) for x in (tmp_path / "w.ndjson").read_text().splitlines()]
    scenes = [x["scene"] for x in lines if "scene" in x]
    tracks = [x["track"] for x in lines if "track" in x]
    assert len(scenes) == len(split.test) and len(tracks) == 8 * len(split.test)
    assert scenes[0]["window_id"] == window_ids(split.test)[0]


def _same(a: str, b: str) -> bool:
    try:
        return bool(np.isclose(float(a), float(b), rtol=1e-12, atol=0))
    except ValueError:
        return a == b


def test_round_trip_equals_builtin_cv(config, exported, tmp_path):
    preds = write_predictions(tmp_path / "cv.npz", exported)
    cfg = CompareConfig(datasets=["eth"], protocol="within", data_dir=config.data_dir, predictors=["cv"],
                        predictions={"numpy-cv": str(preds)})
    out = run_compare(cfg, out=tmp_path / "lb.csv", run=RunOptions(backend="inline", progress=False))
    assert out.summary.failed == 0
    rows = {(r["dataset"], r["predictor"]): r for r in csv.DictReader((tmp_path / "lb.csv").open())}
    for dataset in ("eth", "mean"):
        ours, theirs = rows[(dataset, "cv")], rows[(dataset, "numpy-cv")]
        # Equal up to rounding: the toolkit's cv steps by position differences, the numpy one by velocity * dt.
        differing = {k: (ours[k], theirs[k]) for k in ours if k not in NOT_METRICS and not _same(ours[k], theirs[k])}
        assert not differing, differing
    assert float(rows[("eth", "cv")]["ade"]) > 0


def test_shuffled_windows_are_reordered(config, exported, tmp_path):
    with np.load(exported) as w:
        ids, mean = w["window_id"], constant_velocity(w["obs"], float(w["dt"]), 12)
    order = np.random.default_rng(0).permutation(ids.size)
    preds = write_predictions(tmp_path / "shuffled.npz", exported, window_id=ids[order], mean=mean[order])
    forecast = read_predictions(preds).forecast_for(ids)
    np.testing.assert_array_equal(forecast.mean, mean)


def _error(config, path: Path) -> str:
    cfg = CompareConfig(datasets=config.datasets, protocol=config.protocol, data_dir=config.data_dir,
                        predictions={"mine": str(path)})
    with pytest.raises(ConfigError) as info:
        prediction_jobs(cfg)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_bad_prediction_files_give_one_line_errors(config, exported, tmp_path):
    with np.load(exported) as w:
        ids, fp = w["window_id"], w["fingerprint"]
        mean = constant_velocity(w["obs"], float(w["dt"]), 12)
    n = ids.size
    cov = np.broadcast_to(0.1 * np.eye(2), (n, 12, 2, 2)).copy()

    message = _error(config, write_predictions(tmp_path / "a.npz", exported, window_id=ids[1:], mean=mean[1:]))
    assert "1 test window(s) missing" in message and ids[0] in message

    extra_ids = np.append(ids, "biwi_eth:biwi_eth:9999:1")
    message = _error(config, write_predictions(tmp_path / "b.npz", exported, window_id=extra_ids,
                                               mean=np.concatenate([mean, mean[:1]])))
    assert "not in the split" in message and "biwi_eth:biwi_eth:9999:1" in message

    message = _error(config, write_predictions(tmp_path / "c.npz", exported, mean=mean[:, :10]))
    assert "'mean' has shape" in message and "(99, 12, 2)" in message

    message = _error(config, write_predictions(tmp_path / "d.npz", exported, cov=cov[:, :, :1]))
    assert "'cov' has shape" in message

    bad = mean.copy()
    bad[5, 3, 1] = np.nan
    message = _error(config, write_predictions(tmp_path / "e.npz", exported, mean=bad))
    assert "non-finite" in message and ids[5] in message

    not_psd = cov.copy()
    not_psd[7, 2] = [[1.0, 2.0], [2.0, 1.0]]
    message = _error(config, write_predictions(tmp_path / "f.npz", exported, cov=not_psd))
    assert "not positive semi-definite" in message and ids[7] in message and "step 2" in message

    message = _error(config, write_predictions(tmp_path / "g.npz", exported, fingerprint=np.asarray("0" * 16)))
    assert "fingerprint" in message and str(fp) in message

    message = _error(config, write_predictions(tmp_path / "h.npz", exported, fingerprint=None))
    assert "no 'fingerprint'" in message

    other = CompareConfig(datasets=["eth"], protocol="within", pred_len=8, data_dir=config.data_dir,
                          predictions={"mine": str(write_predictions(tmp_path / "i.npz", exported))})
    with pytest.raises(ConfigError, match="'mean' has shape"):
        prediction_jobs(other)


def test_a_registered_name_is_refused(config, exported, tmp_path):
    cfg = CompareConfig(datasets=["eth"], data_dir=config.data_dir,
                        predictions={"cv": str(write_predictions(tmp_path / "a.npz", exported))})
    with pytest.raises(ConfigError, match="registered predictor"):
        prediction_jobs(cfg)


def test_ndjson_predictions_and_job_key_follows_contents(config, exported, tmp_path):
    with np.load(exported) as w:
        ids, fp = w["window_id"], str(w["fingerprint"])
        mean = constant_velocity(w["obs"], float(w["dt"]), 12)
    path = tmp_path / "p.ndjson"
    lines = [json.dumps({"fingerprint": fp})]
    lines += [json.dumps({"window_id": str(i), "mean": m.tolist(), "cov": [np.eye(2).tolist()] * 12})
              for i, m in zip(ids, mean)]
    path.write_text("\n".join(lines) + "\n")
    table = read_predictions(path)
    assert table.cov.shape == (ids.size, 12, 2, 2)
    cfg = CompareConfig(datasets=["eth"], data_dir=config.data_dir, predictions={"mine": str(path)})
    before = prediction_jobs(cfg)[0].prediction_file.sha256
    path.write_text("\n".join(lines[:1] + lines[1:][::-1]) + "\n")
    assert prediction_jobs(cfg)[0].prediction_file.sha256 != before


def test_trajnet_style_predictions(config, exported, tmp_path):
    export_config_windows(config, tmp_path / "w.ndjson", fmt="ndjson")
    with np.load(exported) as w:
        fp, ids = str(w["fingerprint"]), w["window_id"]
        mean = constant_velocity(w["obs"], float(w["dt"]), 12)
    scenes = [json.loads(x) for x in (tmp_path / "w.ndjson").read_text().splitlines() if '"scene"' in x[:10]]
    by_id = {s["scene"]["window_id"]: s["scene"]["id"] for s in scenes}
    lines = [json.dumps({"fingerprint": fp})] + [json.dumps(s) for s in scenes]
    for k, shift in enumerate((-0.1, 0.0, 0.1)):
        for i, window in enumerate(ids):
            for h in range(12):
                x, y = mean[i, h] + shift
                lines.append(json.dumps({"track": {"f": 8 + h, "p": "-", "x": float(x), "y": float(y),
                                                   "scene_id": by_id[window], "prediction_number": k}}))
    path = tmp_path / "trajnet.ndjson"
    path.write_text("\n".join(lines) + "\n")
    table = read_predictions(path, horizon=12)
    assert table.samples.shape == (ids.size, 3, 12, 2)
    np.testing.assert_allclose(table.forecast_for(ids).mean, mean, atol=1e-12)
    cfg = CompareConfig(datasets=["eth"], data_dir=config.data_dir, predictions={"mine": str(path)})
    assert len(prediction_jobs(cfg)) == 1


def test_joint_covariance(config, exported, tmp_path):
    with np.load(exported) as w:
        ids = w["window_id"]
    n, h = ids.size, 12
    lags = np.abs(np.subtract.outer(np.arange(h), np.arange(h)))
    joint = np.kron(0.2 * 0.8 ** lags, np.eye(2))  # (2h, 2h), step-major, correlated across steps
    joint = np.broadcast_to(joint, (n, 2 * h, 2 * h)).copy()
    table = read_predictions(write_predictions(tmp_path / "j.npz", exported, joint_cov=joint))
    forecast = table.forecast_for(ids)
    assert forecast.joint_cov.shape == (n, 2 * h, 2 * h) and forecast.cov.shape == (n, h, 2, 2)
    forecast.check()

    bad = joint.copy()
    bad[4] = -bad[4]
    message = _error(config, write_predictions(tmp_path / "k.npz", exported, joint_cov=bad))
    assert "'joint_cov' is not positive semi-definite" in message and ids[4] in message
    cov = np.broadcast_to(0.3 * np.eye(2), (n, h, 2, 2)).copy()
    message = _error(config, write_predictions(tmp_path / "l.npz", exported, joint_cov=joint, cov=cov))
    assert "disagrees with the diagonal blocks" in message and ids[0] in message


def test_a_prediction_file_job_scores_its_file_and_names_it_when_it_fails(config, exported, tmp_path):
    """The job says which file it scores (not an override); a file changed since planning fails the job alone."""
    from dataclasses import asdict

    from toolkit.scoring.job import execute_job

    preds = write_predictions(tmp_path / "cv.npz", exported)
    cfg = CompareConfig(datasets=["eth"], data_dir=config.data_dir, predictions={"mine": str(preds)})
    (job,) = prediction_jobs(cfg)
    assert job.overrides == {} and job.prediction_file.path == str(preds.resolve())
    done = execute_job(job)
    assert done.status == "ok" and done.fact("params") == asdict(job.prediction_file)
    write_predictions(preds, exported, mean=constant_velocity(np.load(exported)["obs"], 0.4, 12) + 1.0)
    failed = execute_job(job)
    assert failed.status != "ok" and "changed since the run was set up" in failed.error
    assert failed.fact("params") == asdict(job.prediction_file)
