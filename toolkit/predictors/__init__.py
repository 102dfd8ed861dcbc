"""Predictors: the interface and base class, the registry, recalibration wrappers and the conformance suite."""

from toolkit.predictors.base import BasePredictor, Predictor, check_forecast
from toolkit.predictors.registry import (
    ENTRY_POINT_GROUP,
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
    "check_forecast",
    "ENTRY_POINT_GROUP",
    "PredictorInfo",
    "register_predictor",
    "unregister_predictor",
    "registered_predictors",
    "get_predictor",
    "create_predictor",
    "load_plugin",
]
