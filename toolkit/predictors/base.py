"""The predictor interface and the base class of the toolkit's conventions.

A predictor is any object with a ``name``, ``fit(train, val)`` returning
itself and ``predict(obs, horizon, *, seed)`` returning a
:class:`~toolkit.forecast.Forecast`. :class:`BasePredictor` supplies the
conventions of the toolkit: ``__init__`` only stores hyper-parameters,
fitted state ends in ``_``, ``get_params`` reads the signature, and
``save``/``load`` round-trip the fitted state without pickle.
"""

from __future__ import annotations

import inspect
import io
import json
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from toolkit._io import atomic_write_bytes, atomic_write_text, to_jsonable
from toolkit.errors import ConfigError, NotFittedError, PredictorError
from toolkit.forecast import Forecast
from toolkit.windows import Windows

__all__ = ["Predictor", "BasePredictor", "check_forecast"]


@runtime_checkable
class Predictor(Protocol):
    """What the evaluator needs of a forecaster."""

    name: str

    def fit(self, train: Windows, val: Windows | None = None) -> "Predictor":
        """Learn from training windows (with their futures); return ``self``."""
        ...

    def predict(self, obs: Windows, horizon: int, *, seed: int = 0) -> Forecast:
        """Forecast ``horizon`` steps for each window of ``obs`` (its future hidden)."""
        ...


class BasePredictor:
    """Base class with the toolkit's conventions.

    Subclasses set ``name`` (done by :func:`register_predictor`),
    ``probabilistic`` and ``description``, implement ``_fit`` and ``_predict``,
    and, when they hold fitted state other than numbers and arrays in
    attributes ending with ``_``, override ``_get_state``/``_set_state``.

    Attributes
    ----------
    quick_params : dict
        Hyper-parameters applied under ``--quick`` (small budgets).
    tiny_params : dict
        Hyper-parameters applied on top of ``quick_params`` by the
        conformance suite and unit tests (tiny budgets, seconds at most).
    """

    name: str = "unnamed"
    description: str = ""
    probabilistic: bool = True
    quick_params: dict[str, Any] = {}
    tiny_params: dict[str, Any] = {}

    # ------------------------------------------------------------ parameters
    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [
            p.name
            for p in sig.parameters.values()
            if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]

    def get_params(self) -> dict[str, Any]:
        """Hyper-parameters, read from the ``__init__`` signature."""
        return {k: getattr(self, k) for k in self._param_names()}

    def set_params(self, **params: Any) -> "BasePredictor":
        """Change hyper-parameters; unknown names raise ``ConfigError``."""
        valid = set(self._param_names())
        for k, v in params.items():
            if k not in valid:
                raise ConfigError(f"{self.name}: unknown parameter {k!r}; known: {', '.join(sorted(valid))}")
            setattr(self, k, v)
        return self

    def describe_fit(self) -> dict[str, Any]:
        """Fitted values worth recording in a result row (e.g. learned noise); JSON-able."""
        return {}

    # --------------------------------------------------------------- fitting
    def fit(self, train: Windows, val: Windows | None = None) -> "BasePredictor":
        """Fit on training windows; returns ``self``.

        Parameters
        ----------
        train : Windows
            With futures, shape ``(n, obs_len, 2)`` / ``(n, pred_len, 2)``.
        val : Windows, optional
        """
        if train.future is None:
            raise ValueError(f"{self.name}: fit needs training windows with their futures")
        self._fit(train, val)
        self.fitted_ = True
        return self

    def predict(self, obs: Windows, horizon: int, *, seed: int = 0) -> Forecast:
        """Forecast ``horizon`` steps.

        Parameters
        ----------
        obs : Windows
            Observed positions ``(n, obs_len, 2)``; the future is not used.
        horizon : int
        seed : int
            Seed of every random draw; the same seed gives the same forecast.

        Returns
        -------
        Forecast
            ``mean`` of shape ``(n, horizon, 2)``.
        """
        if not getattr(self, "fitted_", False):
            raise NotFittedError(f"{self.name}: predict called before fit")
        if horizon < 1:
            raise ValueError(f"{self.name}: horizon must be >= 1, got {horizon}")
        return self._predict(obs, int(horizon), int(seed))

    def _fit(self, train: Windows, val: Windows | None) -> None:
        """Learn fitted state; default: nothing to learn."""

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------ persistence
    def _get_state(self) -> dict[str, Any]:
        """Fitted state: attributes ending with ``_`` (numbers, strings, lists, arrays)."""
        return {k: v for k, v in vars(self).items() if k.endswith("_") and not k.startswith("_")}

    def _set_state(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            setattr(self, k, v)

    def save(self, directory: str | Path) -> Path:
        """Write hyper-parameters (JSON) and fitted state (JSON + ``.npz``, no pickle).

        Returns
        -------
        Path
            The directory.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = self._get_state()
        arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
        plain = {k: to_jsonable(v) for k, v in state.items() if k not in arrays}
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write_bytes(directory / "state.npz", buf.getvalue())
        meta = {"name": self.name, "class": f"{type(self).__module__}:{type(self).__qualname__}",
                "params": to_jsonable(self.get_params()), "state": plain}
        atomic_write_text(directory / "predictor.json", json.dumps(meta, indent=2))
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> "BasePredictor":
        """Rebuild a predictor written by :meth:`save`."""
        directory = Path(directory)
        meta = json.loads((directory / "predictor.json").read_text())
        obj = cls(**meta["params"])
        obj.name = meta.get("name", cls.name)
        with np.load(directory / "state.npz", allow_pickle=False) as npz:
            state = {k: npz[k] for k in npz.files}
        state.update(meta["state"])
        obj._set_state(state)
        return obj

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"


def check_forecast(forecast: Any, n: int, horizon: int, name: str) -> Forecast:
    """Check a predictor's output; raise :class:`PredictorError` naming the predictor.

    Parameters
    ----------
    forecast : object
        What ``predict`` returned.
    n, horizon : int
        Expected windows and steps.
    name : str
        Predictor name for the message.
    """
    if not isinstance(forecast, Forecast):
        raise PredictorError(f"predictor {name!r} returned {type(forecast).__name__}, not a Forecast")
    if forecast.mean.shape != (n, horizon, 2):
        raise PredictorError(
            f"predictor {name!r} returned mean of shape {forecast.mean.shape}, expected ({n}, {horizon}, 2)"
        )
    try:
        forecast.check()
    except ValueError as exc:
        raise PredictorError(f"predictor {name!r} returned an invalid forecast: {exc}") from None
    return forecast
