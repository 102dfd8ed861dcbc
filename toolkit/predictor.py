"""The predictor interface, a base class, and the registry of named predictors.

A predictor is any object with a ``name``, ``fit(train, val)`` returning
itself and ``predict(obs, horizon, *, seed)`` returning a
:class:`~toolkit.forecast.Forecast`. :class:`BasePredictor` supplies the
conventions of the toolkit: ``__init__`` only stores hyper-parameters,
fitted state ends in ``_``, ``get_params`` reads the signature, and
``save``/``load`` round-trip the fitted state without pickle.

Registration::

    from toolkit import register_predictor, BasePredictor

    @register_predictor("my-model", description="what it does")
    class MyModel(BasePredictor):
        ...

Code in a user's module is loaded with ``--plugin MODULE_OR_FILE``; installed
packages declare an entry point in the group ``traj_toolkit.predictors``
(``name = "package.module:Class"``), loaded the first time the registry is
read.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from toolkit.errors import ConfigError, NotFittedError, RegistryError
from toolkit.forecast import Forecast
from toolkit.windows import Windows

__all__ = [
    "Predictor",
    "BasePredictor",
    "register_predictor",
    "unregister_predictor",
    "get_predictor",
    "create_predictor",
    "registered_predictors",
    "PredictorInfo",
    "load_plugin",
    "ENTRY_POINT_GROUP",
]

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "traj_toolkit.predictors"


@runtime_checkable
class Predictor(Protocol):
    """What the evaluator needs of a forecaster."""

    name: str

    def fit(self, train: Windows, val: Windows | None = None) -> "Predictor":
        """Learn from training windows (with their futures); return ``self``."""
        ...

    def predict(self, obs: Windows, horizon: int, *, seed: int = 0) -> Forecast:
        """Forecast ``horizon`` steps for each window of ``obs`` (its future hidden)."""
        ...


class BasePredictor:
    """Base class with the toolkit's conventions.

    Subclasses set ``name`` (done by :func:`register_predictor`),
    ``probabilistic`` and ``description``, implement ``_fit`` and ``_predict``,
    and, when they hold fitted state other than numbers and arrays in
    attributes ending with ``_``, override ``_get_state``/``_set_state``.

    Attributes
    ----------
    quick_params : dict
        Hyper-parameters applied under ``--quick`` (small budgets).
    tiny_params : dict
        Hyper-parameters applied on top of ``quick_params`` by the
        conformance suite and unit tests (tiny budgets, seconds at most).
    """

    name: str = "unnamed"
    description: str = ""
    probabilistic: bool = True
    quick_params: dict[str, Any] = {}
    tiny_params: dict[str, Any] = {}

    # ------------------------------------------------------------ parameters
    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [
            p.name
            for p in sig.parameters.values()
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]

    def get_params(self) -> dict[str, Any]:
        """Hyper-parameters, read from the ``__init__`` signature."""
        return {k: getattr(self, k) for k in self._param_names()}

    def set_params(self, **params: Any) -> "BasePredictor":
        """Change hyper-parameters; unknown names raise ``ConfigError``."""
        valid = set(self._param_names())
        for k, v in params.items():
            if k not in valid:
                raise ConfigError(f"{self.name}: unknown parameter {k!r}; known: {', '.join(sorted(valid))}")
            setattr(self, k, v)
        return self

    def describe_fit(self) -> dict[str, Any]:
        """Fitted values worth recording in a result row (e.g. learned noise); JSON-able."""
        return {}

    # --------------------------------------------------------------- fitting
    def fit(self, train: Windows, val: Windows | None = None) -> "BasePredictor":
        """Fit on training windows; returns ``self``.

        Parameters
        ----------
        train : Windows
            With futures, shape ``(n, obs_len, 2)`` / ``(n, pred_len, 2)``.
        val : Windows, optional
        """
        if train.future is None:
            raise ValueError(f"{self.name}: fit needs training windows with their futures")
        self._fit(train, val)
        self.fitted_ = True
        return self

    def predict(self, obs: Windows, horizon: int, *, seed: int = 0) -> Forecast:
        """Forecast ``horizon`` steps.

        Parameters
        ----------
        obs : Windows
            Observed positions ``(n, obs_len, 2)``; the future is not used.
        horizon : int
        seed : int
            Seed of every random draw; the same seed gives the same forecast.

        Returns
        -------
        Forecast
            ``mean`` of shape ``(n, horizon, 2)``.
        """
        if not getattr(self, "fitted_", False):
            raise NotFittedError(f"{self.name}: predict called before fit")
        if horizon < 1:
            raise ValueError(f"{self.name}: horizon must be >= 1, got {horizon}")
        return self._predict(obs, int(horizon), int(seed))

    def _fit(self, train: Windows, val: Windows | None) -> None:
        """Learn fitted state; default: nothing to learn."""

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------ persistence
    def _get_state(self) -> dict[str, Any]:
        """Fitted state: attributes ending with ``_`` (numbers, strings, lists, arrays)."""
        return {k: v for k, v in vars(self).items() if k.endswith("_") and not k.startswith("_")}

    def _set_state(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            setattr(self, k, v)

    def save(self, directory: str | Path) -> Path:
        """Write hyper-parameters (JSON) and fitted state (JSON + ``.npz``, no pickle).

        Returns
        -------
        Path
            The directory.
        """
        from toolkit.atomic import atomic_write_bytes, atomic_write_text

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = self._get_state()
        arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
        plain = {k: _to_jsonable(v) for k, v in state.items() if k not in arrays}
        import io

        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write_bytes(directory / "state.npz", buf.getvalue())
        meta = {"name": self.name, "class": f"{type(self).__module__}:{type(self).__qualname__}",
                "params": _to_jsonable(self.get_params()), "state": plain}
        atomic_write_text(directory / "predictor.json", json.dumps(meta, indent=2))
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> "BasePredictor":
        """Rebuild a predictor written by :meth:`save`."""
        directory = Path(directory)
        meta = json.loads((directory / "predictor.json").read_text())
        obj = cls(**meta["params"])
        obj.name = meta.get("name", cls.name)
        with np.load(directory / "state.npz", allow_pickle=False) as npz:
            state = {k: npz[k] for k in npz.files}
        state.update(meta["state"])
        obj._set_state(state)
        return obj

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"


def _to_jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


# ---------------------------------------------------------------- registry
@dataclass(frozen=True)
class PredictorInfo:
    """A registered predictor.

    Parameters
    ----------
    name : str
    factory : callable
        Called with hyper-parameters, returns a predictor.
    description : str
    probabilistic : bool
    source : str
        Where it was registered (module name).
    """

    name: str
    factory: Callable[..., Any]
    description: str
    probabilistic: bool
    source: str


_REGISTRY: dict[str, PredictorInfo] = {}
_ENTRY_POINTS_LOADED = False
_BUILTINS_LOADED = False


def register_predictor(
    name: str, *, description: str | None = None, probabilistic: bool | None = None
) -> Callable[[Any], Any]:
    """Decorator registering a predictor class (or factory) under ``name``.

    Parameters
    ----------
    name : str
        Lower-case name used on the command line (``--predictors``).
    description : str, optional
        One line; defaults to the first line of the docstring.
    probabilistic : bool, optional
        Defaults to the class attribute ``probabilistic``.

    Raises
    ------
    RegistryError
        When the name is taken.
    """

    def decorate(obj: Any) -> Any:
        if name in _REGISTRY:
            raise RegistryError(
                f"predictor name {name!r} is already registered (by {_REGISTRY[name].source})"
            )
        doc = (inspect.getdoc(obj) or "").strip().splitlines()
        desc = description or (doc[0] if doc else name)
        prob = probabilistic if probabilistic is not None else bool(getattr(obj, "probabilistic", True))
        if inspect.isclass(obj) and description is None and not getattr(obj, "description", ""):
            obj.description = desc
        _REGISTRY[name] = PredictorInfo(name, obj, desc, prob, getattr(obj, "__module__", "?"))
        return obj

    return decorate


def unregister_predictor(name: str) -> None:
    """Remove a name from the registry (tests and interactive use)."""
    _REGISTRY.pop(name, None)


def _load_builtins() -> None:
    global _BUILTINS_LOADED
    if _BUILTINS_LOADED:
        return
    _BUILTINS_LOADED = True
    for module in ("baselines", "bayes"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            log.debug("built-in predictor package %s not installed", module)


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in _REGISTRY:
            continue
        try:
            obj = ep.load()
        except Exception as exc:  # noqa: BLE001 - report any failure of a third-party package in one line
            raise RegistryError(f"entry point {ep.name!r} ({ep.value}) failed to load: {exc}") from None
        if ep.name not in _REGISTRY:
            register_predictor(ep.name)(obj)


def registered_predictors() -> dict[str, PredictorInfo]:
    """Every registered predictor, built-ins and entry points included, by name."""
    _load_builtins()
    _load_entry_points()
    return dict(sorted(_REGISTRY.items()))


def get_predictor(name: str) -> PredictorInfo:
    """The :class:`PredictorInfo` of a name.

    Raises
    ------
    RegistryError
        Unknown name; the message lists the known ones.
    """
    if name in _REGISTRY:
        return _REGISTRY[name]
    infos = registered_predictors()
    if name not in infos and "+" in name:
        from toolkit.recalibrate import register_recalibrated, split_recalibrated_name

        if split_recalibrated_name(name)[1] != "none":
            register_recalibrated(name)
            return _REGISTRY[name]
    if name not in infos:
        raise RegistryError(f"unknown predictor {name!r}; known: {', '.join(infos) or '(none)'}")
    return infos[name]


def accepted_params(factory: Callable[..., Any]) -> set[str] | None:
    """Names of the keyword arguments a factory accepts (``None``: any)."""
    if inspect.isclass(factory) and factory.__init__ is object.__init__:
        return set()
    target = factory.__init__ if inspect.isclass(factory) else factory
    sig = inspect.signature(target)
    if any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    return {p.name for p in sig.parameters.values() if p.name != "self"}


def create_predictor(
    name: str,
    *,
    quick: bool = False,
    tiny: bool = False,
    overrides: dict[str, Any] | None = None,
    strict: bool = False,
) -> Any:
    """Instantiate a registered predictor.

    Parameters
    ----------
    name : str
    quick : bool
        Apply the class's ``quick_params`` (small budgets).
    tiny : bool
        Apply ``quick_params`` then ``tiny_params`` (test budgets).
    overrides : dict, optional
        Hyper-parameters to set; those the predictor does not accept are
        ignored unless ``strict``.
    strict : bool
        Raise ``ConfigError`` for an override the predictor does not accept.
    """
    info = get_predictor(name)
    params: dict[str, Any] = {}
    if quick or tiny:
        params.update(getattr(info.factory, "quick_params", {}) or {})
    if tiny:
        params.update(getattr(info.factory, "tiny_params", {}) or {})
    accepted = accepted_params(info.factory)
    for k, v in (overrides or {}).items():
        if accepted is None or k in accepted:
            params[k] = v
        elif strict:
            raise ConfigError(f"predictor {name!r} has no parameter {k!r}")
    if accepted is not None:
        params = {k: v for k, v in params.items() if k in accepted}
    try:
        obj = info.factory(**params)
    except TypeError as exc:
        raise ConfigError(f"predictor {name!r}: bad parameters {params}: {exc}") from None
    try:
        obj.name = name
    except AttributeError:
        pass
    return obj


def load_plugin(spec: str, *, check_builtins: bool = True) -> str:
    """Import a user's module so that its ``@register_predictor`` calls run.

    Parameters
    ----------
    spec : str
        A dotted module name importable from ``sys.path`` (or the working
        directory), or a path to a ``.py`` file.
    check_builtins : bool
        Load the built-in predictors first, so that a plug-in reusing one of
        their names is refused (worker processes skip this: the parent checked).

    Returns
    -------
    str
        The module's name.

    Raises
    ------
    RegistryError
        The module is not found or raises while importing (one line, naming it).
    """
    if check_builtins:
        _load_builtins()
    path = Path(spec)
    try:
        if spec.endswith(".py") or path.is_file():
            if not path.is_file():
                raise RegistryError(f"plug-in file {spec!r} not found")
            digest = hashlib.sha1(str(path.resolve()).encode("utf-8")).hexdigest()[:8]
            mod_name = f"traj_plugin_{path.stem}_{digest}"
            if mod_name in sys.modules:
                return mod_name
            module_spec = importlib.util.spec_from_file_location(mod_name, path)
            if module_spec is None or module_spec.loader is None:
                raise RegistryError(f"plug-in file {spec!r} cannot be imported")
            module = importlib.util.module_from_spec(module_spec)
            sys.modules[mod_name] = module
            try:
                module_spec.loader.exec_module(module)
            except BaseException:
                sys.modules.pop(mod_name, None)
                raise
            return mod_name
        if "" not in sys.path and str(Path.cwd()) not in sys.path:
            sys.path.insert(0, str(Path.cwd()))
        importlib.import_module(spec)
        return spec
    except RegistryError:
        raise
    except ModuleNotFoundError as exc:
        raise RegistryError(f"plug-in {spec!r} could not be imported: no module named {exc.name!r}") from None
    except Exception as exc:  # noqa: BLE001 - a user's module may raise anything
        raise RegistryError(f"plug-in {spec!r} failed to import: {type(exc).__name__}: {exc}") from None
    except SystemExit as exc:
        raise RegistryError(f"plug-in {spec!r} called exit({exc.code}) while importing") from None
