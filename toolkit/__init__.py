"""A toolkit to compare probabilistic pedestrian trajectory forecasters fairly.

Same data, same splits, one evaluator, one leaderboard. See the README.

``toolkit.compare`` (:func:`toolkit.experiments.notebook.compare`) is loaded
when first asked for, so that worker processes, which import this package,
do not import the experiments floor and pandas.
"""

import importlib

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
    "compare",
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


def __getattr__(name: str):
    """``toolkit.compare``, imported on first use (see the module docstring)."""
    if name == "compare":
        return importlib.import_module("toolkit.experiments.notebook").compare
    raise AttributeError(f"module 'toolkit' has no attribute {name!r}")
