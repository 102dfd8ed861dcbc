"""The layout of a job record's arrays, with named readers and writers.

A job record (:class:`toolkit.runs.store.JobRecord`) holds a JSON part and
named arrays; this module is the one place that knows how the arrays are
named.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["showcase_arrays", "SHOWCASE_FIRST", "SHOWCASE_TOP", "SHOWCASE_SAMPLES"]


#: Windows whose forecasts are kept for figures: the first ones, the most uncertain, the most wrong.
SHOWCASE_FIRST = 10
SHOWCASE_TOP = 3
SHOWCASE_SAMPLES = 30


def showcase_arrays(forecast: Any, test: Any) -> dict[str, np.ndarray]:
    """Forecasts of a few test windows, kept in the record so figures need no retraining.

    Returns ``p_index`` (m,), ``p_kind`` (m,) ("first", "uncertain", "wrong"),
    ``p_obs`` (m, obs_len, 2), ``p_truth`` (m, horizon, 2), ``p_mean``
    (m, horizon, 2), and where the forecast has them ``p_cov`` (m, horizon, 2, 2)
    and ``p_samples`` (m, S, horizon, 2) with S <= 30; plus ``c_mean_cov``
    (horizon, 2, 2), the covariance per step averaged over all test windows.
    """
    n = forecast.n
    fde = np.linalg.norm(forecast.mean[:, -1] - test.future[:, -1], axis=-1)
    picks: list[tuple[int, str]] = [(i, "first") for i in range(min(n, SHOWCASE_FIRST))]
    if forecast.cov is not None:
        spread = np.sqrt(np.clip(np.linalg.det(forecast.cov[:, -1]), 0.0, None))
        picks += [(int(i), "uncertain") for i in np.argsort(-spread, kind="stable")[:SHOWCASE_TOP]]
    picks += [(int(i), "wrong") for i in np.argsort(-fde, kind="stable")[:SHOWCASE_TOP]]
    idx = np.array([i for i, _ in picks], dtype=np.int64)
    out = {
        "p_index": idx,
        "p_kind": np.array([k for _, k in picks]),
        "p_obs": test.obs[idx],
        "p_truth": test.future[idx],
        "p_mean": forecast.mean[idx],
    }
    if forecast.cov is not None:
        out["p_cov"] = forecast.cov[idx]
        out["c_mean_cov"] = forecast.cov.mean(axis=0)
    if forecast.samples is not None:
        out["p_samples"] = forecast.samples[idx, :SHOWCASE_SAMPLES]
    return out
