"""The registry of named predictors: it owns every name a predictor is created by.

Three ways in, one table:

- the decorator, for code in a user's module (loaded with
  ``--plugin MODULE_OR_FILE``, see :func:`load_plugin`)::

      from toolkit import register_predictor, BasePredictor

      @register_predictor("my-model", description="what it does")
      class MyModel(BasePredictor):
          ...

- entry points of installed packages, in the group ``traj_toolkit.predictors``
  (``name = "package.module:Class"``). The toolkit's own predictors are
  declared this way too (in ``pyproject.toml``), so the toolkit never names
  the packages that hold them. Entry points are loaded lazily: a name is
  imported the first time it is asked for, and listing every predictor
  (:func:`registered_predictors`) loads them all;
- composite names ``<name>+scale`` and ``<name>+conformal``, parsed here
  and built the first time they are asked for from the recalibration
  wrappers of :mod:`toolkit.predictors.recalibration` around ``<name>``.

A name is registered once: the decorator refuses a name already registered
or declared by an entry point (unless it registers the very object that
entry point names, as a module registering itself does), and two entry
points declaring one name refuse to load.

Each registration reads the predictor's capabilities once
(:class:`~toolkit.predictors.base.Capabilities`) into its
:class:`PredictorInfo`.

Threads: a lock guards the table and the list of declared entry points.
The import behind an entry point runs outside the lock (Python's import
lock makes a second thread wait for the module to finish; holding ours
while importing could deadlock with a thread importing the same module
directly), and a name only enters the table once its module has finished
importing.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import logging
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any

from toolkit.errors import ConfigError, RegistryError, did_you_mean
from toolkit.predictors.base import BasePredictor, Capabilities, PredictorVariant
from toolkit.predictors.recalibration import RECALIBRATORS, RecalibratedPredictor

__all__ = [
    "register_predictor",
    "unregister_predictor",
    "get_predictor",
    "create_predictor",
    "registered_predictors",
    "loaded_predictors",
    "check_installed",
    "installed_predictors",
    "accepted_params",
    "PredictorInfo",
    "RecalibratedFactory",
    "split_recalibrated_name",
    "recalibrated_factory",
    "register_recalibrated",
    "load_plugin",
    "ENTRY_POINT_GROUP",
]

log = logging.getLogger(__name__)

#: Entry-point group of predictors, for installed packages and the toolkit's own.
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
    source : str
        Where it was registered (module name).
    capabilities : Capabilities
        Read from the factory when it was registered.
    """

    name: str
    factory: Callable[..., Any]
    description: str
    source: str
    capabilities: Capabilities = field(default_factory=Capabilities)

    @property
    def probabilistic(self) -> bool:
        """Its forecasts carry a covariance or samples."""
        return self.capabilities.probabilistic

    @property
    def stochastic(self) -> bool:
        """Its output depends on the seed (jobs repeat per seed)."""
        return self.capabilities.stochastic

    @property
    def model_group(self) -> str | None:
        """Predictors of one group share a trained model (and a worker process)."""
        return self.capabilities.model_group

    @property
    def cost(self) -> float:
        """Relative cost of fitting per training window (orders jobs, longest first)."""
        return self.capabilities.cost

    def missing(self) -> str | None:
        """What it needs that is not installed (``"laplace-torch: pip install ..."``), or None."""
        return self.capabilities.missing()


_LOCK = threading.RLock()
_REGISTRY: dict[str, PredictorInfo] = {}
#: Entry points of the group by name, read once from the installed packages' metadata (None: not yet).
_DECLARED: dict[str, tuple[EntryPoint, ...]] | None = None


def _declared() -> dict[str, tuple[EntryPoint, ...]]:
    """The entry points of :data:`ENTRY_POINT_GROUP` by name (metadata only: nothing is imported)."""
    global _DECLARED
    with _LOCK:
        if _DECLARED is None:
            table: dict[str, list[EntryPoint]] = {}
            for ep in entry_points(group=ENTRY_POINT_GROUP):
                same = table.setdefault(ep.name, [])
                if all(other.value != ep.value for other in same):
                    same.append(ep)
            _DECLARED = {name: tuple(eps) for name, eps in table.items()}
        return _DECLARED


def _entry_point(name: str) -> EntryPoint | None:
    """The entry point declaring ``name``, if any.

    Raises
    ------
    RegistryError
        Several installed packages declare the name.
    """
    eps = _declared().get(name)
    if not eps:
        return None
    if len(eps) > 1:
        owners = ", ".join(f"{ep.value} ({ep.dist.name if ep.dist else '?'})" for ep in eps)
        raise RegistryError(f"predictor name {name!r} is declared by several entry points: {owners}")
    return eps[0]


def _object_path(obj: Any) -> str | None:
    module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    return f"{module}:{qualname}" if module and qualname else None


def _source_of(obj: Any) -> str:
    if isinstance(obj, PredictorVariant):
        return obj.cls.__module__
    return getattr(obj, "__module__", None) or "?"


def _description_of(obj: Any) -> str:
    """The object's own ``description``, else the first line of its docstring ('' when neither)."""
    own = vars(obj).get("description") if inspect.isclass(obj) else getattr(obj, "description", None)
    if isinstance(own, str) and own.strip():
        return own.strip()
    documented = obj.cls if isinstance(obj, PredictorVariant) else obj
    doc = (inspect.getdoc(documented) or "").strip().splitlines()
    return doc[0] if doc else ""


def _register(
    name: str,
    obj: Any,
    *,
    description: str | None = None,
    source: str | None = None,
    entry_point: EntryPoint | None = None,
    if_absent: bool = False,
    **capabilities: Any,
) -> PredictorInfo:
    """Add ``obj`` under ``name``; see :func:`register_predictor` for the rules.

    Parameters
    ----------
    entry_point : EntryPoint, optional
        The entry point ``obj`` was loaded from (its module may have registered it already).
    if_absent : bool
        Return the registered predictor instead of raising when the name is taken.
    **capabilities
        ``probabilistic``, ``stochastic``, ``model_group``, ``cost`` given at registration.
    """
    if not isinstance(name, str) or not name or name != name.strip():
        raise RegistryError(f"predictor names must be non-empty strings without surrounding spaces, got {name!r}")
    info = PredictorInfo(
        name=name,
        factory=obj,
        description=description or _description_of(obj) or name,
        source=source or _source_of(obj),
        capabilities=Capabilities.of(obj, **capabilities),
    )
    with _LOCK:
        known = _REGISTRY.get(name)
        if known is not None:
            if if_absent or (entry_point is not None and known.factory is obj):
                return known
            raise RegistryError(f"predictor name {name!r} is already registered (by {known.source})")
        if entry_point is None:
            declared = _entry_point(name)
            if declared is not None and f"{declared.module}:{declared.attr}" != _object_path(obj):
                raise RegistryError(
                    f"predictor name {name!r} is already registered (by the entry point {declared.value})"
                )
        _REGISTRY[name] = info
    return info


def register_predictor(
    name: str,
    *,
    description: str | None = None,
    probabilistic: bool | None = None,
    stochastic: bool | None = None,
    model_group: str | None = None,
    cost: str | float | None = None,
) -> Callable[[Any], Any]:
    """Decorator registering a predictor class (or factory) under ``name``.

    Parameters
    ----------
    name : str
        Lower-case name used on the command line (``--predictors``).
    description : str, optional
        One line; defaults to the object's own ``description``, else the
        first line of its docstring.
    probabilistic, stochastic, model_group, cost : optional
        Capabilities (see :class:`~toolkit.predictors.base.Capabilities`);
        by default the object's attributes of these names, else the
        documented defaults.

    Returns
    -------
    callable
        The decorator; it returns the object unchanged.

    Raises
    ------
    RegistryError
        When the name is taken, by a registered predictor or an entry point
        of an installed package.
    """

    def decorate(obj: Any) -> Any:
        _register(name, obj, description=description, probabilistic=probabilistic, stochastic=stochastic,
                  model_group=model_group, cost=cost)
        return obj

    return decorate


def unregister_predictor(name: str) -> None:
    """Remove a name from the registry (tests and interactive use); an entry point loads again when asked for."""
    with _LOCK:
        _REGISTRY.pop(name, None)


def _load_entry_point(name: str, ep: EntryPoint) -> PredictorInfo:
    try:
        obj = ep.load()
    except Exception as exc:  # noqa: BLE001 - report any failure of a package's module in one line
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise RegistryError(f"entry point {name!r} ({ep.value}) failed to load: {reason}") from None
    return _register(name, obj, entry_point=ep)


def loaded_predictors() -> dict[str, PredictorInfo]:
    """The predictors registered so far (plug-ins, entry points already loaded), sorted; nothing is imported."""
    with _LOCK:
        return dict(sorted(_REGISTRY.items()))


def registered_predictors() -> dict[str, PredictorInfo]:
    """Every registered predictor by name, sorted; every declared entry point is loaded first."""
    for name in _declared():
        with _LOCK:
            loaded = name in _REGISTRY
        if not loaded:
            get_predictor(name)
    with _LOCK:
        return dict(sorted(_REGISTRY.items()))


def get_predictor(name: str) -> PredictorInfo:
    """The :class:`PredictorInfo` of a name, loading its entry point or building its composite when needed.

    Raises
    ------
    RegistryError
        Unknown name (the message lists the known ones), or an entry point
        that fails to load.
    ConfigError
        ``<name>+<method>`` of a deterministic predictor.
    """
    with _LOCK:
        info = _REGISTRY.get(name)
    if info is not None:
        return info
    ep = _entry_point(name)
    if ep is not None:
        return _load_entry_point(name, ep)
    base, method = split_recalibrated_name(name)
    if method != "none":
        register_recalibrated(name)
        with _LOCK:
            return _REGISTRY[name]
    infos = registered_predictors()
    if name in infos:
        return infos[name]
    hint = "" if _declared() else (
        f" (no entry points in the group {ENTRY_POINT_GROUP}: is the package installed, e.g. `pip install -e .`?)"
    )
    raise RegistryError(f"unknown predictor {name!r}{did_you_mean(name, infos)}; "
                        f"known: {', '.join(infos) or '(none)'}{hint}")


def accepted_params(factory: Callable[..., Any]) -> set[str] | None:
    """Names of the keyword arguments a factory accepts (``None``: any).

    A :class:`~toolkit.predictors.base.PredictorVariant` accepts its
    :meth:`~toolkit.predictors.base.PredictorVariant.param_names`; a
    :class:`~toolkit.predictors.base.BasePredictor` subclass its signature
    without its variant parameters; any other callable its signature.
    """
    if isinstance(factory, PredictorVariant):
        return set(factory.param_names())
    if inspect.isclass(factory) and factory.__init__ is object.__init__:
        return set()
    target = factory.__init__ if inspect.isclass(factory) else factory
    sig = inspect.signature(target)
    if any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    names = {p.name for p in sig.parameters.values() if p.name != "self"}
    if inspect.isclass(factory) and issubclass(factory, BasePredictor):
        names &= set(factory.param_names())
    return names


def _budget(factory: Any, attribute: str) -> dict[str, Any]:
    """A factory's ``quick_params`` or ``tiny_params`` (a copy; empty when it has none)."""
    return dict(getattr(factory, attribute, None) or {})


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
        A registered name, an entry point's, or ``<name>+scale`` / ``<name>+conformal``.
    quick : bool
        Apply the factory's ``quick_params`` (small budgets).
    tiny : bool
        Apply ``quick_params`` then ``tiny_params`` (test budgets).
    overrides : dict, optional
        Hyper-parameters to set; those the predictor does not accept are
        ignored unless ``strict``.
    strict : bool
        Raise ``ConfigError`` for an override the predictor does not accept.

    Raises
    ------
    RegistryError
        Unknown name.
    ConfigError
        Bad parameters (the message names the predictor).
    """
    info = get_predictor(name)
    check_installed([name])
    params: dict[str, Any] = {}
    if quick or tiny:
        params.update(_budget(info.factory, "quick_params"))
    if tiny:
        params.update(_budget(info.factory, "tiny_params"))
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


def check_installed(names: Sequence[str]) -> None:
    """Raise a one-line :class:`ConfigError` for the first predictor whose optional packages are missing.

    The message names the predictor, the package and the install command.
    """
    for name in names:
        missing = get_predictor(split_recalibrated_name(name)[0]).missing()
        if missing:
            raise ConfigError(f"predictor {name!r} needs {missing}")


def installed_predictors(names: Sequence[str]) -> list[str]:
    """``names`` without the predictors whose optional packages are missing; one warning line says which and why.

    For grids over every registered predictor (an explicit name is checked
    with :func:`check_installed` instead).
    """
    missing = {n: get_predictor(split_recalibrated_name(n)[0]).missing() for n in names}
    left_out = [n for n, m in missing.items() if m]
    for hint in dict.fromkeys(m for m in missing.values() if m):
        log.warning("left out %s: they need %s", ", ".join(n for n in left_out if missing[n] == hint), hint)
    return [n for n in names if not missing[n]]


# ------------------------------------------------------------ composite names
def split_recalibrated_name(name: str) -> tuple[str, str]:
    """``"lstm-mc+conformal"`` -> ``("lstm-mc", "conformal")``; a plain name gives ``(name, "none")``."""
    base, sep, method = name.rpartition("+")
    if sep and base and method in RECALIBRATORS:
        return base, method
    return name, "none"


class RecalibratedFactory:
    """Makes ``<base>+<method>`` predictors: a recalibration wrapper around a new ``<base>`` predictor.

    Keyword arguments that name a parameter of the wrapper (e.g.
    ``per_step``, ``coverage``, ``scope``, ``holdout_fraction``) configure
    it; all others go to the inner predictor through :func:`create_predictor`
    (which ignores those it does not accept). The factory carries the base
    predictor's ``quick_params`` and ``tiny_params``, so ``--quick`` and the
    conformance suite's tiny budgets reach the inner predictor, and its
    capabilities: probabilistic, stochastic, in the model group and of the
    cost the base predictor is.

    Parameters
    ----------
    base : PredictorInfo
        The registered predictor to wrap.
    method : {"scale", "conformal"}
    """

    def __init__(self, base: PredictorInfo, method: str):
        self.base = base.name
        self.method = method
        self.wrapper: type[RecalibratedPredictor] = RECALIBRATORS[method]
        self.description = f"{base.description} -- recalibrated by {self.wrapper.label} on validation windows"
        self.__doc__ = self.description
        self.probabilistic = True
        self.stochastic = base.stochastic
        self.model_group = base.model_group
        self.cost = base.cost
        self.quick_params = _budget(base.factory, "quick_params")
        self.tiny_params = _budget(base.factory, "tiny_params")
        self._own = set(self.wrapper.param_names()) - {"inner"}

    def __call__(self, **params: Any) -> RecalibratedPredictor:
        inner = create_predictor(self.base, overrides={k: v for k, v in params.items() if k not in self._own})
        wrapper = self.wrapper(inner=inner, **{k: v for k, v in params.items() if k in self._own})
        wrapper.name = f"{self.base}+{self.method}"
        return wrapper

    def __repr__(self) -> str:
        return f"RecalibratedFactory({self.base!r}, {self.method!r})"


def recalibrated_factory(base_name: str, method: str) -> RecalibratedFactory:
    """A factory of ``<base_name>+<method>`` predictors, callable with no arguments (see :class:`RecalibratedFactory`).

    Raises
    ------
    ConfigError
        Unknown method, or a base predictor that is not probabilistic.
    RegistryError
        Unknown base name.
    """
    if method not in RECALIBRATORS:
        raise ConfigError(f"unknown recalibration {method!r}; known: {', '.join(RECALIBRATORS)}")
    info = get_predictor(base_name)
    if not info.probabilistic:
        raise ConfigError(f"predictor {base_name!r} is deterministic: there is no uncertainty to recalibrate")
    return RecalibratedFactory(info, method)


def register_recalibrated(name: str) -> RecalibratedFactory:
    """Register ``<base>+<method>`` (once) and return its factory.

    Raises
    ------
    ConfigError
        ``name`` has no recalibration suffix, or its base is deterministic.
    RegistryError
        Unknown base name.
    """
    base, method = split_recalibrated_name(name)
    if method == "none":
        raise ConfigError(f"{name!r} is not '<predictor>+scale' or '<predictor>+conformal'")
    with _LOCK:
        known = _REGISTRY.get(name)
    if known is None:
        factory = recalibrated_factory(base, method)
        known = _register(name, factory, description=factory.description, source=factory.wrapper.__module__,
                          if_absent=True)
    return known.factory


# ------------------------------------------------------------------ plug-ins
def load_plugin(spec: str) -> str:
    """Import a user's module so that its ``@register_predictor`` calls run.

    A plug-in reusing a registered name, or a name an installed package
    declares (the toolkit's own predictors included), is refused without
    importing any other package.

    Parameters
    ----------
    spec : str
        A dotted module name importable from ``sys.path`` (or the working
        directory), or a path to a ``.py`` file.

    Returns
    -------
    str
        The module's name.

    Raises
    ------
    RegistryError
        The module is not found or raises while importing (one line, naming it).
    """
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
