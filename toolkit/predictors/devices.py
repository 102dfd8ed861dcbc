"""Compute devices of the predictors that run on torch: ``auto``, ``cpu`` or ``cuda``.

A predictor that runs on torch takes a ``device`` parameter (a runtime
parameter, see :attr:`~toolkit.predictors.base.BasePredictor.runtime_params`)
and resolves it here, where it fits or loads; the command line checks the
option here too, before any work starts.

- ``cpu`` (the default): the CPU, whatever else the machine has;
- ``cuda``: the GPU, an error when torch sees none;
- ``auto``: ``cuda`` when ``torch.cuda.is_available()``, else ``cpu``.

torch is imported only when ``auto`` or ``cuda`` is resolved, so that
checking ``cpu`` (and listing predictors) stays free of it.
"""

from __future__ import annotations

from toolkit.choices import DEVICES
from toolkit.errors import ConfigError

__all__ = ["DEVICES", "resolve_device"]



def resolve_device(device: str, option: str = "device") -> str:
    """The torch device ``device`` names on this machine: ``"cpu"`` or ``"cuda"``.

    Parameters
    ----------
    device : {"auto", "cpu", "cuda"}
    option : str
        How the culprit is named in an error (``--device`` on the command line).

    Raises
    ------
    ConfigError
        An unknown name, or ``cuda`` on a machine where torch sees no GPU.
    """
    name = str(device).strip().lower()
    if name not in DEVICES:
        raise ConfigError(f"unknown {option} {device!r}; known: {', '.join(DEVICES)}")
    if name == "cpu":
        return "cpu"
    import torch  # only the predictors that run on torch need it, and only off the default device

    available = torch.cuda.is_available()
    if name == "auto":
        return "cuda" if available else "cpu"
    if not available:
        raise ConfigError(f"{option} 'cuda': torch {torch.__version__} sees no GPU on this machine "
                          f"(torch.cuda.is_available() is False); use 'cpu' or 'auto'")
    return "cuda"
