"""What the installed packages declare: the predictor names of their entry points, read once per process.

Two entry-point groups declare predictors (see :mod:`toolkit.predictors.registry`):
:data:`TABLE_GROUP`, whose objects are tables of
:class:`~toolkit.predictors.declaration.PredictorDeclaration` (the toolkit's
own predictors are declared this way), and :data:`ENTRY_POINT_GROUP`, one
predictor class per entry point. Both are read in one pass over the
installed distributions' metadata, the first time a name is looked up; the
tables' light modules are imported, no predictor is.

This module imports neither the registry nor anything heavy, so that listing
the predictors (``cli.py predictors``) reads the declarations without the
registry's own import; the registry looks every declared name up here.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points

from toolkit.predictors.declaration import PredictorDeclaration

__all__ = ["ENTRY_POINT_GROUP", "TABLE_GROUP", "Declared", "declarations", "declared_sources", "single_entry_points"]

#: The registry's logger: a broken table is reported under the registry's name, wherever it was read from.
log = logging.getLogger("toolkit.predictors.registry")

#: Entry-point group of single predictors of installed packages (``name = "module:Class"``).
ENTRY_POINT_GROUP = "traj_toolkit.predictors"
#: Entry-point group of declaration tables (sequences of ``PredictorDeclaration``), the toolkit's own included.
TABLE_GROUP = "traj_toolkit.predictor_tables"

_LOCK = threading.Lock()


@dataclass(frozen=True)
class Declared:
    """Where a name is declared: an entry point of one predictor, or a declaration of a table's entry point."""

    entry_point: EntryPoint
    declaration: PredictorDeclaration | None = None

    def owner(self) -> str:
        dist = self.entry_point.dist.name if self.entry_point.dist else "?"
        return f"{self.entry_point.value} ({dist})"


@dataclass(frozen=True)
class _Installed:
    """One reading of the installed packages' metadata and tables."""

    sources: dict[str, tuple[Declared, ...]]
    singles: tuple[EntryPoint, ...]


#: The installed declarations, read once (None: not yet).
_DECLARED: _Installed | None = None


def _table(ep: EntryPoint) -> tuple[PredictorDeclaration, ...]:
    """The declarations of a table's entry point (its light module is imported); a broken table is skipped."""
    try:
        table = tuple(ep.load())
    except Exception as exc:  # noqa: BLE001 - report any failure of a package's module in one line
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        log.warning("predictor table %s failed to load: %s", ep.value, reason)
        return ()
    if not all(isinstance(d, PredictorDeclaration) for d in table):
        log.warning("predictor table %s is not a sequence of PredictorDeclaration; left out", ep.value)
        return ()
    return table


def _installed() -> _Installed:
    global _DECLARED
    with _LOCK:
        if _DECLARED is not None:
            return _DECLARED
    every = entry_points()  # one pass over the distributions for both groups
    singles = tuple(every.select(group=ENTRY_POINT_GROUP))
    table: dict[str, list[Declared]] = {}
    for ep in singles:
        same = table.setdefault(ep.name, [])
        if all(other.entry_point.value != ep.value for other in same):
            same.append(Declared(ep))
    tables: dict[str, EntryPoint] = {}
    for ep in every.select(group=TABLE_GROUP):
        tables.setdefault(ep.value, ep)  # one package seen twice on the path declares its table once
    # the tables' modules are imported outside the lock (see the registry's docstring)
    for ep in tables.values():
        for declaration in _table(ep):
            table.setdefault(declaration.name, []).append(Declared(ep, declaration))
    with _LOCK:
        if _DECLARED is None:
            _DECLARED = _Installed({name: tuple(sources) for name, sources in table.items()}, singles)
        return _DECLARED


def declared_sources() -> dict[str, tuple[Declared, ...]]:
    """Every declared name and where: entry points of :data:`ENTRY_POINT_GROUP` (metadata only: nothing is
    imported) and the declarations of the tables of :data:`TABLE_GROUP` (their light modules are imported).
    Several sources of one name are a conflict the registry refuses."""
    return _installed().sources


def single_entry_points() -> tuple[EntryPoint, ...]:
    """The entry points of :data:`ENTRY_POINT_GROUP`, as the metadata lists them (none loaded)."""
    return _installed().singles


def declarations() -> dict[str, PredictorDeclaration]:
    """The declarations of every table of :data:`TABLE_GROUP` by name, sorted (no predictor is imported); a name
    declared twice is left out (the registry refuses it when asked for)."""
    return dict(sorted((name, sources[0].declaration) for name, sources in declared_sources().items()
                       if len(sources) == 1 and sources[0].declaration is not None))
