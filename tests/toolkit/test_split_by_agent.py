"""Holding out whole pedestrians (toolkit.data.protocols.split_by_agent).

Its three callers must get exactly the windows they got from the three
implementations it replaces; those are kept below, verbatim, as reference
loops and compared on random sets of windows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayes.training import holdout_validation
from toolkit.data.cutting import track_windows
from toolkit.data.protocols import split_by_agent
from toolkit.data.synthetic import synthetic_recording
from toolkit.errors import ConfigError
from toolkit.predictors.conformance import default_data
from toolkit.predictors.recalibration import holdout_by_agent
from toolkit.windows import Windows


def windows_of(agents: list[str]) -> Windows:
    """One window per entry of ``agents``, numbered by its position (in ``obs``)."""
    n = len(agents)
    obs = np.broadcast_to(np.arange(n, dtype=np.float64)[:, None, None], (n, 2, 2)).copy()
    return Windows(obs=obs, future=obs[:, :1].copy(), agent=np.array(agents, dtype=str),
                   start_frame=np.arange(n, dtype=np.float64), source=np.full(n, "s"))


def ids(w: Windows) -> list[int]:
    return [int(v) for v in w.obs[:, 0, 0]]


# ------------------------------------------------------------ the old loops
def old_holdout_by_agent(windows: Windows, fraction: float) -> tuple[Windows, Windows]:
    n = len(windows)
    target = max(1, int(math.ceil(fraction * n)))
    agents, first = np.unique(windows.agent, return_index=True)
    order = agents[np.argsort(first, kind="stable")]
    if order.size < 2:
        held = np.zeros(n, dtype=bool)
        held[n - target:] = True
    else:
        counts = {a: c for a, c in zip(*np.unique(windows.agent, return_counts=True))}
        chosen: list[str] = []
        total = 0
        for agent in order[::-1]:
            if total >= target or len(chosen) == order.size - 1:
                break
            chosen.append(agent)
            total += counts[agent]
        held = np.isin(windows.agent, chosen)
    return windows.subset(~held), windows.subset(held)


def old_holdout_validation(train: Windows, seed: int, fraction: float = 0.10) -> tuple[Windows, Windows]:
    n = len(train)
    n_val = int(math.floor(fraction * n))
    if n_val < 1:
        return train, train.subset(np.zeros(n, dtype=bool))
    agents = np.unique(train.agent)
    is_val = np.zeros(n, dtype=bool)
    if agents.size > 1:
        rng = np.random.default_rng(seed)
        for agent in agents[rng.permutation(agents.size)]:
            if is_val.sum() >= n_val:
                break
            candidate = is_val | (train.agent == agent)
            if candidate.all():
                continue
            is_val = candidate
    if not is_val.any():
        is_val[n - n_val:] = True
    return train.subset(~is_val), train.subset(is_val)


def old_default_split(w: Windows) -> tuple[Windows, Windows, Windows]:
    agents = np.unique(w.agent)
    is_test = np.isin(w.agent, list(set(agents[-4:])))
    is_val = np.isin(w.agent, list(set(agents[-8:-4])))
    return w.subset(~is_test & ~is_val), w.subset(is_val), w.subset(is_test)


# ------------------------------------------------------------ equivalence
agent_lists = st.lists(st.sampled_from([f"a{i}" for i in range(12)]), min_size=2, max_size=60)


@settings(max_examples=200, deadline=None)
@given(agents=agent_lists, fraction=st.sampled_from([0.05, 0.1, 0.2, 0.5, 0.9]))
def test_holdout_by_agent_gives_the_windows_of_before(agents, fraction):
    w = windows_of(agents)
    for new, old in zip(holdout_by_agent(w, fraction), old_holdout_by_agent(w, fraction)):
        assert ids(new) == ids(old)


@settings(max_examples=200, deadline=None)
@given(agents=st.lists(st.sampled_from([f"a{i}" for i in range(12)]), min_size=0, max_size=60),
       seed=st.integers(0, 5), fraction=st.sampled_from([0.1, 0.25, 0.6]))
def test_holdout_validation_gives_the_windows_of_before(agents, seed, fraction):
    w = windows_of(agents)
    for new, old in zip(holdout_validation(w, seed, fraction), old_holdout_validation(w, seed, fraction)):
        assert ids(new) == ids(old)


@settings(max_examples=100, deadline=None)
@given(agents=st.lists(st.sampled_from([f"p{i:02d}" for i in range(14)]), min_size=0, max_size=60))
def test_default_data_split_gives_the_windows_of_before(agents):
    w = windows_of(agents)
    rest, test = split_by_agent(w, n_agents=4, order="id")
    train, val = split_by_agent(rest, n_agents=4, order="id")
    for new, old in zip((train, val, test), old_default_split(w)):
        assert ids(new) == ids(old)


def test_default_data_is_that_of_before():
    w = track_windows(synthetic_recording(n_agents=24, n_steps=30, seed=0, stagger=False), 8, 12, stride=2)
    data = default_data()
    for new, old in zip((data.train, data.val, data.test), old_default_split(w)):
        np.testing.assert_array_equal(new.obs, old.obs)
        np.testing.assert_array_equal(new.future, old.future)
        np.testing.assert_array_equal(new.agent, old.agent)
        assert new.fingerprint() == old.fingerprint()


# ------------------------------------------------------------ the rules
def test_whole_pedestrians_in_order_of_appearance():
    w = windows_of(["a", "a", "b", "c", "c", "c", "b", "d"])
    kept, held = split_by_agent(w, n_windows=3, order="appearance")
    assert set(held.agent) == {"d", "c"} and ids(held) == [3, 4, 5, 7]
    assert not set(kept.agent) & set(held.agent) and ids(kept) == [0, 1, 2, 6]


def test_never_every_pedestrian_and_one_pedestrian_by_windows():
    w = windows_of(["a", "b", "b"])
    kept, held = split_by_agent(w, n_windows=99, order="id")
    assert list(kept.agent) == ["a"] and len(held) == 2
    one = windows_of(["a"] * 5)
    kept, held = split_by_agent(one, n_windows=2, order="appearance")
    assert ids(held) == [3, 4] and ids(kept) == [0, 1, 2]
    kept, held = split_by_agent(one, n_windows=0, order="appearance")
    assert len(held) == 0 and len(kept) == 5


def test_a_number_of_pedestrians_by_id():
    w = windows_of(["c", "a", "b", "c", "d"])
    kept, held = split_by_agent(w, n_agents=2, order="id")
    assert set(held.agent) == {"c", "d"} and ids(kept) == [1, 2]
    assert len(split_by_agent(w, n_agents=10, order="id")[1]) == 5


def test_the_random_order_is_seeded():
    w = windows_of([f"a{i}" for i in range(20) for _ in range(3)])
    a = split_by_agent(w, n_windows=15, order="random", seed=3)[1]
    b = split_by_agent(w, n_windows=15, order="random", seed=3)[1]
    c = split_by_agent(w, n_windows=15, order="random", seed=4)[1]
    assert ids(a) == ids(b) and ids(a) != ids(c) and len(a) == 15


def test_bad_arguments_name_themselves():
    w = windows_of(["a", "b"])
    with pytest.raises(ConfigError, match="exactly one of n_windows and n_agents"):
        split_by_agent(w)
    with pytest.raises(ConfigError, match="exactly one"):
        split_by_agent(w, n_windows=1, n_agents=1)
    with pytest.raises(ConfigError, match="unknown agent order 'alphabetical'"):
        split_by_agent(w, n_windows=1, order="alphabetical")
    with pytest.raises(ConfigError, match="seed"):
        split_by_agent(w, n_windows=1, order="random")
