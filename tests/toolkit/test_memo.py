"""The identity memo shared by the metrics and the bootstrap (:mod:`toolkit._memo`)."""

from __future__ import annotations

import gc

import numpy as np

from toolkit._memo import IdentityMemo
from toolkit.metrics import _sampling
from toolkit.results import bootstrap


def _counting():
    calls = []

    def compute(value):
        def run():
            calls.append(value)
            return value
        return run
    return calls, compute


def test_a_value_is_computed_once_per_live_objects_and_extra() -> None:
    memo = IdentityMemo(size=4)
    calls, compute = _counting()
    a, b = np.zeros(3), np.zeros(3)
    assert memo.get((a,), ("x",), compute(1)) == 1
    assert memo.get((a,), ("x",), compute(2)) == 1  # kept
    assert memo.get((a,), ("y",), compute(3)) == 3  # another extra
    assert memo.get((b,), ("x",), compute(4)) == 4  # equal contents, another object
    assert memo.get((a, b), ("x",), compute(5)) == 5
    assert calls == [1, 3, 4, 5]


def test_the_least_recently_used_entry_goes_first() -> None:
    memo = IdentityMemo(size=2)
    calls, compute = _counting()
    a, b, c = np.zeros(1), np.zeros(1), np.zeros(1)
    memo.get((a,), (), compute("a"))
    memo.get((b,), (), compute("b"))
    memo.get((a,), (), compute("a again"))  # a is now the most recent
    memo.get((c,), (), compute("c"))  # b goes
    assert len(memo) == 2
    assert memo.peek((a,), ()) == "a" and memo.peek((c,), ()) == "c" and memo.peek((b,), ()) is None
    assert calls == ["a", "b", "c"]


def test_an_entry_of_collected_objects_is_never_returned() -> None:
    memo = IdentityMemo(size=8)
    a = np.zeros(2)
    memo.get((a,), (), lambda: "old")
    key = (id(a),)
    del a
    gc.collect()
    # whatever object gets the old id, the dead weak reference rules the entry out
    assert all(r() is None for refs, _ in memo._entries.values() for r in refs)
    fresh = [np.zeros(2) for _ in range(64)]
    for obj in fresh:
        assert memo.peek((obj,), ()) is None
        if (id(obj),) == key:
            assert memo.get((obj,), (), lambda: "new") == "new"


def test_objects_without_weak_references_are_computed_each_time() -> None:
    memo = IdentityMemo(size=4)
    calls, compute = _counting()
    key = (12345678901234,)  # an int has no weak references
    memo.get(key, (), compute(1))
    memo.get(key, (), compute(2))
    assert calls == [1, 2] and len(memo) == 0


def test_usable_decides_which_objects_are_keys() -> None:
    memo = IdentityMemo(size=4, usable=lambda objects: not any(o.flags.writeable for o in objects))
    calls, compute = _counting()
    writeable = np.zeros(3)
    memo.get((writeable,), (), compute(1))
    memo.get((writeable,), (), compute(2))
    assert calls == [1, 2] and memo.peek((writeable,), ()) is None
    frozen = np.zeros(3)
    frozen.setflags(write=False)
    memo.get((frozen,), (), compute(3))
    memo.get((frozen,), (), compute(4))
    assert calls == [1, 2, 3] and memo.peek((frozen,), ()) == 3


def test_the_metrics_and_the_bootstrap_use_the_one_memo() -> None:
    assert _sampling.IdentityMemo is IdentityMemo
    for memo in (bootstrap._INDICES, bootstrap._DENOMINATORS, bootstrap._MEANS, _sampling.MEMO, _sampling.DRAWS):
        assert isinstance(memo, IdentityMemo)
    writeable = np.arange(4.0)
    assert not bootstrap._keys_frozen((writeable,))
    writeable.setflags(write=False)
    assert bootstrap._keys_frozen((writeable, writeable[1:]))
