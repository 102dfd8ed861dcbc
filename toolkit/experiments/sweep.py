"""Sweeps: one parameter over a list of values, for any predictors and datasets.

``dropout``
    Each network is trained with p and sampled with the same p (MC-dropout
    theory ties the two), so each value trains a model (cached, so a later
    sweep or comparison with the same p reuses it); the deterministic variant
    of each trained model is reported beside its MC variant. With
    ``inference_only``, one model trained at the predictors' default p is
    sampled with each p (parameter ``inference_dropout``).
``horizon`` (seconds) or ``pred_len`` (steps)
    The prediction horizon T_f; ``horizon`` 3.2, 4.8, 6.4, 8.0 s is
    ``pred_len`` 8, 12, 16, 20 at 0.4 s a step. Networks retrain per horizon.
any other name
    A hyper-parameter passed to every predictor that accepts it (e.g.
    ``mc_samples``).

All points run as one grid through the runner: finished points are skipped
when the sweep runs again, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import copy
import inspect
import logging
from pathlib import Path
from typing import Any

from toolkit.errors import ConfigError
from toolkit.experiments.compare import CompareConfig, CompareOutput, GridPlan, plan_grid, run_grid
from toolkit.experiments.validation import check_dropout, check_finite
from toolkit.predictors.online import check_learning_rate
from toolkit.predictors.registry import accepted_params, get_predictor, split_recalibrated_name
from toolkit.predictors.sets import resolve_predictors
from toolkit.results.aggregate import AggregateOptions
from toolkit.runs.runner import RunOptions

__all__ = ["PRESETS", "sweep_configs", "run_sweep", "plan_sweep", "parse_values"]

log = logging.getLogger(__name__)

#: The values of the paper's sweeps.
PRESETS: dict[str, list[float]] = {
    "dropout": [0.2, 0.3, 0.4, 0.5],
    "horizon": [3.2, 4.8, 6.4, 8.0],
    "pred_len": [8, 12, 16, 20],
}

STEP_SECONDS = 0.4


def parse_values(param: str, text: str | None) -> list[Any]:
    """The values of a sweep: the comma-separated ``text``, else the preset of ``param``."""
    if not text:
        if param not in PRESETS:
            raise ConfigError(f"--values is needed for {param!r} (presets exist for {', '.join(PRESETS)})")
        return list(PRESETS[param])
    out: list[Any] = []
    for t in (x.strip() for x in text.split(",") if x.strip()):
        try:
            v: Any = int(t)
        except ValueError:
            try:
                v = check_finite("--values", float(t))
            except ValueError as exc:  # not a number: a text value; a number that is not finite: refused
                if isinstance(exc, ConfigError):
                    raise
                v = t
        out.append(v)
    if not out:
        raise ConfigError("--values is empty")
    _check_values(param, out)
    return out


def _check_values(param: str, values: list[Any]) -> None:
    """Values a known parameter cannot take stop the sweep before it starts (one line naming the value)."""
    for v in values:
        if param in ("dropout", "inference_dropout"):
            if not isinstance(v, (int, float)):
                raise ConfigError(f"--values for {param} must be numbers, got {v!r}")
            check_dropout(float(v), f"--values for {param}")
        elif param == "gamma":  # the ACI learning rate of '+aci'
            try:
                check_learning_rate(v)
            except ConfigError as exc:
                raise ConfigError(f"--values for gamma: {exc}") from None
        elif param in ("horizon",) and not (isinstance(v, (int, float)) and v > 0):
            raise ConfigError(f"--values for horizon must be positive numbers of seconds, got {v!r}")
        elif param in ("pred_len", "mc_samples", "batch_size", "epochs"):
            least = 2 if param == "mc_samples" else 1
            if not (isinstance(v, int) and v >= least):
                raise ConfigError(f"--values for {param} must be integers of at least {least}, got {v!r}")


def sweep_configs(
    base: CompareConfig, param: str, values: list[Any], *, inference_only: bool = False,
) -> list[CompareConfig]:
    """One configuration per value, tagged ``sweep_param`` / ``sweep_value``."""
    if param not in ("horizon", "pred_len", "obs_len"):
        _check_someone_accepts(base, "inference_dropout" if (param == "dropout" and inference_only) else param)
    values = _typed_values(base, param, values)
    configs = []
    for v in values:
        c = copy.deepcopy(base)
        c.tags = {**base.tags, "sweep_param": param, "sweep_value": v}
        if param == "horizon":
            if not isinstance(v, (int, float)):
                raise ConfigError(f"horizon values are seconds, got {v!r}")
            step = base.dt or STEP_SECONDS  # a dataset card's own dt is not known here: --dt, else 0.4 s
            steps = round(float(v) / step)
            if steps < 1 or abs(steps * step - float(v)) > 1e-6:
                raise ConfigError(f"horizon {v} s is not a whole number of {step:g} s steps")
            c.pred_len = steps
        elif param in ("pred_len", "obs_len"):
            low = 1 if param == "pred_len" else 2
            if not isinstance(v, int) or v < low:
                raise ConfigError(f"{param} values must be integers >= {low}, got {v!r}")
            setattr(c, param, v)
        elif param == "dropout" and inference_only:
            c.overrides = {**c.overrides, "inference_dropout": float(v)}
        else:
            c.overrides = {**c.overrides, param: v}
        configs.append(c)
    return configs


#: Words a boolean parameter's ``--values`` may use (any case); 1 and 0 are read as true and false too.
BOOL_WORDS = {"true": True, "false": False, "yes": True, "no": False, "on": True, "off": False}


def _takers(base: CompareConfig, param: str) -> tuple[list[str], list[str]]:
    """The predictors of ``base`` (its sets resolved; every registered one when none is named) that take
    ``param``, and all of them."""
    names = resolve_predictors(base.predictors)
    takers = []
    for n in names:
        accepted = accepted_params(get_predictor(n).factory)  # a composite's: its wrapper's and its base's
        if accepted is None or param in accepted:
            takers.append(n)
    return takers, names


def _default_of(name: str, param: str) -> Any:
    """The default of ``param`` in the constructor of the predictor ``name`` (``inspect.Parameter.empty`` when
    unknown)."""
    composite = get_predictor(name).factory
    own_default = getattr(composite, "default_of", None)
    if callable(own_default) and own_default(param) is not inspect.Parameter.empty:
        return own_default(param)
    factory = get_predictor(split_recalibrated_name(name)[0]).factory
    cls = getattr(factory, "cls", factory)
    defaults = dict(getattr(factory, "defaults", {}) or {})
    if param in defaults:
        return defaults[param]
    try:
        signature = cls.init_signature() if hasattr(cls, "init_signature") else inspect.signature(cls)
        parameter = signature.parameters.get(param)
    except (TypeError, ValueError):
        return inspect.Parameter.empty
    return inspect.Parameter.empty if parameter is None else parameter.default


def _typed_values(base: CompareConfig, param: str, values: list[Any]) -> list[Any]:
    """Values of a boolean parameter (every taker's default is a bool) as bools; anything else is one line.

    ``true``/``false`` (also ``yes``/``no``, ``on``/``off``, ``1``/``0``)
    become ``True``/``False``; other values stay as parsed.
    """
    if param in ("horizon", "pred_len", "obs_len"):
        return values
    takers, _ = _takers(base, param)
    defaults = [_default_of(n, param) for n in takers]
    if not defaults or not all(isinstance(d, bool) for d in defaults):
        return values
    out = []
    for v in values:
        word = str(v).strip().lower()
        if isinstance(v, bool):
            out.append(v)
        elif word in BOOL_WORDS:
            out.append(BOOL_WORDS[word])
        elif isinstance(v, int) and v in (0, 1):
            out.append(bool(v))
        else:
            raise ConfigError(f"--values for {param} must be true or false, got {v!r}")
    if len(set(out)) != len(out):
        raise ConfigError(f"--values for {param} repeat a value: {', '.join(str(v).lower() for v in out)}")
    return out


def _check_someone_accepts(base: CompareConfig, param: str) -> None:
    """Refuse a sweep of a parameter that none of the predictors accepts (a typo would sweep nothing)."""
    takers, names = _takers(base, param)
    if not takers:
        raise ConfigError(f"no predictor among {', '.join(names)} has a parameter {param!r}")
    others = [n for n in names if n not in takers]
    if others:
        log.warning("sweep of %s: %s do not take it and are repeated unchanged at every value", param,
                    ", ".join(others))


def run_sweep(
    base: CompareConfig, param: str, values: list[Any], *, out: str | Path, inference_only: bool = False,
    run: RunOptions | None = None, aggregate: AggregateOptions | None = None, baseline: str | None = None,
    force: bool = False,
) -> CompareOutput:
    """Run every point of the sweep as one grid and write ``out`` (leaderboard columns plus the swept value).

    ``run``, ``aggregate``, ``baseline`` and ``force`` are those of
    :func:`toolkit.experiments.compare.run_grid`.
    """
    if inference_only and param != "dropout":
        raise ConfigError("--inference-only applies to the dropout sweep")
    return run_grid(sweep_configs(base, param, values, inference_only=inference_only), out=out, run=run,
                    aggregate=aggregate, baseline=baseline, force=force)


def plan_sweep(
    base: CompareConfig, param: str, values: list[Any], *, out: str | Path, inference_only: bool = False,
    run: RunOptions | None = None, aggregate: AggregateOptions | None = None, baseline: str | None = None,
    force: bool = False,
) -> GridPlan:
    """What :func:`run_sweep` would run, every option and data file checked; nothing is run or written
    (see :func:`toolkit.experiments.compare.plan_grid`)."""
    if inference_only and param != "dropout":
        raise ConfigError("--inference-only applies to the dropout sweep")
    return plan_grid(sweep_configs(base, param, values, inference_only=inference_only), out=out, run=run,
                     aggregate=aggregate, baseline=baseline, force=force)
