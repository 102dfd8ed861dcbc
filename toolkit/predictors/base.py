"""The predictor interface, its declared capabilities, and the base class of the toolkit's conventions.

A predictor is any object with a ``name``, ``fit(train, val)`` returning
itself and ``predict(obs, horizon, *, seed)`` returning a
:class:`~toolkit.forecast.Forecast`. :class:`BasePredictor` supplies the
conventions of the toolkit: ``__init__`` only stores hyper-parameters,
fitted state ends in ``_``, ``get_params`` reads the signature, and
``save``/``load`` round-trip the fitted state without pickle.

Capabilities
    Every predictor (class or factory) declares three tags as attributes,
    read once when it is registered (:meth:`Capabilities.of`):
    ``probabilistic``, ``stochastic``, ``model_group`` and ``cost``. What they mean
    and their defaults for plug-ins that do not declare them are listed
    in :class:`Capabilities`.

Variants
    A :class:`PredictorVariant` is a registered configuration of a class:
    the class with other defaults (e.g. the MC-dropout networks are their
    architecture's class with ``mc=True``). Constructor parameters that
    select a variant are named in :attr:`BasePredictor.variant_params`; they
    are not hyper-parameters of a result row (the registered name tells them).
    A :class:`PredictorDeclaration` declares a registered name as data (the
    class by its path, the variant, the kind and description a listing
    shows), so that names are known without importing any predictor.

Persistence
    :meth:`BasePredictor.save` writes ``predictor.json``, whose header
    (``name``, ``class``, ``params``, ``fitted``) is written and read here
    only; a subclass adds its fitted state through :meth:`~BasePredictor._save_state`
    and :meth:`~BasePredictor._load_state` (files of its own, such as network
    weights, go in the same directory).
"""

from __future__ import annotations

import inspect
import io
import json
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from toolkit._io import atomic_write_bytes, atomic_write_text, to_jsonable
from toolkit.errors import ConfigError, NotFittedError, PredictorError, RegistryError
from toolkit.forecast import Forecast
from toolkit.predictors.declaration import (
    PredictorDeclaration,
    PredictorVariant,
    class_path,
    import_class,
    missing_requirement,
)
from toolkit.windows import Windows

__all__ = [
    "Predictor",
    "Capabilities",
    "COST_HINTS",
    "BasePredictor",
    "PredictorVariant",
    "PredictorDeclaration",
    "PREDICTOR_FILE",
    "HEADER_KEYS",
    "check_forecast",
    "missing_requirement",
    "class_path",
    "import_class",
]

#: The file :meth:`BasePredictor.save` writes in its directory.
PREDICTOR_FILE = "predictor.json"
#: Keys of ``predictor.json`` owned by :class:`BasePredictor`; a subclass's state uses other keys.
HEADER_KEYS = ("name", "class", "params", "fitted")
_STATE_ARRAYS = "state.npz"


@runtime_checkable
class Predictor(Protocol):
    """What the evaluator needs of a forecaster."""

    name: str

    def fit(self, train: Windows, val: Windows | None = None) -> Predictor:
        """Learn from training windows (with their futures); return ``self``."""
        ...

    def predict(self, obs: Windows, horizon: int, *, seed: int = 0) -> Forecast:
        """Forecast ``horizon`` steps for each window of ``obs`` (its future hidden)."""
        ...


# ------------------------------------------------------------ capabilities
#: Named cost hints and their weights: relative cost of fitting on one training window.
COST_HINTS = {"light": 1.0, "medium": 10.0, "heavy": 100.0}


def _cost_weight(cost: Any, owner: str) -> float:
    """The weight of a cost hint: a name of :data:`COST_HINTS` or a positive number."""
    if isinstance(cost, str) and cost in COST_HINTS:
        return COST_HINTS[cost]
    if isinstance(cost, (int, float)) and not isinstance(cost, bool) and 0 < float(cost) < float("inf"):
        return float(cost)
    raise RegistryError(f"{owner}: cost must be one of {', '.join(COST_HINTS)} or a positive number, got {cost!r}")


@dataclass(frozen=True)
class Capabilities:
    """The tags a predictor declares about itself, read once when it is registered.

    A class (or a factory) declares them as attributes; a plug-in that does
    not declare a tag gets the default below, which is also the value of
    :class:`BasePredictor`.

    Parameters
    ----------
    probabilistic : bool
        Its forecasts carry a covariance or samples (default True; a plain
        class without the tag is assumed probabilistic, and the conformance
        suite tells it otherwise). Only probabilistic predictors get
        ``<name>+scale`` / ``<name>+conformal`` copies under ``--recalibrate``.
    stochastic : bool
        Its output depends on the seed (of ``fit`` or of ``predict``), so
        jobs repeat per seed of ``--seeds`` (default True: repeating a
        deterministic predictor wastes time, merging seeds of a stochastic
        one would be wrong). Under the seeded ``random`` protocol every
        predictor repeats anyway.
    model_group : str or None
        Predictors of one group share a trained model (e.g. the
        deterministic and the MC variant of a network); their jobs on one
        dataset and seed run in one worker process so that the second finds
        the model in memory (default None: no sharing).
    cost : float
        How costly fitting is per training window, a weight: declared as
        ``"light"`` (1: constant velocity, Kalman filters), ``"medium"`` (10:
        Gaussian processes, fitted social forces; the default of plug-ins
        that do not say) or ``"heavy"`` (100: networks, ensembles), or as a
        positive number. The runner starts the costliest jobs first
        (:mod:`toolkit.runs.schedule`); results never depend on it.
    requires : tuple of (str, str)
        Optional packages it needs: pairs of a module to import and what to
        tell a user without it (``"laplace-torch: pip install ..."``);
        declared as a mapping ``requires = {"laplace": "laplace-torch: ..."}``
        (default none). A predictor whose module is missing is listed with
        that text, left out of a default grid, and refused by name in one line.
    """

    probabilistic: bool = True
    stochastic: bool = True
    model_group: str | None = None
    cost: float = COST_HINTS["medium"]
    requires: tuple[tuple[str, str], ...] = ()

    def missing(self) -> str | None:
        """What to tell the user about the first required module that is not installed (None: all are)."""
        return missing_requirement(dict(self.requires))

    @classmethod
    def of(
        cls,
        obj: Any,
        *,
        probabilistic: bool | None = None,
        stochastic: bool | None = None,
        model_group: str | None = None,
        cost: str | float | None = None,
    ) -> Capabilities:
        """The capabilities ``obj`` declares; arguments that are not None take precedence.

        Parameters
        ----------
        obj : class or callable
            A predictor class, a :class:`PredictorVariant` or a factory.
        probabilistic, stochastic, model_group, cost : optional
            Given at registration (``register_predictor(..., probabilistic=...)``).

        Raises
        ------
        RegistryError
            ``model_group`` is neither a non-empty string nor None, or
            ``cost`` is neither a name of :data:`COST_HINTS` nor a positive number.
        """
        defaults = cls()
        requires = getattr(obj, "requires", None) or {}
        if not (isinstance(requires, Mapping) and all(isinstance(k, str) and isinstance(v, str)
                                                      for k, v in requires.items())):
            raise RegistryError(f"{getattr(obj, '__name__', type(obj).__name__)}: requires must map module names "
                                f"to install hints, got {requires!r}")
        prob = getattr(obj, "probabilistic", defaults.probabilistic) if probabilistic is None else probabilistic
        stoch = getattr(obj, "stochastic", defaults.stochastic) if stochastic is None else stochastic
        group = getattr(obj, "model_group", defaults.model_group) if model_group is None else model_group
        if group is not None and not (isinstance(group, str) and group):
            raise RegistryError(
                f"{getattr(obj, '__name__', type(obj).__name__)}: model_group must be a non-empty string or None, "
                f"got {group!r}"
            )
        hint = getattr(obj, "cost", None) if cost is None else cost
        hint = "medium" if hint is None else hint
        weight = _cost_weight(hint, getattr(obj, "__name__", type(obj).__name__))
        return cls(probabilistic=bool(prob), stochastic=bool(stoch), model_group=group, cost=weight,
                   requires=tuple(sorted(requires.items())))


# ------------------------------------------------------------ base class
class BasePredictor:
    """Base class with the toolkit's conventions.

    Subclasses implement ``_fit`` and ``_predict``, store their
    hyper-parameters in ``__init__`` (and nothing else), and declare the
    class attributes below. Fitted state lives in attributes ending with
    ``_``; numbers, strings, lists and arrays among them are saved as they
    are, other state needs :meth:`_get_state`/:meth:`_set_state` (in memory)
    or :meth:`_save_state`/:meth:`_load_state` (files of its own).

    Attributes
    ----------
    name : str
        Set by the registry when the predictor is created by name.
    description : str
        One line for ``traj predictors``; the registry falls back to the
        first line of the docstring.
    probabilistic, stochastic, model_group, cost
        Declared capabilities, see :class:`Capabilities` (defaults True,
        True, None, ``"medium"``).
    variant_params : tuple of str
        Constructor parameters that select a registered variant (see
        :class:`PredictorVariant`): written by :meth:`save`, left out of
        :meth:`get_params` and of the parameters a registered name accepts.
    runtime_params : tuple of str
        Constructor parameters that choose how the computation runs rather
        than what it is (a network's ``device``, compiling): accepted like
        any hyper-parameter (by a registered name, overrides,
        :meth:`set_params`), but left out of :meth:`get_params`, so that
        result rows and saved predictors do not list them (a predictor may
        still key what it caches by one that can change its numbers).
    quick_params : dict
        Hyper-parameters applied under ``--quick`` (small budgets).
    tiny_params : dict
        Hyper-parameters applied on top of ``quick_params`` by the
        conformance suite and unit tests (tiny budgets, seconds at most).
    """

    name: str = "unnamed"
    description: str = ""
    probabilistic: bool = Capabilities.probabilistic
    stochastic: bool = Capabilities.stochastic
    model_group: str | None = Capabilities.model_group
    cost: str | float = "medium"
    requires: Mapping[str, str] = {}
    variant_params: tuple[str, ...] = ()
    runtime_params: tuple[str, ...] = ()
    quick_params: dict[str, Any] = {}
    tiny_params: dict[str, Any] = {}

    # ------------------------------------------------------------ parameters
    @classmethod
    def init_signature(cls) -> inspect.Signature:
        """The constructor's signature, read by :meth:`param_names`: that of ``__init__``.

        A base class whose subclasses pass ``**common`` keyword arguments on
        to it (the networks) returns the composed signature instead.
        """
        return inspect.signature(cls.__init__)

    @classmethod
    def _init_parameters(cls) -> list[inspect.Parameter]:
        """Named parameters of :meth:`init_signature` (``self``, ``*args`` and ``**kwargs`` left out)."""
        sig = cls.init_signature()
        return [
            p for p in sig.parameters.values()
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]

    @classmethod
    def param_names(cls, **variant: Any) -> list[str]:
        """Names of the hyper-parameters, read from the ``__init__`` signature.

        Parameters
        ----------
        **variant
            Values of :attr:`variant_params` (missing ones take their
            defaults). The variant parameters themselves are left out, and so
            are those :meth:`_unused_params` names for these values.
        """
        params = cls._init_parameters()
        settings = {p.name: p.default for p in params if p.name in cls.variant_params and p.default is not p.empty}
        settings.update(variant)
        unused = set(cls.variant_params) | set(cls._unused_params(settings))
        return [p.name for p in params if p.name not in unused]

    @classmethod
    def _unused_params(cls, variant: Mapping[str, Any]) -> Collection[str]:
        """Constructor parameters a variant ignores (e.g. MC-only ones of a deterministic variant); default none."""
        return ()

    def variant_settings(self) -> dict[str, Any]:
        """Values of this predictor's :attr:`variant_params`."""
        return {k: getattr(self, k) for k in self.variant_params}

    def get_params(self) -> dict[str, Any]:
        """Hyper-parameters, read from the ``__init__`` signature (see :meth:`param_names`), runtime ones aside."""
        return {k: getattr(self, k) for k in self.param_names(**self.variant_settings())
                if k not in self.runtime_params}

    def set_params(self, **params: Any) -> BasePredictor:
        """Change hyper-parameters; unknown names raise ``ConfigError``."""
        valid = set(self.param_names(**self.variant_settings()))
        for k, v in params.items():
            if k not in valid:
                raise ConfigError(f"{self.name}: unknown parameter {k!r}; known: {', '.join(sorted(valid))}")
            setattr(self, k, v)
        return self

    def model_cache_key(self, train: Windows, val: Windows | None = None) -> str | None:
        """The key under which the model that ``fit(train, val)`` makes is cached, known before fitting; or ``None``.

        Predictors that cache trained models (the networks) return their
        model cache key, and the forecast cache
        (:mod:`toolkit.scoring.forecast_cache`) keys on it; the default, for
        predictors without a model cache, is ``None``.
        """
        return None

    def describe_fit(self) -> dict[str, Any]:
        """Fitted values worth recording in a result row (e.g. learned noise); JSON-able."""
        return {}

    # --------------------------------------------------------------- fitting
    def fit(self, train: Windows, val: Windows | None = None) -> BasePredictor:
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
    def save(self, directory: str | Path) -> Path:
        """Write ``predictor.json`` (header and state, JSON) and the state's own files; no pickle.

        The header holds ``name``, ``class`` (``module:QualName``), ``params``
        (:meth:`_init_params`) and ``fitted``; the keys returned by
        :meth:`_save_state` sit beside them.

        Returns
        -------
        Path
            The directory.

        Raises
        ------
        PredictorError
            :meth:`_save_state` returned a header key.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = self._save_state(directory)
        clash = sorted(set(state) & set(HEADER_KEYS))
        if clash:
            raise PredictorError(f"{self.name}: _save_state returned the header key(s) {', '.join(clash)}")
        header = {
            "name": self.name,
            "class": class_path(type(self)),
            "params": to_jsonable(self._init_params()),
            "fitted": bool(getattr(self, "fitted_", False)),
        }
        atomic_write_text(directory / PREDICTOR_FILE, json.dumps({**header, **to_jsonable(state)}, indent=2))
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> BasePredictor:
        """Rebuild a predictor written by :meth:`save`: ``cls(**params)``, then its state.

        Raises
        ------
        ConfigError
            The directory holds no ``predictor.json``, or one that does not parse.
        """
        directory = Path(directory)
        path = directory / PREDICTOR_FILE
        try:
            meta = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read the saved predictor {path}: {exc}") from None
        if not isinstance(meta, dict) or not isinstance(meta.get("params"), dict):
            raise ConfigError(f"{path} is not a saved predictor (no params)")
        obj = cls(**meta["params"])
        obj.name = meta.get("name", cls.name)
        obj._load_state(directory, {k: v for k, v in meta.items() if k not in HEADER_KEYS})
        if meta.get("fitted"):
            obj.fitted_ = True
        return obj

    def _init_params(self) -> dict[str, Any]:
        """Constructor arguments that rebuild this predictor (the header's ``params``).

        Default: :meth:`variant_settings` and :meth:`get_params`.
        """
        return {**self.variant_settings(), **self.get_params()}

    def _save_state(self, directory: Path) -> dict[str, Any]:
        """Write the fitted state; return the JSON-able part to store in ``predictor.json``.

        Called by :meth:`save` whether fitted or not. Default: the state of
        :meth:`_get_state`, arrays in ``state.npz``, the rest under
        ``"state"``. Override to write files of your own into ``directory``.
        """
        state = self._get_state()
        arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write_bytes(directory / _STATE_ARRAYS, buf.getvalue())
        return {"state": {k: to_jsonable(v) for k, v in state.items() if k not in arrays}}

    def _load_state(self, directory: Path, state: dict[str, Any]) -> None:
        """Restore what :meth:`_save_state` wrote; ``state`` holds its keys of ``predictor.json``."""
        values: dict[str, Any] = {}
        arrays = directory / _STATE_ARRAYS
        if arrays.exists():
            with np.load(arrays, allow_pickle=False) as npz:
                values = {k: npz[k] for k in npz.files}
        values.update(state.get("state", {}))
        self._set_state(values)

    def _get_state(self) -> dict[str, Any]:
        """Fitted state: attributes ending with ``_`` (numbers, strings, lists, arrays), ``fitted_`` aside."""
        return {
            k: v for k, v in vars(self).items()
            if k.endswith("_") and not k.startswith("_") and k != "fitted_"
        }

    def _set_state(self, state: dict[str, Any]) -> None:
        """Set the attributes of :meth:`_get_state` back."""
        for k, v in state.items():
            setattr(self, k, v)

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"


def check_forecast(forecast: Any, n: int, horizon: int, name: str) -> Forecast:
    """Check a predictor's output; raise :class:`PredictorError` naming the predictor.

    Parameters
    ----------
    forecast : object
        What ``predict`` returned.
    n, horizon : int
        Expected windows and steps.
    name : str
        Predictor name for the message.
    """
    if not isinstance(forecast, Forecast):
        raise PredictorError(f"predictor {name!r} returned {type(forecast).__name__}, not a Forecast")
    if forecast.mean.shape != (n, horizon, 2):
        raise PredictorError(
            f"predictor {name!r} returned mean of shape {forecast.mean.shape}, expected ({n}, {horizon}, 2)"
        )
    try:
        forecast.check()
    except ValueError as exc:
        raise PredictorError(f"predictor {name!r} returned an invalid forecast: {exc}") from None
    return forecast
