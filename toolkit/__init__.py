"""A toolkit to compare probabilistic pedestrian trajectory forecasters fairly.

Same data, same splits, one evaluator, one leaderboard. See the README.
"""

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

__version__ = "0.1.0"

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
