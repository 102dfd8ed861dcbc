"""The networks' device: cpu by default, auto and cpu give the default's forecasts, cuda where a GPU exists.

The device is a runtime parameter: not among a row's hyper-parameters, not in
the model-cache key nor in job keys, and the cache holds CPU weights.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bayes import cache
from toolkit.errors import ConfigError
from toolkit.predictors.devices import resolve_device
from toolkit.predictors.registry import create_predictor
from toolkit.runs.jobs import JobSpec, job_key

HAS_GPU = torch.cuda.is_available()
#: One name per family: MC dropout, heteroscedastic MC dropout (a mixture over passes), an ensemble.
NAMES = ["cnn-lstm-mc", "lstm-het-mc", "cnn-ens"]


def _forecast(name, data, cache_dir, **overrides):
    cache.clear_memory_cache()
    p = create_predictor(name, tiny=True, overrides={"cache_dir": str(cache_dir), "retrain": True, **overrides})
    p.fit(data.train, data.val)
    return p, p.predict(data.test.observed(), 12, seed=3)


def _assert_same(a, b):
    for field in ("mean", "cov", "samples"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x is None) == (y is None), field
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=field)


@pytest.mark.parametrize("name", NAMES)
def test_cpu_and_auto_without_a_gpu_give_the_default_forecast_and_cache_key(name, data, tmp_path):
    default, expected = _forecast(name, data, tmp_path / "default")
    devices = ["cpu"] + ([] if HAS_GPU else ["auto"])
    for device in devices:
        p, got = _forecast(name, data, tmp_path / device, device=device)
        _assert_same(got, expected)
        assert p.describe_fit()["cache_key"] == default.describe_fit()["cache_key"], device
        assert p.describe_fit()["device"] == "cpu"
        params, default_params = p.get_params(), default.get_params()
        assert params.pop("cache_dir") != default_params.pop("cache_dir")
        assert "device" not in params and params == default_params


def test_the_device_is_not_part_of_job_keys():
    plain = JobSpec("eth", "within", "lstm-mc", overrides={"seed": 0})
    for device in ("cpu", "auto", "cuda"):
        assert job_key(JobSpec("eth", "within", "lstm-mc", overrides={"seed": 0, "device": device})) == job_key(plain)


def test_device_names_are_checked_and_cuda_needs_a_gpu():
    assert resolve_device("cpu") == "cpu" and resolve_device("CPU") == "cpu"
    assert resolve_device("auto") == ("cuda" if HAS_GPU else "cpu")
    with pytest.raises(ConfigError, match="unknown --device 'tpu'"):
        resolve_device("tpu", "--device")
    if not HAS_GPU:
        with pytest.raises(ConfigError, match="sees no GPU"):
            resolve_device("cuda")


def test_a_predictor_asked_for_cuda_without_a_gpu_fails_before_training(data, tmp_path):
    if HAS_GPU:
        pytest.skip("this machine has a GPU")  # the CUDA path is tested below
    p = create_predictor("lstm", tiny=True, overrides={"cache_dir": str(tmp_path), "device": "cuda"})
    with pytest.raises(ConfigError, match="lstm: device 'cuda'.*sees no GPU"):
        p.fit(data.train, data.val)
    assert not any(tmp_path.iterdir())  # nothing was trained or cached


@pytest.mark.skipif(not HAS_GPU, reason="needs a CUDA GPU (torch.cuda.is_available() is False)")
def test_cuda_trains_and_predicts_and_its_cache_entry_loads_on_the_cpu(data, tmp_path):
    for name in NAMES:
        _check_cuda_then_cpu(name, data, tmp_path / name)


def _check_cuda_then_cpu(name, data, tmp_path):
    on_gpu, gpu_forecast = _forecast(name, data, tmp_path, device="cuda")
    assert on_gpu.describe_fit()["device"] == "cuda"
    assert all(p.device.type == "cuda" for p in on_gpu.net_.parameters())
    again = on_gpu.predict(data.test.observed(), 12, seed=3)
    _assert_same(again, gpu_forecast)  # the seed reproduces the GPU's forecast
    entry = cache.load_entry(cache.resolve_cache_dir(str(tmp_path)), on_gpu.describe_fit()["cache_key"])
    assert entry is not None and all(t.device.type == "cpu" for t in entry.state_dict.values())
    # a CPU predictor reads the GPU's cache entry (same key) and forecasts close to the GPU
    cache.clear_memory_cache()
    on_cpu = create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path)}).fit(data.train, data.val)
    assert on_cpu.describe_fit()["cache"] == "disk" and on_cpu.describe_fit()["device"] == "cpu"
    cpu_forecast = on_cpu.predict(data.test.observed(), 12, seed=3)
    np.testing.assert_allclose(cpu_forecast.mean, gpu_forecast.mean, atol=0.5)


def test_compiling_is_a_runtime_parameter_with_a_model_and_job_key_of_its_own():
    plain, compiled = create_predictor("lstm"), create_predictor("lstm", overrides={"compile": True})
    assert "compile" not in compiled.get_params() and compiled.get_params() == plain.get_params()
    assert compiled._training_params() == {**plain._training_params(), "compile": True}
    spec = JobSpec("eth", "within", "lstm", overrides={"seed": 0})
    assert job_key(JobSpec("eth", "within", "lstm", overrides={"seed": 0, "compile": True})) != job_key(spec)
