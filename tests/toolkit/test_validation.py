"""Checks of run options: one line naming the option, before any work."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from toolkit.errors import ConfigError
from toolkit.experiments.validation import (
    check_choice,
    check_dropout,
    check_out_dir,
    check_out_file,
    check_seeds,
    check_window,
)
from toolkit.runs.dask import check_scheduler_address
from toolkit.runs.runner import RunOptions


@pytest.mark.parametrize("args,match", [
    ((1, 12, 1), "--obs-len must be at least 2"),
    ((8, 0, 1), "--pred-len must be at least 1"),
    ((8, 12, 0), "--stride must be at least 1"),
])
def test_window_lengths(args, match) -> None:
    with pytest.raises(ConfigError, match=match):
        check_window(*args)
    assert check_window(8, 12, 1) == (8, 12, 1)


def test_choices_are_case_insensitive_and_suggest_the_closest() -> None:
    assert check_choice("--protocol", "LOO", ("within", "loo", "random")) == "loo"
    with pytest.raises(ConfigError, match="did you mean 'within'"):
        check_choice("--protocol", "withn", ("within", "loo", "random"))


@pytest.mark.parametrize("p", [0.0, 1.0, 1.5, -0.1])
def test_dropout_is_a_probability(p) -> None:
    with pytest.raises(ConfigError, match="--dropout must be a probability"):
        check_dropout(p)
    assert check_dropout(0.2) == 0.2 and check_dropout(None) is None


def test_seeds() -> None:
    with pytest.raises(ConfigError, match="--seeds must be integers from 0"):
        check_seeds([0, -1])
    with pytest.raises(ConfigError, match="at least one seed"):
        check_seeds([])


def test_out_paths(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is a directory"):
        check_out_file(tmp_path)
    with pytest.raises(ConfigError, match="must end in .csv"):
        check_out_file(tmp_path / "results.txt")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="a part of it is a file"):
        check_out_file(blocker / "sub" / "lb.csv")
    assert check_out_file(tmp_path / "new" / "deeper" / "lb.csv") == tmp_path / "new" / "deeper" / "lb.csv"
    with pytest.raises(ConfigError, match="is not writable"):
        check_out_file("/sys/lb.csv")  # read-only even for root
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o555)
        with pytest.raises(ConfigError, match="is not writable"):
            check_out_file(ro / "lb.csv")
    with pytest.raises(ConfigError, match="is a file"):
        check_out_dir(blocker)


@pytest.mark.parametrize("address", ["notanaddress", "tcp://host", "http://h:1", "tcp://h:port", "tcp://h:0"])
def test_scheduler_addresses(address) -> None:
    with pytest.raises(ConfigError, match="not an address like tcp://"):
        RunOptions(backend="dask", scheduler=address).check()


def test_scheduler_goes_with_the_dask_backend() -> None:
    assert check_scheduler_address("tcp://127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    assert check_scheduler_address("10.0.0.2:8786") == "tcp://10.0.0.2:8786"
    with pytest.raises(ConfigError, match="needs --scheduler"):
        RunOptions(backend="dask").check()
    with pytest.raises(ConfigError, match="only used with --backend dask"):
        RunOptions(backend="local", scheduler="tcp://h:1").check()
    with pytest.raises(ConfigError, match="did you mean 'inline'"):
        RunOptions(backend="inlin").check()
