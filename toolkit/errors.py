"""Exceptions raised by the toolkit.

Every error the toolkit raises on purpose derives from :class:`ToolkitError`,
so that the command line can turn it into a single red line and a non-zero
exit code instead of a traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class ToolkitError(Exception):
    """Base class of every error the toolkit raises on purpose."""


class DataError(ToolkitError, ValueError):
    """A data file is malformed, or data cannot be found."""


class DataMissingError(DataError):
    """The data directory or a scene file does not exist."""


class ConfigError(ToolkitError, ValueError):
    """An unknown dataset, protocol, predictor or option value."""


class RegistryError(ToolkitError):
    """A predictor name is unknown or registered twice, or a plug-in failed."""


class PredictorError(ToolkitError):
    """A predictor raised, or returned something the toolkit cannot use."""


class NotFittedError(ToolkitError, RuntimeError):
    """``predict`` was called before ``fit``."""


class BusyError(ToolkitError):
    """Another run holds the lock of an output (two runs must not share one results directory)."""


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """A hint naming the closest known name, ``" (did you mean 'ade'?)"``, or ``""`` when none is close.

    Parameters
    ----------
    name : str
        What the user wrote.
    known : iterable of str
        The accepted names.
    """
    close = difflib.get_close_matches(str(name).lower(), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""
