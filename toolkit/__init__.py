"""A toolkit to compare probabilistic pedestrian trajectory forecasters fairly.

Same data, same splits, one evaluator, one leaderboard. See the README.
"""

from toolkit._version import __version__
from toolkit.data.protocols import Split, make_split
from toolkit.errors import (
    ConfigError,
    DataError,
    DataMissingError,
    NotFittedError,
    PredictorError,
    RegistryError,
    ToolkitError,
)
from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor, Predictor
from toolkit.predictors.registry import (
    create_predictor,
    get_predictor,
    load_plugin,
    register_predictor,
    registered_predictors,
)
from toolkit.windows import Windows

__all__ = [
    "__version__",
    "Forecast",
    "Windows",
    "Split",
    "make_split",
    "Predictor",
    "BasePredictor",
    "register_predictor",
    "registered_predictors",
    "get_predictor",
    "create_predictor",
    "load_plugin",
    "ToolkitError",
    "DataError",
    "DataMissingError",
    "ConfigError",
    "RegistryError",
    "PredictorError",
    "NotFittedError",
]
