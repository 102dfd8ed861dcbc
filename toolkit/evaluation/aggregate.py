"""From job records to leaderboard rows: seeds, bootstrap intervals, means, baselines, per-step curves.

Rows are grouped by (dataset, protocol, predictor, tags) over seeds. Each
metric is the mean over seeds of the per-seed value over test windows (a
mean of per-window values, or a summary of the mean calibration curve);
``<metric>_seed_std`` is the standard deviation across seeds (empty with one
seed) and ``n_seeds`` counts them. ``<metric>_lo`` / ``<metric>_hi`` bound a
bootstrap interval that resamples pedestrians, not windows (windows of one
pedestrian overlap and are correlated), computed on the per-window values
averaged over seeds (pooled when the seeds' windows differ, as under
``random``). ``dataset="mean"`` rows average over datasets; their intervals
resample each dataset's pedestrians independently.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolkit.evaluation.bootstrap import (
    bootstrap_interval,
    mean_over_parts_interval,
    paired_difference,
)
from toolkit.evaluation.steps import step_columns, step_rows
from toolkit.metrics.table import HEADLINE_KEYS, METRICS, MetricSpec, metric_spec
from toolkit.runs.store import JobRecord

log = logging.getLogger(__name__)

__all__ = [
    "AggregateOptions", "GroupValues", "aggregate_records", "step_table", "baseline_rows",
    "per_window_arrays", "STEP_COLUMNS", "BASELINE_COLUMNS",
]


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
    """Per-window values of one leaderboard row, averaged over seeds.

    Attributes
    ----------
    agents : ndarray of str, shape (n,)
    values : dict
        Metric key to per-window values ``(n,)`` or curves ``(n, n_levels)``.
    steps : dict
        Step-curve key to ``(n, horizon)``.
    dt : float
    """

    agents: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)
    steps: dict[str, np.ndarray] = field(default_factory=dict)
    dt: float = 0.4


def _array_name(spec: MetricSpec) -> str:
    """Name of the stored array of a metric: curve metrics share one array per curve function."""
    if spec.reduce is None:
        return f"w_{spec.key}"
    return f"k_{getattr(spec.fn, '__name__', spec.key)}"


def per_window_arrays(per_window: dict[str, np.ndarray | None]) -> dict[str, np.ndarray]:
    """The arrays a job stores for its per-window metric values (each curve once)."""
    out: dict[str, np.ndarray] = {}
    for spec in METRICS:
        v = per_window.get(spec.key)
        if v is not None:
            out.setdefault(_array_name(spec), np.asarray(v, dtype=np.float64))
    return out


def _group_key(rec: JobRecord) -> tuple:
    s = rec.spec
    return (s["dataset"], s["protocol"], s["predictor"], json.dumps(s.get("tag", {}), sort_keys=True))


def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _pool(records: list[JobRecord], prefix: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Arrays of a group's records: averaged over seeds when the windows align, else pooled."""
    agents = [r.arrays.get("agent", np.zeros(0, dtype=str)) for r in records]
    keys = set.intersection(*[{k for k in r.arrays if k.startswith(prefix)} for r in records])
    aligned = all(a.shape == agents[0].shape and np.array_equal(a, agents[0]) for a in agents)
    out: dict[str, np.ndarray] = {}
    for k in sorted(keys):
        arrs = [r.arrays[k] for r in records]
        out[k] = np.mean(arrs, axis=0) if aligned else np.concatenate(arrs)
    return (agents[0] if aligned else np.concatenate(agents)), out


def _metric_values(spec: MetricSpec, arrays: dict[str, np.ndarray]) -> np.ndarray | None:
    return arrays.get(_array_name(spec))


def aggregate_records(
    records: list[JobRecord], options: AggregateOptions | None = None
) -> tuple[list[dict[str, Any]], dict[tuple, GroupValues]]:
    """Leaderboard rows (per dataset, then ``dataset="mean"``) from job records.

    Returns
    -------
    rows : list of dict
    values : dict
        ``(dataset, protocol, predictor, tags)`` to :class:`GroupValues`, for
        intervals, paired differences, per-step curves and figures.
    """
    options = options or AggregateOptions()
    groups: dict[tuple, list[JobRecord]] = {}
    for rec in records:
        groups.setdefault(_group_key(rec), []).append(rec)
    rows: list[dict[str, Any]] = []
    values: dict[tuple, GroupValues] = {}
    for gkey, recs in groups.items():
        ok = [r for r in recs if r.status == "ok" and r.row]
        spec = recs[0].spec
        with_row = next((r for r in recs if r.row), None)  # a failed job may still carry its row
        row: dict[str, Any] = dict(ok[0].row) if ok else (dict(with_row.row) if with_row else {})
        row.update(dataset=spec["dataset"], protocol=spec["protocol"], predictor=spec["predictor"],
                   **spec.get("tag", {}))
        row.pop("seed", None)
        row["seeds"] = ",".join(str(r.spec["seed"]) for r in ok)
        row["n_seeds"] = len(ok)
        errors = sorted({r.error for r in recs if r.status != "ok"})
        row["status"] = "ok" if len(ok) == len(recs) else "failed"
        row["error"] = "; ".join(errors)
        if not ok:
            from toolkit import __version__

            row.setdefault("n_windows", None)
            row.setdefault("params", json.dumps(
                {k: v for k, v in spec.get("overrides", {}).items() if k != "seed"}, sort_keys=True))
            row.setdefault("toolkit_version", __version__)
            for m in METRICS:
                row[m.key] = None
            rows.append(row)
            continue
        row["_per_seed"] = {r.spec["seed"]: {m.key: r.row.get(m.key) for m in METRICS} for r in ok}
        for m in METRICS:
            per_seed = [r.row.get(m.key) for r in ok]
            if any(_missing(v) for v in per_seed):
                row[m.key] = row[f"{m.key}_seed_std"] = None
                continue
            row[m.key] = float(np.mean(per_seed))
            row[f"{m.key}_seed_std"] = float(np.std(per_seed, ddof=1)) if len(per_seed) > 1 else None
        for k in ("fit_seconds", "predict_seconds"):
            row[k] = float(np.mean([r.row.get(k, float("nan")) for r in ok]))
        agents, per_window = _pool(ok, "w_")
        _, curves = _pool(ok, "k_")
        _, steps = _pool(ok, "s_")
        gv = GroupValues(agents, {**per_window, **curves}, {k[2:]: v for k, v in steps.items()},
                         dt=float(ok[0].row.get("dt", 0.4) or 0.4))
        values[gkey] = gv
        for m in METRICS:
            v = _metric_values(m, gv.values)
            if m.reduce is not None and v is not None and len(v) and row[m.key] is not None:
                # a summary of the curve: the summary of the seed-averaged curve, like its interval
                row[m.key] = m.aggregate(v)
            if v is None or options.n_resamples <= 0 or row[m.key] is None or len(v) == 0:
                row[f"{m.key}_lo"] = row[f"{m.key}_hi"] = None
            else:
                row[f"{m.key}_lo"], row[f"{m.key}_hi"] = bootstrap_interval(
                    v, agents, options.n_resamples, options.level, options.seed, m.reduce)
        rows.append(row)
    tag_keys = sorted({k for r in records for k in r.spec.get("tag", {})})
    rows.extend(_mean_rows(rows, values, options, tag_keys))
    for r in rows:
        r.pop("_per_seed", None)
    return rows, values


def _tag_json(row: dict[str, Any], tag_keys: list[str]) -> str:
    return json.dumps({k: row[k] for k in tag_keys if k in row}, sort_keys=True)


def _loads(text: Any) -> Any:
    try:
        return json.loads(text) if isinstance(text, str) and text else (text or {})
    except json.JSONDecodeError:
        return text


def _mean_row_seed_std(members: list[dict[str, Any]], key: str) -> float | None:
    """Standard deviation across seeds of the mean over datasets (seeds common to all datasets)."""
    per_seed = [m.get("_per_seed", {}) for m in members]
    seeds = set.intersection(*[set(p) for p in per_seed]) if per_seed else set()
    if len(seeds) < 2:
        return None
    means = []
    for seed in sorted(seeds):
        vals = [p[seed].get(key) for p in per_seed]
        if any(_missing(v) for v in vals):
            return None
        means.append(float(np.mean(vals)))
    return float(np.std(means, ddof=1))


def _mean_rows(rows, values, options, tag_keys) -> list[dict[str, Any]]:
    datasets = list(dict.fromkeys(r["dataset"] for r in rows))
    by: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault((r["protocol"], r["predictor"], _tag_json(r, tag_keys)), []).append(r)
    out = []
    for (protocol, predictor, tag), members in by.items():
        if len(members) != len(datasets) or any(m["status"] != "ok" for m in members):
            continue
        row: dict[str, Any] = dict(members[0])
        row.update(dataset="mean", n_windows=int(sum(m["n_windows"] for m in members)))
        gvs = [values.get((m["dataset"], protocol, predictor, tag)) for m in members]
        for m in METRICS:
            k = m.key
            vals = [r.get(k) for r in members]
            row[k] = None if any(_missing(v) for v in vals) else float(np.mean(vals))
            row[f"{k}_seed_std"] = _mean_row_seed_std(members, k)
            parts = [(_metric_values(m, g.values), g.agents) if g is not None else (None, None) for g in gvs]
            if row[k] is None or options.n_resamples <= 0 or any(p[0] is None or len(p[0]) == 0 for p in parts):
                row[f"{k}_lo"] = row[f"{k}_hi"] = None
            else:
                row[f"{k}_lo"], row[f"{k}_hi"] = mean_over_parts_interval(
                    parts, options.n_resamples, options.level, options.seed, m.reduce)
        for k in ("fit_seconds", "predict_seconds"):
            row[k] = float(sum(r[k] for r in members))
        row["leaky"] = any(bool(r.get("leaky")) for r in members)
        row["fit_info"] = json.dumps({r["dataset"]: _loads(r.get("fit_info")) for r in members}, sort_keys=True)
        row["created_at"] = max(str(r.get("created_at", "")) for r in members)
        out.append(row)
    return out


def step_table(values: dict[tuple, GroupValues], options: AggregateOptions | None = None) -> list[dict[str, Any]]:
    """Per-step curves of every row: ADE, 95 % coverage, CS_x, CS_y and NLL per horizon step, with intervals.

    Returns
    -------
    list of dict
        Columns :data:`STEP_COLUMNS` (plus any tag columns after ``predictor``).
    """
    options = options or AggregateOptions()
    out = []
    for (dataset, protocol, predictor, tag), gv in values.items():
        if not gv.steps:
            continue
        for r in step_rows(gv.steps, gv.agents, dt=gv.dt, n_resamples=options.n_resamples, level=options.level,
                           seed=options.seed):
            out.append({"dataset": dataset, "protocol": protocol, "predictor": predictor, **json.loads(tag), **r})
    return out


STEP_COLUMNS = ["dataset", "protocol", "predictor"] + step_columns()

BASELINE_COLUMNS = ["dataset", "protocol", "predictor", "baseline", "metric", "value", "baseline_value",
                    "difference", "lo", "hi", "excludes_zero", "better"]


def baseline_rows(
    rows: list[dict[str, Any]], values: dict[tuple, GroupValues], baseline: str,
    metrics: list[str] | None = None, options: AggregateOptions | None = None,
) -> list[dict[str, Any]]:
    """Paired differences ``predictor - baseline`` per dataset and headline metric, with bootstrap intervals.

    The same test windows of both predictors are paired and whole
    pedestrians resampled. ``excludes_zero`` marks differences whose interval
    does not contain zero; ``better`` says whether the difference favours the
    predictor (lower errors and scores, higher CS, coverage nearer nominal,
    calibration error nearer zero).
    """
    options = options or AggregateOptions()
    metrics = metrics or ["ade", "fde", "cs_x", "cs_y"] + [k for k in HEADLINE_KEYS if k not in ("ade", "fde")]
    out = []
    for (dataset, protocol, predictor, tag), gv in values.items():
        if predictor == baseline or (dataset, protocol, baseline, tag) not in values:
            continue
        bv = values[(dataset, protocol, baseline, tag)]
        if not np.array_equal(bv.agents, gv.agents):
            log.warning("no paired differences of %s to %s on %s: their test windows differ", predictor,
                        baseline, dataset)
            continue
        for k in metrics:
            spec = metric_spec(k)
            a, b = _metric_values(spec, gv.values), _metric_values(spec, bv.values)
            if a is None or b is None:
                continue
            value, base_value = spec.aggregate(a), spec.aggregate(b)
            if options.n_resamples > 0:
                pd = paired_difference(a, b, gv.agents, options.n_resamples, options.level, options.seed, spec.reduce)
                diff, lo, hi, excludes = pd.diff, pd.lo, pd.hi, bool(pd.excludes_zero)
            else:  # no resamples: the difference without an interval
                diff, lo, hi, excludes = value - base_value, None, None, None
            if spec.higher_is_better is None or spec.reduce is not None:
                target = spec.target if spec.target is not None else 0.0
                better = abs(value - target) < abs(base_value - target)
            else:
                better = diff > 0 if spec.higher_is_better else diff < 0
            out.append({
                "dataset": dataset, "protocol": protocol, "predictor": predictor, "baseline": baseline,
                **json.loads(tag), "metric": k, "value": value, "baseline_value": base_value, "difference": diff,
                "lo": lo, "hi": hi, "excludes_zero": excludes, "better": bool(better),
            })
    return out
