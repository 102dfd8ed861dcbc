"""What the declared predictors are, read from their declarations without importing any predictor.

Listing the predictors must not import torch (seconds) nor scikit-learn: the
names, kinds (probabilistic or not), one-line descriptions and requirements
come from the declaration tables of the installed packages
(:class:`~toolkit.predictors.base.PredictorDeclaration`, in modules that
import nothing heavy; the toolkit's own are ``bayes.variants`` and
``baselines.declarations``). Whether a required module is installed is
looked up (found, not imported), so a listing says what is missing. A
package's single entry point (``name = "module:Class"``) that has not been
loaded in this process is listed by name with an unknown kind: only its
import would tell more.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from toolkit.predictors.installed import declarations, single_entry_points

__all__ = ["DeclaredPredictor", "declared_predictors", "predictor_listing"]


@dataclass(frozen=True)
class DeclaredPredictor:
    """A declared predictor, as known without importing it.

    Attributes
    ----------
    name : str
    target : str
        ``module:QualName`` of its class, or ``module:attribute`` of its entry point.
    probabilistic : bool or None
        ``None`` when not declared (an entry point not loaded yet).
    description : str
    needs : str or None
        What it requires that is not installed (``"laplace-torch: pip install ..."``), else None.
    """

    name: str
    target: str
    probabilistic: bool | None
    description: str
    needs: str | None = None


def declared_predictors() -> dict[str, DeclaredPredictor]:
    """The predictors of the tables of :data:`~toolkit.predictors.installed.TABLE_GROUP`, sorted by name.

    Nothing is imported but the tables' light modules.
    """
    return {name: DeclaredPredictor(name, d.target, d.probabilistic, d.description, d.missing())
            for name, d in declarations().items()}


def _single_entry_points() -> dict[str, DeclaredPredictor]:
    """Entry points of :data:`~toolkit.predictors.installed.ENTRY_POINT_GROUP` (metadata only)."""
    return {ep.name: DeclaredPredictor(ep.name, ep.value, None, "") for ep in single_entry_points()}


def predictor_listing() -> dict[str, DeclaredPredictor]:
    """Every predictor name with its kind and description, without importing any predictor.

    Predictors already registered in this process (plug-ins, entry points
    loaded earlier) are described by the registry, declared ones by their
    declarations (:func:`declared_predictors`), entry points not loaded yet
    by name only. Recalibrated names (``<name>+scale``) are built on demand
    and not listed.
    """
    out = {**_single_entry_points(), **declared_predictors()}
    registry = sys.modules.get("toolkit.predictors.registry")  # not imported yet: nothing is registered
    for name, info in (registry.loaded_predictors() if registry is not None else {}).items():
        out[name] = DeclaredPredictor(name, info.source, info.probabilistic, info.description, info.missing())
    return dict(sorted(out.items()))
