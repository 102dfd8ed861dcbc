"""What declares a predictor without importing it: :class:`PredictorDeclaration` and class paths.

Nothing here imports numpy or a predictor: listing the declared predictors
(``cli.py predictors``) reads the declaration tables through this module
alone; :mod:`toolkit.predictors.base` re-exports its names.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from toolkit.errors import ConfigError, RegistryError

__all__ = ["PredictorVariant", "PredictorDeclaration", "missing_requirement", "class_path", "import_class"]


def missing_requirement(requires: Mapping[str, str]) -> str | None:
    """The hint of the first module of ``requires`` (module -> hint) that is not installed; found, not imported."""
    for module, hint in requires.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            return hint
    return None


# ------------------------------------------------------------ class paths
def class_path(cls: type) -> str:
    """``"module:QualName"`` of a class, as written in ``predictor.json``."""
    return f"{cls.__module__}:{cls.__qualname__}"


def import_class(path: str) -> Any:
    """The class named by :func:`class_path` (its module is imported).

    Raises
    ------
    ConfigError
        The module or the class is not found (the message names the path).
    """
    module, _, qualname = path.partition(":")
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"cannot import the predictor class {path!r}: {exc}") from None
    return obj


@dataclass(frozen=True, eq=False)
class PredictorVariant:
    """A registered configuration of a predictor class: the class with other defaults.

    Calling it creates ``cls(**defaults, **params)``; it accepts the
    hyper-parameters of :meth:`param_names`, i.e. the class's without its
    :attr:`~toolkit.predictors.base.BasePredictor.variant_params` and without those this variant
    ignores.

    Parameters
    ----------
    cls : type
        A :class:`~toolkit.predictors.base.BasePredictor` subclass.
    defaults : mapping
        Constructor arguments fixed or changed by the variant (e.g. ``{"mc": True}``).
    description : str
        One line for ``traj predictors``.
    probabilistic, stochastic, model_group, cost, requires : optional
        Capabilities of the variant (see :class:`Capabilities`); None takes the class's.

    Raises
    ------
    ConfigError
        ``defaults`` names a parameter the class does not have.
    """

    cls: type  # a BasePredictor subclass
    defaults: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    probabilistic: bool | None = None
    stochastic: bool | None = None
    model_group: str | None = None
    cost: str | float | None = None
    requires: Mapping[str, str] | None = None

    def __post_init__(self) -> None:
        defaults = dict(self.defaults)
        unknown = sorted(set(defaults) - {p.name for p in self.cls._init_parameters()})
        if unknown:
            raise ConfigError(f"variant of {self.cls.__name__}: unknown parameter(s) {', '.join(unknown)}")
        object.__setattr__(self, "defaults", defaults)
        for tag in ("probabilistic", "stochastic", "model_group", "cost", "requires"):
            if getattr(self, tag) is None:
                object.__setattr__(self, tag, getattr(self.cls, tag, None))

    @property
    def quick_params(self) -> dict[str, Any]:
        """The class's ``quick_params``."""
        return dict(self.cls.quick_params)

    @property
    def tiny_params(self) -> dict[str, Any]:
        """The class's ``tiny_params``."""
        return dict(self.cls.tiny_params)

    def settings(self) -> dict[str, Any]:
        """The variant parameters this variant sets (e.g. ``{"mc": True}``)."""
        return {k: v for k, v in self.defaults.items() if k in self.cls.variant_params}

    def param_names(self) -> list[str]:
        """The hyper-parameters of the predictors this variant makes (and accepts)."""
        return self.cls.param_names(**self.settings())

    def __call__(self, **params: Any) -> Any:
        """A new predictor of this variant.

        Raises
        ------
        TypeError
            A parameter the variant does not take (as for any function).
        """
        unknown = sorted(set(params) - set(self.param_names()))
        if unknown:
            raise TypeError(f"{self.cls.__name__} with {self.settings()} takes no parameter(s) {', '.join(unknown)}")
        return self.cls(**{**self.defaults, **params})


@dataclass(frozen=True, eq=False)
class PredictorDeclaration:
    """A registered predictor declared as data: its name, its class by path, its variant and what a listing shows.

    A package declares its predictors as a sequence of these, the object of
    one entry point of the group ``traj_toolkit.predictor_tables`` (see
    :mod:`toolkit.predictors.registry`). The registry learns every name, its
    kind, description, requirements and model group from the declaration,
    without importing the predictor's module; calling the declaration imports
    the class (once) and creates a predictor of the variant, as a
    :class:`PredictorVariant` of the class does.

    Parameters
    ----------
    name : str
        The registered name.
    target : str
        The class, ``"module:QualName"`` (as :func:`class_path` writes it).
    description : str
        One line for ``traj predictors``.
    probabilistic : bool
        Its forecasts carry a covariance or samples.
    defaults : mapping
        Constructor arguments fixed or changed by the variant (e.g. ``{"mc": True}``).
    model_group : str or None
        Names of one group share a trained model (None: no sharing).
    requires : mapping
        Optional modules it needs, module -> what to tell a user without it (see :class:`Capabilities`).
    stochastic, cost : optional
        Capabilities (see :class:`Capabilities`); None: the class's (read when it is imported).

    Raises
    ------
    RegistryError
        An empty name, a target that is not ``module:QualName``, or a kind that is not a bool.
    """

    name: str
    target: str
    description: str
    probabilistic: bool
    defaults: Mapping[str, Any] = field(default_factory=dict)
    model_group: str | None = None
    requires: Mapping[str, str] = field(default_factory=dict)
    stochastic: bool | None = None
    cost: str | float | None = None
    _variant: PredictorVariant | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or self.name != self.name.strip():
            raise RegistryError(f"declared predictor names must be non-empty strings without surrounding spaces, "
                                f"got {self.name!r}")
        module, sep, qualname = str(self.target).partition(":")
        if not (module and sep and qualname):
            raise RegistryError(f"declared predictor {self.name!r}: target must be 'module:QualName', "
                                f"got {self.target!r}")
        if not isinstance(self.probabilistic, bool):
            raise RegistryError(f"declared predictor {self.name!r}: probabilistic must be True or False, "
                                f"got {self.probabilistic!r}")
        object.__setattr__(self, "defaults", dict(self.defaults))
        object.__setattr__(self, "requires", dict(self.requires))

    @property
    def module(self) -> str:
        """The module of the class (not imported by this property)."""
        return self.target.partition(":")[0]

    def missing(self) -> str | None:
        """What to tell the user about the first required module that is not installed (None: all are)."""
        return missing_requirement(self.requires)

    def variant(self) -> PredictorVariant:
        """The :class:`PredictorVariant` this declares; its class is imported on the first call.

        Raises
        ------
        ConfigError
            The class cannot be imported (the message names the path), or
            ``defaults`` names a parameter it does not have.
        """
        if self._variant is None:
            variant = PredictorVariant(
                import_class(self.target), self.defaults, description=self.description,
                probabilistic=self.probabilistic, stochastic=self.stochastic, model_group=self.model_group,
                cost=self.cost, requires=self.requires,
            )
            object.__setattr__(self, "_variant", variant)
        return self._variant

    @property
    def cls(self) -> type:
        """The class (imported)."""
        return self.variant().cls

    @property
    def quick_params(self) -> dict[str, Any]:
        """The class's ``quick_params``."""
        return self.variant().quick_params

    @property
    def tiny_params(self) -> dict[str, Any]:
        """The class's ``tiny_params``."""
        return self.variant().tiny_params

    def param_names(self) -> list[str]:
        """The hyper-parameters of the predictors it makes (and accepts)."""
        return self.variant().param_names()

    def __call__(self, **params: Any) -> Any:
        """A new predictor of the declared variant (see :meth:`PredictorVariant.__call__`)."""
        return self.variant()(**params)
