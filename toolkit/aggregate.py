"""From job records to leaderboard rows: seeds, bootstrap intervals, means, baselines, per-step curves.

Rows are grouped by (dataset, protocol, predictor, tag) over seeds. Each
metric is the mean over seeds of the per-seed mean over test windows;
``<metric>_seed_std`` is the standard deviation across seeds (empty with one
seed) and ``n_seeds`` counts them. ``<metric>_lo`` / ``<metric>_hi`` bound a
bootstrap interval that resamples pedestrians, not windows (windows of one
pedestrian overlap and are correlated), computed on the per-window values
averaged over seeds.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolkit.metrics.table import METRICS
from toolkit.store import JobRecord

__all__ = ["AggregateOptions", "aggregate_records", "step_rows", "baseline_rows", "GroupValues"]


@dataclass
class AggregateOptions:
    """How rows are summarised.

    Parameters
    ----------
    n_resamples : int
        Bootstrap resamples (0: no intervals).
    level : float
        Interval level.
    seed : int
        Bootstrap seed.
    """

    n_resamples: int = 1000
    level: float = 0.95
    seed: int = 0


@dataclass
class GroupValues:
    """Per-window values of one leaderboard row, averaged over seeds."""

    agents: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)
    steps: dict[str, np.ndarray] = field(default_factory=dict)


def _resampled_means(values: np.ndarray, groups: np.ndarray, n_resamples: int, rng: np.random.Generator) -> np.ndarray:
    """Means over windows of ``n_resamples`` resamples of whole groups (pedestrians), shape ``(B,)``."""
    _, codes = np.unique(groups, return_inverse=True)
    sums = np.bincount(codes, weights=values)
    counts = np.bincount(codes).astype(np.float64)
    idx = rng.integers(0, sums.size, size=(n_resamples, sums.size))
    return sums[idx].sum(axis=1) / counts[idx].sum(axis=1)


def _interval(parts: list[np.ndarray], groups: list[np.ndarray], options: "AggregateOptions") -> tuple[float, float]:
    """Percentile interval of the mean over strata (datasets) of group-bootstrap means."""
    rng = np.random.default_rng(options.seed)
    means = np.mean([_resampled_means(p, g, options.n_resamples, rng) for p, g in zip(parts, groups)], axis=0)
    alpha = (1.0 - options.level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def _stratified_interval(parts, groups, options) -> tuple[float, float]:
    return _interval(list(parts), list(groups), options)


def interval_columns(values: dict[str, np.ndarray], agents: np.ndarray, keys: list[str],
                     options: "AggregateOptions") -> dict[str, Any]:
    """``<metric>_lo`` and ``<metric>_hi`` of each metric (empty where it does not apply)."""
    out: dict[str, Any] = {}
    for k in keys:
        v = values.get(k)
        if v is None or options.n_resamples <= 0 or v.size == 0 or v.ndim != 1:
            out[f"{k}_lo"] = out[f"{k}_hi"] = None
        else:
            out[f"{k}_lo"], out[f"{k}_hi"] = _interval([v], [agents], options)
    return out


def _group_key(rec: JobRecord) -> tuple:
    s = rec.spec
    return (s["dataset"], s["protocol"], s["predictor"], json.dumps(s.get("tag", {}), sort_keys=True))


def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _pool(records: list[JobRecord], prefix: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-window arrays of a group's records: averaged over seeds when the windows align, else pooled."""
    agents = [r.arrays.get("agent", np.zeros(0, dtype=str)) for r in records]
    keys = set.intersection(*[{k[len(prefix):] for k in r.arrays if k.startswith(prefix)} for r in records])
    aligned = all(a.shape == agents[0].shape and np.array_equal(a, agents[0]) for a in agents)
    out: dict[str, np.ndarray] = {}
    for k in sorted(keys):
        arrs = [r.arrays[prefix + k] for r in records]
        out[k] = np.mean(arrs, axis=0) if aligned else np.concatenate(arrs)
    return (agents[0] if aligned else np.concatenate(agents)), out


def aggregate_records(
    records: list[JobRecord], options: AggregateOptions | None = None
) -> tuple[list[dict[str, Any]], dict[tuple, GroupValues]]:
    """Leaderboard rows (per dataset, then ``dataset="mean"``) from job records.

    Returns
    -------
    rows : list of dict
    values : dict
        ``(dataset, protocol, predictor, tag)`` to :class:`GroupValues`, for
        intervals, paired differences and per-step curves.
    """
    options = options or AggregateOptions()
    groups: dict[tuple, list[JobRecord]] = {}
    for rec in records:
        groups.setdefault(_group_key(rec), []).append(rec)
    rows: list[dict[str, Any]] = []
    values: dict[tuple, GroupValues] = {}
    metric_keys = [m.key for m in METRICS]
    for gkey, recs in groups.items():
        ok = [r for r in recs if r.status == "ok" and r.row]
        base = dict(ok[0].row) if ok else {}
        spec = recs[0].spec
        row: dict[str, Any] = {
            **base,
            "dataset": spec["dataset"],
            "protocol": spec["protocol"],
            "predictor": spec["predictor"],
            **spec.get("tag", {}),
        }
        row.pop("seed", None)
        row["seeds"] = ",".join(str(r.spec["seed"]) for r in ok)
        row["n_seeds"] = len(ok)
        errors = sorted({r.error for r in recs if r.status != "ok"})
        row["status"] = "ok" if len(ok) == len(recs) else "failed"
        row["error"] = "; ".join(errors)
        if not ok:
            row.setdefault("n_windows", 0)
            for k in metric_keys:
                row[k] = None
            rows.append(row)
            continue
        for k in metric_keys:
            per_seed = [r.row.get(k) for r in ok]
            if any(_missing(v) for v in per_seed):
                row[k] = None
                row[f"{k}_seed_std"] = None
                continue
            row[k] = float(np.mean(per_seed))
            row[f"{k}_seed_std"] = float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else None
        for k in ("fit_seconds", "predict_seconds"):
            row[k] = float(np.mean([r.row.get(k, float("nan")) for r in ok]))
        agents, per_window = _pool(ok, "w_")
        _, per_step = _pool(ok, "s_")
        gv = GroupValues(agents, per_window, per_step)
        values[gkey] = gv
        row.update(interval_columns(gv.values, gv.agents, metric_keys, options))
        rows.append(row)
    rows.extend(_mean_rows(rows, values, options))
    return rows, values


def _mean_rows(rows, values, options) -> list[dict[str, Any]]:
    datasets = list(dict.fromkeys(r["dataset"] for r in rows))
    by: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        tag = {k: r[k] for k in r if k.startswith("tag_")}
        by.setdefault((r["protocol"], r["predictor"], json.dumps(tag, sort_keys=True)), []).append(r)
    out = []
    for (protocol, predictor, _), members in by.items():
        if len(members) != len(datasets) or any(m["status"] != "ok" for m in members):
            continue
        first = members[0]
        row: dict[str, Any] = {k: v for k, v in first.items()}
        row.update(dataset="mean", n_windows=int(sum(m["n_windows"] for m in members)))
        gkeys = [(m["dataset"], protocol, predictor, _tag_json(m)) for m in members]
        for spec in METRICS:
            k = spec.key
            vals = [m.get(k) for m in members]
            row[k] = None if any(_missing(v) for v in vals) else float(np.mean(vals))
            stds = [m.get(f"{k}_seed_std") for m in members]
            row[f"{k}_seed_std"] = None if any(_missing(v) for v in stds) else float(np.mean(stds))
            parts = [values[g].values.get(k) if g in values else None for g in gkeys]
            parts_agents = [values[g].agents if g in values else None for g in gkeys]
            if row[k] is None or options.n_resamples <= 0 or any(p is None or p.ndim != 1 for p in parts):
                row[f"{k}_lo"] = row[f"{k}_hi"] = None
            else:
                row[f"{k}_lo"], row[f"{k}_hi"] = _stratified_interval(parts, parts_agents, options)
        for k in ("fit_seconds", "predict_seconds"):
            row[k] = float(sum(m[k] for m in members))
        row["leaky"] = any(bool(m.get("leaky")) for m in members)
        row["fit_info"] = json.dumps({m["dataset"]: _loads(m.get("fit_info")) for m in members}, sort_keys=True)
        row["created_at"] = max(str(m.get("created_at", "")) for m in members)
        out.append(row)
    return out


def _loads(text: Any) -> Any:
    try:
        return json.loads(text) if isinstance(text, str) and text else (text or {})
    except json.JSONDecodeError:
        return text


def _tag_json(row: dict[str, Any]) -> str:
    return json.dumps({k: row[k] for k in row if k.startswith("tag_")}, sort_keys=True)


def step_rows(values: dict[tuple, GroupValues], dt: float = 0.4) -> list[dict[str, Any]]:
    """Per-step curves: ADE, 95 % coverage and CS per horizon step, per row of the leaderboard.

    Returns
    -------
    list of dict
        Columns ``dataset, protocol, predictor, step, t_seconds, ade,
        coverage_95, cs_x, cs_y`` (percentages for the last three; empty for
        deterministic predictors).
    """
    out = []
    for (dataset, protocol, predictor, _tag), gv in values.items():
        disp = gv.steps.get("displacement")
        if disp is None:
            continue
        for h in range(disp.shape[1]):
            r: dict[str, Any] = {
                "dataset": dataset, "protocol": protocol, "predictor": predictor,
                "step": h + 1, "t_seconds": round((h + 1) * dt, 6), "ade": float(disp[:, h].mean()),
            }
            for k in ("coverage_95", "cs_x", "cs_y"):
                a = gv.steps.get(k)
                r[k] = None if a is None else float(100.0 * a[:, h].mean())
            out.append(r)
    return out


def baseline_rows(
    rows: list[dict[str, Any]], values: dict[tuple, GroupValues], baseline: str,
    metrics: list[str] | None = None, options: AggregateOptions | None = None,
) -> list[dict[str, Any]]:
    """Paired differences ``predictor - baseline`` per dataset and headline metric, with bootstrap intervals.

    The same test windows of both predictors are paired; pedestrians are
    resampled. ``excludes_zero`` marks differences whose interval does not
    contain zero; ``better`` says whether the difference favours the predictor.
    """
    from toolkit.metrics.table import metric_spec

    options = options or AggregateOptions()
    metrics = metrics or ["ade", "fde", "cs_x", "cs_y", "coverage_95"]
    out = []
    for (dataset, protocol, predictor, tag), gv in values.items():
        if predictor == baseline:
            continue
        bkey = (dataset, protocol, baseline, tag)
        if bkey not in values:
            continue
        bv = values[bkey]
        if not np.array_equal(bv.agents, gv.agents):
            continue
        for k in metrics:
            a, b = gv.values.get(k), bv.values.get(k)
            if a is None or b is None:
                continue
            diff = float(np.mean(a - b))
            lo, hi = _interval([a - b], [gv.agents], options)
            spec = metric_spec(k)
            excludes = bool(lo > 0 or hi < 0)
            if spec.higher_is_better is None:
                target = spec.target if spec.target is not None else 0.0
                better = abs(float(np.mean(a)) - target) < abs(float(np.mean(b)) - target)
            else:
                better = diff > 0 if spec.higher_is_better else diff < 0
            out.append({
                "dataset": dataset, "protocol": protocol, "predictor": predictor, "baseline": baseline,
                "metric": k, "value": float(np.mean(a)), "baseline_value": float(np.mean(b)),
                "difference": diff, "lo": lo, "hi": hi, "excludes_zero": excludes, "better": bool(better),
            })
    return out
