"""The one progress-bar helper of the toolkit (tqdm on standard error)."""

from __future__ import annotations

import os
from typing import Any

__all__ = ["progress_bar", "set_quiet"]

_QUIET = os.environ.get("TRAJ_QUIET", "") not in ("", "0")


def set_quiet(quiet: bool) -> None:
    """Silence (or restore) every progress bar of the process."""
    global _QUIET
    _QUIET = bool(quiet)


def progress_bar(*, total: int | None = None, desc: str = "", disable: bool = False, **kwargs: Any):
    """A tqdm progress bar, silent when :func:`set_quiet` was called or ``disable`` is true.

    Returns
    -------
    tqdm.tqdm
        Use as a context manager; ``update`` and ``set_postfix`` as usual.
    """
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=disable or _QUIET, leave=False, dynamic_ncols=True, **kwargs)
