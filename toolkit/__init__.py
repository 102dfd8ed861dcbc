"""A toolkit to compare probabilistic pedestrian trajectory forecasters fairly.

Same data, same splits, one evaluator, one leaderboard. See the README.

The names below are re-exported lazily (PEP 562): ``from toolkit import
Forecast`` imports :mod:`toolkit.forecast` when first asked for, so that
importing a light module of the package (``toolkit.errors``,
``toolkit.choices``, the command line's start-up) does not import numpy, the
metrics and scipy, and worker processes do not import the experiments floor
and pandas (``toolkit.compare`` is :func:`toolkit.experiments.notebook.compare`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from toolkit._lazy import lazy_exports
from toolkit._version import __version__

#: Each public name and the module it comes from.
_EXPORTS = {
    "Forecast": "toolkit.forecast",
    "Windows": "toolkit.windows",
    "Split": "toolkit.data.protocols",
    "make_split": "toolkit.data.protocols",
    "compare": "toolkit.experiments.notebook",
    "Predictor": "toolkit.predictors.base",
    "BasePredictor": "toolkit.predictors.base",
    "register_predictor": "toolkit.predictors.registry",
    "registered_predictors": "toolkit.predictors.registry",
    "get_predictor": "toolkit.predictors.registry",
    "create_predictor": "toolkit.predictors.registry",
    "load_plugin": "toolkit.predictors.registry",
    "ToolkitError": "toolkit.errors",
    "DataError": "toolkit.errors",
    "DataMissingError": "toolkit.errors",
    "ConfigError": "toolkit.errors",
    "RegistryError": "toolkit.errors",
    "PredictorError": "toolkit.errors",
    "NotFittedError": "toolkit.errors",
}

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

if TYPE_CHECKING:  # what static checkers and IDEs see; at run time __getattr__ imports on first use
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
    from toolkit.experiments.notebook import compare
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


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
