"""The registry of named predictors: it owns every name a predictor is created by.

Three ways in, one table:

- the decorator, for code in a user's module (loaded with
  ``--plugin MODULE_OR_FILE``, see :func:`load_plugin`)::

      from toolkit import register_predictor, BasePredictor

      @register_predictor("my-model", description="what it does")
      class MyModel(BasePredictor):
          ...

- declaration tables of installed packages: an entry point of the group
  ``traj_toolkit.predictor_tables`` (``family = "package.module:TABLE"``)
  whose object is a sequence of
  :class:`~toolkit.predictors.base.PredictorDeclaration` (name, class by
  path, variant parameters, kind, description, requirements, model group)
  in a module that imports nothing heavy. The toolkit's own predictors are
  declared this way (``pyproject.toml``: ``bayes.variants:VARIANTS``, the
  grid of networks, and ``baselines.declarations:DECLARATIONS``), so the
  toolkit never names the packages that hold them. The tables are read the
  first time any name is looked up; a declared name is known (kind,
  description, requirements, model group) without importing its class,
  which is imported when a predictor is first created (or a capability
  the declaration leaves to the class, ``stochastic`` or ``cost``, is asked for);
- entry points of installed packages, in the group ``traj_toolkit.predictors``
  (``name = "package.module:Class"``), one per name, loaded lazily: a name is
  imported the first time it is asked for, and listing every predictor
  (:func:`registered_predictors`) loads them all;
- composite names ``<name>+scale`` and ``<name>+conformal``, parsed here
  and built the first time they are asked for from the recalibration
  wrappers of :mod:`toolkit.predictors.recalibration` around ``<name>``.

A name is registered once: the decorator refuses a name already registered,
declared by a table or by an entry point (unless it registers the very object
that entry point names, as a module registering itself does), and two
declarations of one name (tables or entry points) refuse to load.

Each registration reads the predictor's capabilities once
(:class:`~toolkit.predictors.base.Capabilities`) into its
:class:`PredictorInfo`.

Threads: a lock guards the table (and one, in :mod:`toolkit.predictors.installed`,
the declared names read from the installed packages).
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
from pathlib import Path
from typing import TYPE_CHECKING, Any

from toolkit.errors import ConfigError, RegistryError, did_you_mean
from toolkit.names import check_name
from toolkit.plugin_code import record_loaded
from toolkit.predictors.declaration import PredictorDeclaration, PredictorVariant
from toolkit.predictors.installed import ENTRY_POINT_GROUP, TABLE_GROUP, Declared, declarations, declared_sources

if TYPE_CHECKING:  # imported where used: listing the declared predictors needs neither numpy nor a predictor
    from toolkit.predictors.base import Capabilities
    from toolkit.predictors.recalibration import RecalibratedPredictor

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
    "TABLE_GROUP",
    "declarations",
]

log = logging.getLogger(__name__)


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
    _capabilities : Capabilities, optional
        Read from the factory when it was registered; None for a declared
        predictor (:class:`~toolkit.predictors.base.PredictorDeclaration`),
        whose kind, requirements and model group come from the declaration
        and whose other capabilities (``stochastic``, ``cost``) are read
        from its class when first asked for (importing it).
    """

    name: str
    factory: Callable[..., Any]
    description: str
    source: str
    _capabilities: Capabilities | None = field(default=None, repr=False)

    @property
    def declaration(self) -> PredictorDeclaration | None:
        """The declaration it was registered from, if any."""
        return self.factory if isinstance(self.factory, PredictorDeclaration) else None

    @property
    def capabilities(self) -> Capabilities:
        """Every capability (see :class:`~toolkit.predictors.base.Capabilities`); a declared class is imported."""
        if self._capabilities is None:
            from toolkit.predictors.base import Capabilities

            object.__setattr__(self, "_capabilities", Capabilities.of(self.factory.variant()))
        return self._capabilities

    @property
    def probabilistic(self) -> bool:
        """Its forecasts carry a covariance or samples."""
        declared = self.declaration
        return declared.probabilistic if declared is not None else self.capabilities.probabilistic

    @property
    def stochastic(self) -> bool:
        """Its output depends on the seed (jobs repeat per seed)."""
        return self.capabilities.stochastic

    @property
    def model_group(self) -> str | None:
        """Predictors of one group share a trained model (and a worker process)."""
        declared = self.declaration
        return declared.model_group if declared is not None else self.capabilities.model_group

    @property
    def cost(self) -> float:
        """Relative cost of fitting per training window (orders jobs, longest first)."""
        return self.capabilities.cost

    def missing(self) -> str | None:
        """What it needs that is not installed (``"laplace-torch: pip install ..."``), or None."""
        declared = self.declaration
        return declared.missing() if declared is not None else self.capabilities.missing()


_LOCK = threading.RLock()
_REGISTRY: dict[str, PredictorInfo] = {}


def _declared_as(name: str) -> Declared | None:
    """Where ``name`` is declared, if anywhere.

    Raises
    ------
    RegistryError
        Several installed packages (tables or entry points) declare the name.
    """
    sources = declared_sources().get(name)
    if not sources:
        return None
    if len(sources) > 1:
        owners = ", ".join(source.owner() for source in sources)
        raise RegistryError(f"predictor name {name!r} is declared by several entry points: {owners}")
    return sources[0]


def _object_path(obj: Any) -> str | None:
    module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    return f"{module}:{qualname}" if module and qualname else None


def _source_of(obj: Any) -> str:
    if isinstance(obj, PredictorDeclaration):
        return obj.module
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
    declared_as: Declared | None = None,
    if_absent: bool = False,
    **capabilities: Any,
) -> PredictorInfo:
    """Add ``obj`` under ``name``; see :func:`register_predictor` for the rules.

    Parameters
    ----------
    declared_as : Declared, optional
        The entry point ``obj`` was loaded from (its module may have registered it already), or the
        table's declaration ``obj`` is.
    if_absent : bool
        Return the registered predictor instead of raising when the name is taken.
    **capabilities
        ``probabilistic``, ``stochastic``, ``model_group``, ``cost`` given at registration.
    """
    if not isinstance(name, str) or not name or name != name.strip():
        raise RegistryError(f"predictor names must be non-empty strings without surrounding spaces, got {name!r}")
    check_name("predictor name", name, error=RegistryError)
    declared = isinstance(obj, PredictorDeclaration)
    if not declared:
        from toolkit.predictors.base import Capabilities
    info = PredictorInfo(
        name=name,
        factory=obj,
        description=description or (obj.description if declared else _description_of(obj)) or name,
        source=source or _source_of(obj),
        _capabilities=None if declared else Capabilities.of(obj, **capabilities),
    )
    declared_sources()  # the tables' modules are read before the lock is taken (see the module docstring)
    with _LOCK:
        known = _REGISTRY.get(name)
        if known is not None:
            if if_absent or (declared_as is not None and known.factory is obj):
                return known
            raise RegistryError(f"predictor name {name!r} is already registered (by {known.source})")
        if declared_as is None:
            other = _declared_as(name)
            ep = other.entry_point if other is not None else None
            if other is not None and (other.declaration is not None
                                      or f"{ep.module}:{ep.attr}" != _object_path(obj)):
                raise RegistryError(
                    f"predictor name {name!r} is already registered (by the entry point {ep.value})"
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
        When the name is taken, by a registered predictor, a declaration or
        an entry point of an installed package.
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


def _load_declared(name: str, declared: Declared) -> PredictorInfo:
    """Register a declared name: a table's declaration as it is (nothing imported), an entry point's object."""
    if declared.declaration is not None:
        return _register(name, declared.declaration, declared_as=declared)
    ep = declared.entry_point
    try:
        obj = ep.load()
    except Exception as exc:  # noqa: BLE001 - report any failure of a package's module in one line
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise RegistryError(f"entry point {name!r} ({ep.value}) failed to load: {reason}") from None
    return _register(name, obj, declared_as=declared)


def loaded_predictors() -> dict[str, PredictorInfo]:
    """The predictors registered so far (plug-ins, entry points already loaded), sorted; nothing is imported."""
    with _LOCK:
        return dict(sorted(_REGISTRY.items()))


def registered_predictors() -> dict[str, PredictorInfo]:
    """Every registered predictor by name, sorted; every declared name is registered first (the entry points
    of single predictors are loaded, the classes of declarations are not imported)."""
    for name in declared_sources():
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
    declared = _declared_as(name)
    if declared is not None:
        return _load_declared(name, declared)
    base, method = split_recalibrated_name(name)
    if method != "none":
        register_recalibrated(name)
        with _LOCK:
            return _REGISTRY[name]
    infos = registered_predictors()
    if name in infos:
        return infos[name]
    hint = "" if declared_sources() else (
        f" (no entry points in the groups {TABLE_GROUP} and {ENTRY_POINT_GROUP}: is the package installed, "
        f"e.g. `pip install -e .`?)"
    )
    raise RegistryError(f"unknown predictor {name!r}{did_you_mean(name, infos)}; "
                        f"known: {', '.join(infos) or '(none)'}{hint}")


def accepted_params(factory: Callable[..., Any]) -> set[str] | None:
    """Names of the keyword arguments a factory accepts (``None``: any).

    A :class:`~toolkit.predictors.base.PredictorVariant` or a
    :class:`~toolkit.predictors.base.PredictorDeclaration` (whose class is
    imported) accepts its ``param_names()``; a
    :class:`~toolkit.predictors.base.BasePredictor` subclass its
    :meth:`~toolkit.predictors.base.BasePredictor.init_signature` without its
    variant parameters; any other callable its signature.
    """
    from toolkit.predictors.base import BasePredictor

    if isinstance(factory, (PredictorVariant, PredictorDeclaration)):
        return set(factory.param_names())
    if isinstance(factory, RecalibratedFactory):
        return factory.accepted_params()
    if inspect.isclass(factory) and factory.__init__ is object.__init__:
        return set()
    if inspect.isclass(factory) and issubclass(factory, BasePredictor):
        sig = factory.init_signature()
    else:
        sig = inspect.signature(factory.__init__ if inspect.isclass(factory) else factory)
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
    from toolkit.predictors.recalibration import RECALIBRATORS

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
        from toolkit.predictors.recalibration import RECALIBRATORS

        self.method = method
        self.wrapper: type[RecalibratedPredictor] = RECALIBRATORS[method]
        where = "" if self.wrapper.online else " on validation windows"
        self.description = f"{base.description} -- recalibrated by {self.wrapper.label}{where}"
        self.__doc__ = self.description
        self.probabilistic = True
        self.online = self.wrapper.online
        self.stochastic = base.stochastic
        self.model_group = base.model_group
        self.cost = base.cost
        self.quick_params = _budget(base.factory, "quick_params")
        self.tiny_params = _budget(base.factory, "tiny_params")
        self._own = set(self.wrapper.param_names()) - {"inner"}

    def accepted_params(self) -> set[str] | None:
        """The wrapper's own parameters and those of the base predictor (``None``: any)."""
        inner = accepted_params(get_predictor(self.base).factory)
        return None if inner is None else self._own | inner

    def default_of(self, param: str) -> Any:
        """The default of one of the wrapper's own parameters (``inspect.Parameter.empty`` for others)."""
        parameter = inspect.signature(self.wrapper).parameters.get(param)
        return inspect.Parameter.empty if parameter is None or param not in self._own else parameter.default

    def __call__(self, **params: Any) -> RecalibratedPredictor:
        inner = create_predictor(self.base, overrides={k: v for k, v in params.items() if k not in self._own})
        wrapper = self.wrapper(inner=inner, **{k: v for k, v in params.items() if k in self._own})
        wrapper.name = f"{self.base}+{self.method}"
        return wrapper

    def check_stream(self, test: Any, **params: Any) -> None:
        """Refuse, before any predictor is built or fitted, what an online wrapper could not run on.

        The wrapper's own parameters among ``params`` (``gamma``, ``window``,
        ...) and the test windows ``test`` (with their futures) go to its
        ``check_stream``, without making the inner predictor; offline
        wrappers check nothing here.

        Raises
        ------
        ConfigError
            One line naming the predictor and the culprit: a learning rate
            outside ``(0, 1)``, a window of known scores too small, or a
            stream on which no truth arrives before the last forecast.
        """
        if not self.online or not callable(getattr(self.wrapper, "check_stream", None)):
            return
        name = f"{self.base}+{self.method}"
        wrapper = self.wrapper(inner=None, **{k: v for k, v in params.items() if k in self._own})
        wrapper.name = name
        try:
            wrapper.check_stream(test)
        except ConfigError as exc:
            text = str(exc)
            raise ConfigError(text if text.startswith(f"{name}:") else f"{name}: {text}") from None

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
    from toolkit.predictors.recalibration import RECALIBRATORS

    if method not in RECALIBRATORS:
        raise ConfigError(f"unknown recalibration {method!r}; known: {', '.join(RECALIBRATORS)}")
    info = get_predictor(base_name)
    if not info.probabilistic:
        raise ConfigError(f"{base_name}+{method}: predictor {base_name!r} is deterministic: there is no uncertainty "
                          f"to recalibrate (+{method} needs a forecast with a covariance or samples)")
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
    before = set(sys.modules)
    try:
        return _load_plugin(spec, path)
    finally:  # the local modules it loaded enter its job keys (toolkit.plugin_code)
        record_loaded(spec, set(sys.modules) - before)


def _load_plugin(spec: str, path: Path) -> str:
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
