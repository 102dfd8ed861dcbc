"""The conformance suite every predictor must pass (like scikit-learn's ``check_estimator``).

Use it on your own plug-in::

    from toolkit.predictors.conformance import check_predictor
    report = check_predictor(lambda: MyModel(epochs=1))
    report.raise_if_failed()

or, one pytest test per check (like scikit-learn's ``parametrize_with_checks``)::

    import pytest
    from toolkit.predictors.conformance import check_predictor

    @pytest.mark.parametrize("check", check_predictor(lambda: MyModel(epochs=1), generate_only=True),
                             ids=lambda check: check.id)
    def test_my_model_conforms(check):
        check()

Each check is a function ``check(factory, data) -> None`` raising
``AssertionError`` (or any exception) when the predictor misbehaves; every
check gets fresh predictors from the factory and its own copy of the data.
"""

from __future__ import annotations

import copy
import json
import re
import tempfile
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, overload

import numpy as np

from toolkit.data.cutting import track_windows
from toolkit.data.protocols import split_by_agent
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import NotFittedError, ToolkitError
from toolkit.forecast import Forecast
from toolkit.interrupts import ESCAPES, escape_reason, interrupted_by_user, watch_user_interrupts
from toolkit.predictors.base import check_forecast
from toolkit.windows import Windows

__all__ = [
    "ConformanceData",
    "PredictorCheck",
    "CheckOutcome",
    "ConformanceReport",
    "CHECKS",
    "check_predictor",
    "default_data",
]


@dataclass(frozen=True)
class ConformanceData:
    """Small train / validation / test windows for the checks."""

    train: Windows
    val: Windows
    test: Windows

    @property
    def horizon(self) -> int:
        return self.test.pred_len


def default_data(obs_len: int = 8, pred_len: int = 12, seed: int = 0) -> ConformanceData:
    """Windows of a small synthetic constant-velocity scene (a few hundred windows).

    The pedestrians with the four largest ids test, the four before them
    validate, the others train.
    """
    rec = synthetic_recording(n_agents=24, n_steps=30, seed=seed, stagger=False)
    w = track_windows(rec, obs_len, pred_len, stride=2)
    rest, test = split_by_agent(w, n_agents=4, order="id")
    train, val = split_by_agent(rest, n_agents=4, order="id")
    return ConformanceData(train, val, test)


def _fitted(factory: Callable[[], Any], data: ConformanceData) -> Any:
    return factory().fit(data.train, data.val)


def _predict(p: Any, data: ConformanceData, seed: int = 0, horizon: int | None = None) -> Forecast:
    h = data.horizon if horizon is None else horizon
    f = p.predict(data.test.observed(), h, seed=seed)
    return check_forecast(f, len(data.test), h, getattr(p, "name", "?"))


def _same(a: Forecast, b: Forecast, what: str) -> None:
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-6, atol=1e-8, err_msg=f"{what}: mean differs")
    assert (a.cov is None) == (b.cov is None), f"{what}: one forecast has a covariance, the other not"
    if a.cov is not None:
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-6, atol=1e-10, err_msg=f"{what}: cov differs")
    assert (a.samples is None) == (b.samples is None), f"{what}: one forecast has samples, the other not"
    if a.samples is not None:
        np.testing.assert_allclose(a.samples, b.samples, rtol=1e-6, atol=1e-8, err_msg=f"{what}: samples differ")
    assert (a.joint_cov is None) == (b.joint_cov is None), f"{what}: one forecast has a joint covariance, the other not"
    if a.joint_cov is not None:
        np.testing.assert_allclose(a.joint_cov, b.joint_cov, rtol=1e-6, atol=1e-10,
                                   err_msg=f"{what}: joint_cov differs")


def check_has_name_and_params(factory, data):
    """The predictor has a string ``name`` and JSON-able ``get_params()``."""
    p = factory()
    assert isinstance(getattr(p, "name", None), str) and p.name, "predictor has no name"
    json.dumps(p.get_params(), default=str)


def check_predict_before_fit_raises(factory, data):
    """``predict`` before ``fit`` raises :class:`~toolkit.errors.NotFittedError`."""
    p = factory()
    try:
        p.predict(data.test.observed(), data.horizon, seed=0)
    except NotFittedError:
        return
    except ToolkitError as exc:
        raise AssertionError(f"raised {type(exc).__name__}, expected NotFittedError") from None
    raise AssertionError("predict before fit did not raise")


def check_fit_returns_self(factory, data):
    """``fit`` returns the predictor itself."""
    p = factory()
    assert p.fit(data.train, data.val) is p, "fit did not return self"


def check_shapes_and_horizon(factory, data):
    """Forecasts have shape ``(n, horizon, 2)`` for the trained horizon and a shorter one."""
    p = _fitted(factory, data)
    for h in (data.horizon, max(1, data.horizon // 2), 1):
        f = _predict(p, data, horizon=h)
        assert f.mean.shape == (len(data.test), h, 2), f"mean shape {f.mean.shape} for horizon {h}"


def check_finite_and_psd(factory, data):
    """Values are finite and covariances symmetric PSD (``Forecast.check``)."""
    p = _fitted(factory, data)
    f = _predict(p, data)
    f.check()


def check_probabilistic_flag(factory, data):
    """A predictor flagged probabilistic returns a covariance; a deterministic one none."""
    p = _fitted(factory, data)
    f = _predict(p, data)
    flag = bool(getattr(p, "probabilistic", True))
    assert f.is_probabilistic == flag, f"probabilistic={flag} but the forecast has cov: {f.is_probabilistic}"


def check_same_seed_same_forecast(factory, data):
    """Two predictions with the same seed are identical."""
    p = _fitted(factory, data)
    _same(_predict(p, data, seed=3), _predict(p, data, seed=3), "same seed")


def _assert_windows_equal(a: Windows, b: Windows, what: str) -> None:
    np.testing.assert_array_equal(a.obs, b.obs, err_msg=f"{what}.obs changed")
    if b.future is not None:
        np.testing.assert_array_equal(a.future, b.future, err_msg=f"{what}.future changed")
    for name in ("agent", "start_frame", "source"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{what}.{name} changed")


def check_input_not_mutated(factory, data):
    """Neither ``fit`` nor ``predict`` changes the windows they are given."""
    train, val = copy.deepcopy(data.train), copy.deepcopy(data.val)
    obs = data.test.observed()
    obs_before = copy.deepcopy(obs)
    p = factory().fit(train, val)
    _assert_windows_equal(train, data.train, "fit changed train: train")
    _assert_windows_equal(val, data.val, "fit changed val: val")
    p.predict(obs, data.horizon, seed=0)
    _assert_windows_equal(obs, obs_before, "predict changed obs: obs")


def check_fit_idempotent(factory, data):
    """Fitting twice on the same data gives the same forecasts as fitting once."""
    p = _fitted(factory, data)
    once = _predict(p, data)
    p.fit(data.train, data.val)
    _same(once, _predict(p, data), "refit")


def check_save_load_roundtrip(factory, data):
    """``save`` then ``load`` gives identical forecasts."""
    p = _fitted(factory, data)
    before = _predict(p, data, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        p.save(Path(tmp) / "model")
        q = type(p).load(Path(tmp) / "model")
    q.name = p.name
    _same(before, _predict(q, data, seed=1), "save/load")


CHECKS: list[Callable[[Callable[[], Any], ConformanceData], None]] = [
    check_has_name_and_params,
    check_predict_before_fit_raises,
    check_fit_returns_self,
    check_shapes_and_horizon,
    check_finite_and_psd,
    check_probabilistic_flag,
    check_same_seed_same_forecast,
    check_input_not_mutated,
    check_fit_idempotent,
    check_save_load_roundtrip,
]


@dataclass(frozen=True)
class PredictorCheck:
    """One named check of one predictor; calling it runs the check (raising when it fails).

    Parameters
    ----------
    predictor : str
        Name of the predictor checked (for ids and messages).
    name : str
        Name of the check, e.g. ``"check_fit_idempotent"``.
    check : callable
        ``check(factory, data)``.
    factory : callable
        Returns a new, unfitted predictor each call.
    data : ConformanceData, optional
        Defaults to :func:`default_data` (built when the check runs).
    """

    predictor: str
    name: str
    check: Callable[[Callable[[], Any], ConformanceData], None]
    factory: Callable[[], Any] = field(repr=False)
    data: ConformanceData | None = field(default=None, repr=False)

    @property
    def id(self) -> str:
        """``"<predictor>-<check>"``, e.g. ``"kalman-cv-check_fit_idempotent"`` (a pytest id)."""
        return f"{self.predictor}-{self.name}"

    def __call__(self) -> None:
        """Run the check on a copy of the data; an ``AssertionError`` (or any exception) means it failed."""
        self.check(self.factory, copy.deepcopy(self.data if self.data is not None else default_data()))


@dataclass
class CheckOutcome:
    """Result of one check: ``passed`` and, when it failed, a one-line reason and the traceback."""

    name: str
    passed: bool
    reason: str = ""
    detail: str = ""


@dataclass
class ConformanceReport:
    """Outcomes of every check on one predictor."""

    predictor: str
    outcomes: list[CheckOutcome] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(o.passed for o in self.outcomes)

    def failures(self) -> list[CheckOutcome]:
        return [o for o in self.outcomes if not o.passed]

    def format(self) -> str:
        """A readable report: one line per check, then the cause of the first failure, once.

        Checks failing with the reason of an earlier one say so instead of
        repeating it; the cause names the innermost frame of the traceback
        outside the toolkit (file, line and function of the predictor's own
        code) and the error.
        """
        width = max((len(o.name) for o in self.outcomes), default=0) - len("check_")
        lines = [f"{self.predictor}: {sum(o.passed for o in self.outcomes)} of {len(self.outcomes)} checks passed"]
        seen: dict[str, str] = {}
        for o in self.outcomes:
            short = o.name.removeprefix("check_")
            if o.passed:
                lines.append(f"  ok    {short}")
            elif o.reason in seen:
                lines.append(f"  FAIL  {short.ljust(width)}  same cause as {seen[o.reason]}")
            else:
                seen[o.reason] = short
                lines.append(f"  FAIL  {short.ljust(width)}  {o.reason}")
        first = next((o for o in self.outcomes if not o.passed), None)
        if first is not None:
            where = _innermost_frame(first.detail) or "found by the toolkit's checks: "
            lines.append(f"cause of the first failure ({first.name.removeprefix('check_')}): {where}{first.reason}")
        return "\n".join(lines)

    def raise_if_failed(self) -> None:
        """Raise ``AssertionError`` listing every failed check."""
        if not self.passed:
            lines = [f"{o.name}: {o.reason}" for o in self.failures()]
            raise AssertionError(f"{self.predictor} failed {len(lines)} check(s):\n" + "\n".join(lines))


def _innermost_frame(tb_text: str) -> str:
    """``"my_plugin.py:12 in _predict: "``: the innermost frame of a traceback outside the toolkit, or ``""``."""
    toolkit_dir = str(Path(__file__).resolve().parents[1])
    frames = [f for f in re.findall(r'File "([^"]+)", line (\d+), in (\S+)', tb_text or "")
              if not str(Path(f[0]).resolve()).startswith(toolkit_dir)]
    if not frames:
        return ""
    path, line, func = frames[-1]
    return f"{Path(path).name}:{line} in {func}: "


def _selected(checks: list[str] | None) -> list[Callable[[Callable[[], Any], ConformanceData], None]]:
    if not checks:
        return list(CHECKS)
    wanted = {c if c.startswith("check_") else f"check_{c}" for c in checks}
    unknown = wanted - {c.__name__ for c in CHECKS}
    if unknown:
        raise ValueError(f"unknown checks: {', '.join(sorted(unknown))}")
    return [c for c in CHECKS if c.__name__ in wanted]


@overload
def check_predictor(
    factory: Callable[[], Any], data: ConformanceData | None = ..., *, checks: list[str] | None = ...,
    generate_only: Literal[False] = ...,
) -> ConformanceReport: ...


@overload
def check_predictor(
    factory: Callable[[], Any], data: ConformanceData | None = ..., *, checks: list[str] | None = ...,
    generate_only: Literal[True],
) -> Iterator[PredictorCheck]: ...


def check_predictor(
    factory: Callable[[], Any],
    data: ConformanceData | None = None,
    *,
    checks: list[str] | None = None,
    generate_only: bool = False,
) -> ConformanceReport | Iterator[PredictorCheck]:
    """Run the named checks (default: all of :data:`CHECKS`) on fresh predictors from ``factory``.

    Parameters
    ----------
    factory : callable
        Returns a new, unfitted predictor each call.
    data : ConformanceData, optional
        Defaults to :func:`default_data`.
    checks : list of str, optional
        Names of checks (``"check_save_load_roundtrip"`` or ``"save_load_roundtrip"``),
        run in the order of :data:`CHECKS`.
    generate_only : bool
        Run nothing: return the checks, one :class:`PredictorCheck` each,
        for a test runner to run one by one (see the module docstring).

    Returns
    -------
    ConformanceReport or iterator of PredictorCheck
        The outcome of every check, or (``generate_only``) the checks.

    Raises
    ------
    ValueError
        An unknown check name.
    """
    selected = _selected(checks)
    name = getattr(factory(), "name", "?")
    generated = [PredictorCheck(name, c.__name__, c, factory, data) for c in selected]
    if generate_only:
        return iter(generated)
    data = data or default_data()
    report = ConformanceReport(name)
    with watch_user_interrupts():
        _run_checks(report, generated, factory, data, name)
    return report


def _run_checks(report: ConformanceReport, generated: list[PredictorCheck], factory: Callable[[], Any],
                data: ConformanceData, name: str) -> None:
    """Run each check, noting its outcome in ``report``; the predictor's exceptions and exits fail the check."""
    for check in generated:
        try:
            check.check(factory, copy.deepcopy(data))
        except Exception as exc:  # noqa: BLE001 - a check reports any failure
            reason = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
            report.outcomes.append(CheckOutcome(check.name, False, reason, traceback.format_exc()))
        except ESCAPES as exc:  # sys.exit() in the predictor: a failed check, never a silent exit 0
            if interrupted_by_user(exc):
                raise
            reason = f"predictor {name!r} {escape_reason(exc)}"
            report.outcomes.append(CheckOutcome(check.name, False, reason, traceback.format_exc()))
        else:
            report.outcomes.append(CheckOutcome(check.name, True))
