"""The registry of named predictors.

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
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from toolkit.errors import ConfigError, RegistryError

__all__ = [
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
        from toolkit.predictors.recalibration import (
            register_recalibrated,
            split_recalibrated_name,
        )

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
