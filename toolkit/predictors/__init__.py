"""Predictors: the interface and base class, the registry, recalibration wrappers and the conformance suite.

Modules, each importing only those listed before it:
:mod:`~toolkit.predictors.base` (interface, capabilities, variants,
persistence), :mod:`~toolkit.predictors.recalibration` (wrappers, on the
base), :mod:`~toolkit.predictors.registry` (every name: decorator, entry
points, composite names built from the wrappers) and
:mod:`~toolkit.predictors.conformance` (the checks, on the base only);
:mod:`~toolkit.predictors.devices` (the compute device of predictors that
run on torch) imports none of them;
:mod:`~toolkit.predictors.declaration` (what declares a predictor as data)
imports none of them nor numpy.

Its names are imported on first use (PEP 562), so that importing one light
module of the package (:mod:`~toolkit.predictors.declaration`,
:mod:`~toolkit.predictors.declared`) does not import numpy through the base.
"""

from __future__ import annotations

from toolkit._lazy import lazy_exports

__all__ = [
    "Predictor",
    "BasePredictor",
    "Capabilities",
    "PredictorVariant",
    "PredictorDeclaration",
    "check_forecast",
    "ENTRY_POINT_GROUP",
    "TABLE_GROUP",
    "PredictorInfo",
    "register_predictor",
    "unregister_predictor",
    "registered_predictors",
    "get_predictor",
    "create_predictor",
    "load_plugin",
]

#: Where each name of :data:`__all__` lives.
_HOMES = {
    **dict.fromkeys(("Predictor", "BasePredictor", "Capabilities", "check_forecast"), "toolkit.predictors.base"),
    **dict.fromkeys(("PredictorVariant", "PredictorDeclaration"), "toolkit.predictors.declaration"),
    **dict.fromkeys(("ENTRY_POINT_GROUP", "TABLE_GROUP", "PredictorInfo", "register_predictor",
                     "unregister_predictor", "registered_predictors", "get_predictor", "create_predictor",
                     "load_plugin"), "toolkit.predictors.registry"),
}


__getattr__, __dir__ = lazy_exports(__name__, globals(), _HOMES)
