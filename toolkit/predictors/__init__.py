"""Predictors: the interface and base class, the registry, recalibration wrappers and the conformance suite.

Modules, each importing only those listed before it:
:mod:`~toolkit.predictors.base` (interface, capabilities, variants,
persistence), :mod:`~toolkit.predictors.recalibration` (wrappers, on the
base), :mod:`~toolkit.predictors.registry` (every name: decorator, entry
points, composite names built from the wrappers) and
:mod:`~toolkit.predictors.conformance` (the checks, on the base only);
:mod:`~toolkit.predictors.devices` (the compute device of predictors that
run on torch) imports none of them.
"""

from toolkit.predictors.base import (
    BasePredictor,
    Capabilities,
    Predictor,
    PredictorDeclaration,
    PredictorVariant,
    check_forecast,
)
from toolkit.predictors.registry import (
    ENTRY_POINT_GROUP,
    TABLE_GROUP,
    PredictorInfo,
    create_predictor,
    get_predictor,
    load_plugin,
    register_predictor,
    registered_predictors,
    unregister_predictor,
)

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
