"""The conformance suite, under its historical name; it lives in :mod:`toolkit.predictors.conformance`."""

from toolkit.predictors.conformance import (
    CHECKS,
    CheckOutcome,
    ConformanceData,
    ConformanceReport,
    PredictorCheck,
    check_predictor,
    default_data,
)

__all__ = [
    "ConformanceData",
    "PredictorCheck",
    "CheckOutcome",
    "ConformanceReport",
    "CHECKS",
    "check_predictor",
    "default_data",
]
