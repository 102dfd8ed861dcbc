"""A small memo keyed on the identity of live objects: the last few results of a costly function of arrays.

Several leaderboard columns are summaries of one costly computation (a
calibration curve, the best of K samples, the resampled means of a shared
curve); the code that computes each column calls the same function on the
same objects, so the result of the last few calls is kept and reused while
those objects live. Keys are the objects' ``id`` (no hashing of arrays) and
values given by value (``extra``). An entry holds weak references to its
objects and is computed again when any of them was collected, so a reused
``id`` never returns a stale value; objects without weak references are
not memoised.

The metrics' memos (:mod:`toolkit.metrics._sampling`, the collision boxes of
:mod:`toolkit.metrics.social`, the forecast cache's data keys) trust the
caller not to change an array between two calls; the bootstrap's
(:mod:`toolkit.results.bootstrap`) give ``usable`` a test that only
read-only arrays are keys.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

__all__ = ["IdentityMemo"]


class IdentityMemo:
    """The last ``size`` results of a function of live objects, keyed on their identity.

    Parameters
    ----------
    size : int
        Entries kept (least recently used dropped first).
    usable : callable, optional
        ``usable(objects)``: whether these objects may be a key; when it says
        no, :meth:`get` computes and keeps nothing and :meth:`peek` finds
        nothing. Default: any objects.
    """

    def __init__(self, size: int = 8, *, usable: Callable[[tuple], bool] | None = None) -> None:
        self._size = size
        self._usable = usable
        self._entries: OrderedDict[tuple, tuple[tuple[weakref.ref, ...], Any]] = OrderedDict()

    def _live(self, key: tuple, objects: tuple) -> tuple[tuple[weakref.ref, ...], Any] | None:
        entry = self._entries.get(key)
        if entry is not None and all(r() is o for r, o in zip(entry[0], objects)):
            return entry
        return None

    def get(self, objects: tuple, extra: tuple, compute: Callable[[], Any]) -> Any:
        """The value kept for ``objects`` (by identity) and ``extra`` (by value), else ``compute()`` (then kept)."""
        if self._usable is not None and not self._usable(objects):
            return compute()
        key = (tuple(id(o) for o in objects), extra)
        entry = self._live(key, objects)
        if entry is not None:
            self._entries.move_to_end(key)
            return entry[1]
        self._entries.pop(key, None)  # an entry of collected objects whose ids were reused
        value = compute()
        try:
            refs = tuple(weakref.ref(o) for o in objects)
        except TypeError:  # an object without weak references: not memoised
            return value
        self._entries[key] = (refs, value)
        while len(self._entries) > self._size:
            self._entries.popitem(last=False)
        return value

    def peek(self, objects: tuple, extra: tuple) -> Any:
        """The value kept for ``objects`` and ``extra``, else ``None`` (nothing computed, the order kept)."""
        if self._usable is not None and not self._usable(objects):
            return None
        entry = self._live((tuple(id(o) for o in objects), extra), objects)
        return None if entry is None else entry[1]

    def clear(self) -> None:
        """Drop every entry."""
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)
