"""Checks of the options of a run, made before any job starts; each failure is one line naming the option.

The command line calls these while parsing, so that a plain mistake
(``--pred-len 0``, ``--out`` pointing at a directory, ``--dt nan``) stops the command at
once with exit code 2 instead of failing after minutes of work (how jobs run,
including the Dask scheduler's address, is checked by
:meth:`toolkit.runs.runner.RunOptions.check`). Every function raises
:class:`toolkit.errors.ConfigError` and returns the cleaned value.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

from toolkit.errors import ConfigError, did_you_mean
from toolkit.predictors.devices import DEVICES, resolve_device

__all__ = [
    "check_choice", "check_window", "check_int", "check_dropout", "check_seeds", "check_out_file", "check_out_dir",
    "check_device", "check_finite", "check_spares_inputs", "MIN_OBS_LEN",
]

#: Observed steps needed for the input features: velocities are backward differences of positions.
MIN_OBS_LEN = 2


def check_choice(option: str, value: str, choices: Sequence[str]) -> str:
    """``value`` among ``choices``, compared case-insensitively; the canonical spelling is returned.

    Raises
    ------
    ConfigError
        Naming the option, the closest choice and every choice.
    """
    text = str(value).strip()
    for c in choices:
        if text.lower() == c.lower():
            return c
    raise ConfigError(f"unknown {option} {value!r}{did_you_mean(text, choices)}; known: {', '.join(choices)}")


def check_finite(option: str, value: float | None) -> float | None:
    """A number option that is a finite number: NaN and infinities are refused (``None`` passes: the default applies).

    Every comparison with NaN is false, so a NaN would slip through the range
    checks made later (a ``--job-timeout nan`` would never fire), and an
    infinite window step divides by infinity.

    Raises
    ------
    ConfigError
        Naming the option and the value.
    """
    if value is None:
        return None
    if not math.isfinite(value):
        raise ConfigError(f"{option} must be a finite number, got {value}")
    return value


def check_int(option: str, value: int | None, minimum: int, *, maximum: int | None = None,
              why: str = "") -> int | None:
    """An integer option within ``[minimum, maximum]`` (``None`` passes: the default applies)."""
    if value is None:
        return None
    if value < minimum or (maximum is not None and value > maximum):
        bound = f"between {minimum} and {maximum}" if maximum is not None else f"at least {minimum}"
        raise ConfigError(f"{option} must be {bound}{f' ({why})' if why else ''}, got {value}")
    return value


def check_device(value: str | None, option: str = "--device") -> str | None:
    """A device of the networks (auto, cpu, cuda) that exists on this machine; ``None`` passes (the default, cpu).

    Raises
    ------
    ConfigError
        An unknown name (with the closest one), or ``cuda`` where torch sees no GPU.
    """
    if value is None:
        return None
    name = check_choice(option, value, DEVICES)
    resolve_device(name, option)
    return name


def check_window(obs_len: int, pred_len: int, stride: int = 1) -> tuple[int, int, int]:
    """Window lengths: ``obs_len >= 2`` (velocities need two positions), ``pred_len >= 1``, ``stride >= 1``."""
    check_int("--obs-len", obs_len, MIN_OBS_LEN, why="the velocity at the last observed step needs two positions")
    check_int("--pred-len", pred_len, 1, why="at least one step to predict")
    check_int("--stride", stride, 1, why="steps between window starts")
    return obs_len, pred_len, stride


def check_dropout(value: float | None, option: str = "--dropout") -> float | None:
    """A dropout probability strictly between 0 and 1 (MC dropout needs some spread, and some units kept)."""
    if value is None:
        return None
    if not 0.0 < value < 1.0:
        raise ConfigError(f"{option} must be a probability between 0 and 1 (exclusive), got {value:g}")
    return value


def check_seeds(seeds: Iterable[int]) -> list[int]:
    """Seeds: at least one, each a non-negative integer (numpy's generators refuse negative ones)."""
    out = list(seeds)
    if not out:
        raise ConfigError("--seeds needs at least one seed")
    bad = [s for s in out if s < 0 or s >= 2**32]
    if bad:
        raise ConfigError(f"--seeds must be integers from 0 to 2**32 - 1, got {bad[0]}")
    return out


def _writable_dir(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` (``path`` itself included) when it is a directory."""
    for candidate in [path, *path.parents]:
        if candidate.exists():
            return candidate if candidate.is_dir() else None
    return None


def check_out_dir(path: str | Path, option: str = "--out-dir") -> Path:
    """A directory that exists and is writable, or can be created (its nearest existing ancestor is writable)."""
    path = Path(path).expanduser()
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path} is a file, not a directory")
    base = _writable_dir(path)
    if base is None:
        raise ConfigError(f"{option} {path} cannot be created: a part of it is a file")
    try:  # a real probe: permissions, read-only mounts and special file systems all show here
        fd, probe = tempfile.mkstemp(prefix=".write-check.", dir=base)
    except OSError as exc:
        raise ConfigError(f"{option} {path} is not writable ({base}: {exc.strerror.lower()})") from None
    os.close(fd)
    os.unlink(probe)
    return path


def check_out_file(path: str | Path, option: str = "--out", suffixes: Sequence[str] = (".csv",)) -> Path:
    """An output file path: not a directory, with one of ``suffixes``, in a writable (or creatable) directory."""
    path = Path(path).expanduser()
    if path.is_dir() or str(path).endswith(os.sep):
        example = path / f"results{suffixes[0] if suffixes else ''}"
        raise ConfigError(f"{option} {path} is a directory; give a file name such as {example}")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ConfigError(f"{option} {path} must end in {' or '.join(suffixes)}")
    check_out_dir(path.parent, option)
    return path


def _file_identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def check_spares_inputs(outputs: Iterable[tuple[str, str | Path]], inputs: Iterable[tuple[str, str | Path]]) -> None:
    """Refuse, in one line, an output file that is an input of the same run (by any path to it, links too).

    Parameters
    ----------
    outputs : iterable of (str, path)
        What writes each file (``"--out"``, ``"the steps CSV of --out"``) and its path.
    inputs : iterable of (str, path)
        What each input is (``"a file of dataset 'campus'"``) and its path.

    Raises
    ------
    ConfigError
        Naming the option, the file and the input it would overwrite.
    """
    known = []
    for what, path in inputs:
        path = Path(path).expanduser()
        known.append((what, path.resolve(), _file_identity(path)))
    for option, out in outputs:
        out = Path(out).expanduser()
        resolved, identity = out.resolve(), _file_identity(out)
        for what, path, input_identity in known:
            if resolved == path or (identity is not None and identity == input_identity):
                raise ConfigError(f"{option} {out} is {what}, an input of this run; writing it would overwrite "
                                  "that input: choose another file")
