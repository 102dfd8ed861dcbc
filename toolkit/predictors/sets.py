"""Named sets of predictors: what ``--predictors paper`` or ``--predictors core,mine`` stand for.

The sets are data, defined once in :data:`toolkit.choices.PREDICTOR_SETS`
(so that the command line can list them without importing anything heavy)
and re-exported here, with the two functions that read them:

- :func:`expand_sets` replaces every set name of a list by its members
  (pure: no registry is read);
- :func:`resolve_predictors` turns a list of names and sets into registered
  predictor names, checking each; ``all`` (or an empty list) is every
  registered predictor whose packages are installed, plug-ins included.

A list may mix sets and names (``paper,stand-still``); members repeated by
two sets run once, in the order first named.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from toolkit.choices import DEFAULT_PREDICTOR_SET, EVERY_PREDICTOR, PREDICTOR_SETS
from toolkit.errors import RegistryError, did_you_mean
from toolkit.predictors.registry import (
    get_predictor,
    installed_predictors,
    registered_predictors,
    split_recalibrated_name,
)

__all__ = ["PREDICTOR_SETS", "EVERY_PREDICTOR", "DEFAULT_PREDICTOR_SET", "set_names", "set_members",
           "expand_sets", "resolve_predictors"]


def set_names() -> list[str]:
    """Every set name ``--predictors`` takes, ``all`` last."""
    return [*PREDICTOR_SETS, EVERY_PREDICTOR]


def set_members(name: str) -> tuple[str, ...]:
    """The members of a named set (not ``all``, whose members are the registry's)."""
    return PREDICTOR_SETS[name][1]


def expand_sets(names: Iterable[str], every: Sequence[str] | None = None) -> list[str]:
    """``names`` with each set name replaced by its members, deduplicated in order.

    Parameters
    ----------
    names : iterable of str
        Predictor names and set names.
    every : sequence of str, optional
        What ``all`` stands for; ``None`` keeps ``all`` as it is.
    """
    out: list[str] = []
    for name in names:
        if name in PREDICTOR_SETS:
            out.extend(set_members(name))
        elif name == EVERY_PREDICTOR and every is not None:
            out.extend(every)
        else:
            out.append(name)
    return list(dict.fromkeys(out))


def _check_known(name: str) -> None:
    """Raise a one-line :class:`RegistryError` for a name that is neither a predictor nor a set, naming the
    closest of both."""
    base = split_recalibrated_name(name)[0]
    try:
        get_predictor(base)
    except RegistryError:
        known = list(registered_predictors())
        if base in known:
            raise  # a known name whose entry point failed: its own message says why
        raise RegistryError(
            f"unknown predictor or set {name!r}{did_you_mean(name, [*known, *set_names()])}; sets: "
            f"{', '.join(set_names())}; 'python cli.py predictors' lists every name"
        ) from None


def resolve_predictors(names: Iterable[str]) -> list[str]:
    """Registered predictor names from names and sets (call it after the plug-ins are loaded).

    Parameters
    ----------
    names : iterable of str
        Predictor names (``<name>+<method>`` for recalibrated ones), set names
        (:data:`PREDICTOR_SETS`) and ``all``; empty means ``all``.

    Returns
    -------
    list of str
        Deduplicated, in the order first named. A set (``all`` too) leaves
        out, with a warning line, its members whose optional packages are
        missing; a name given explicitly is kept (and refused in one line
        when its jobs are planned, naming the package).

    Raises
    ------
    RegistryError
        A name that is neither a registered predictor nor a set (the closest
        of both is named).
    """
    names = list(names) or [EVERY_PREDICTOR]
    out: list[str] = []
    for name in names:
        if name == EVERY_PREDICTOR:
            out.extend(installed_predictors(list(registered_predictors())))
        elif name in PREDICTOR_SETS:
            out.extend(installed_predictors(list(set_members(name))))
        else:
            _check_known(name)
            out.append(name)
    return list(dict.fromkeys(out))
