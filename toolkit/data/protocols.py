"""Evaluation protocols: how a scene's data becomes train, validation and test windows.

``within`` (default)
    Train and test inside one scene without leakage: windows of the scene's
    ``train/`` files, split by frame into the first 90 % (train) and the last
    10 % (validation); test windows from its ``val/`` files. Windows are cut
    per file and inside a frame range, so none crosses a boundary.
``loo``
    Leave one scene out, as in the literature (Social-GAN, CVPR 2018): train
    on the ``train/`` parts of every file not tested on, validate on their
    ``val/`` parts, test on the scene's whole file(s). All three use the
    Social-GAN windowing rule (:func:`toolkit.data.windowing.social_gan_windows`), so
    test windows equal those of published tables.
``random``
    The seed paper's literal split: stride-1 windows of the scene's whole
    file(s), shuffled with the seed and cut 80 / 20 into train and test; the
    last 10 % of the shuffled train part validates. Overlapping windows of one
    pedestrian land on both sides, so this protocol is **leaky**; it is kept
    for reproduction only and flagged as such in every output.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.data.recordings import Recording, load_recording
from toolkit.data.scenes import SCENES, file_path, scene_files
from toolkit.data.windowing import social_gan_windows, track_windows
from toolkit.errors import ConfigError
from toolkit.windows import Windows

__all__ = ["Split", "PROTOCOLS", "AGENT_ORDERS", "make_split", "split_from_recordings", "split_by_agent"]

log = logging.getLogger(__name__)

PROTOCOLS = ("within", "loo", "random")

#: Share of a scene's training frames (the last ones) held out for validation under ``within``.
WITHIN_VAL_FRACTION = 0.10
#: Test share of the ``random`` protocol.
RANDOM_TEST_FRACTION = 0.20
#: Orders in which :func:`split_by_agent` takes pedestrians.
AGENT_ORDERS = ("appearance", "id", "random")


@dataclass(frozen=True)
class Split:
    """Train, validation and test windows of one dataset under one protocol.

    Parameters
    ----------
    dataset, protocol : str
    train, val, test : Windows
    leaky : bool
        True when train and test windows overlap in time (``random``).
    """

    dataset: str
    protocol: str
    train: Windows
    val: Windows
    test: Windows
    leaky: bool = False

    def counts(self) -> dict[str, int]:
        """Number of windows per part."""
        return {"train": len(self.train), "val": len(self.val), "test": len(self.test)}


def split_by_agent(
    windows: Windows,
    *,
    n_windows: int | None = None,
    n_agents: int | None = None,
    order: str = "appearance",
    seed: int | None = None,
) -> tuple[Windows, Windows]:
    """Hold out whole pedestrians: every window of a pedestrian lands on the same side.

    Overlapping windows of one pedestrian are nearly copies of each other, so
    a held-out part that shares pedestrians with the kept part is not held
    out. Pedestrians are taken one after the other in ``order`` until the
    held-out part is large enough:

    - ``n_windows``: until at least ``n_windows`` windows are held out, but
      never every pedestrian (the kept part keeps at least one). With a
      single pedestrian, its last ``n_windows`` windows are held out instead.
      ``n_windows <= 0`` holds out nothing.
    - ``n_agents``: exactly ``n_agents`` pedestrians (all of them when there
      are fewer).

    Parameters
    ----------
    windows : Windows
        ``n`` windows; ``windows.agent`` of shape ``(n,)`` names their pedestrians.
    n_windows : int, optional
        Size of the held-out part in windows; give it or ``n_agents``.
    n_agents : int, optional
        Size of the held-out part in pedestrians.
    order : {"appearance", "id", "random"}
        ``appearance``: the pedestrians whose first window comes last are
        held out first (the latest to appear); ``id``: the largest
        pedestrian ids (sorted as strings) first; ``random``: a permutation
        of the sorted ids drawn with ``seed``.
    seed : int, optional
        Seed of the ``random`` order (required by it, unused otherwise).

    Returns
    -------
    kept, held_out : Windows
        Both in the original order of the windows.

    Raises
    ------
    ConfigError
        Neither or both of ``n_windows`` and ``n_agents``, an unknown order,
        or the ``random`` order without a seed.
    """
    if (n_windows is None) == (n_agents is None):
        raise ConfigError("split_by_agent needs exactly one of n_windows and n_agents")
    if order not in AGENT_ORDERS:
        raise ConfigError(f"unknown agent order {order!r}; known: {', '.join(AGENT_ORDERS)}")
    if order == "random" and seed is None:
        raise ConfigError("split_by_agent: the random order needs a seed")
    n = len(windows)
    agents, first, counts = np.unique(windows.agent, return_index=True, return_counts=True)
    if order == "appearance":
        taken = np.argsort(first, kind="stable")[::-1]
    elif order == "id":
        taken = np.arange(agents.size)[::-1]
    else:
        taken = np.random.default_rng(seed).permutation(agents.size) if agents.size > 1 else np.arange(agents.size)
    held = np.zeros(n, dtype=bool)
    if n_agents is not None:
        held = np.isin(windows.agent, agents[taken[: max(int(n_agents), 0)]])
    elif agents.size > 1:
        target, total, chosen = int(n_windows), 0, []
        for i in taken:
            if total >= target or len(chosen) == agents.size - 1:
                break
            chosen.append(agents[i])
            total += int(counts[i])
        held = np.isin(windows.agent, chosen)
    elif int(n_windows) > 0:
        held[max(n - int(n_windows), 0):] = True
    return windows.subset(~held), windows.subset(held)


def _check_protocol(protocol: str) -> str:
    key = protocol.strip().lower()
    if key not in PROTOCOLS:
        raise ConfigError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
    return key


def _within_train_val(rec: Recording, obs_len: int, pred_len: int, stride: int) -> tuple[Windows, Windows]:
    frames = np.unique(rec.rows[:, 0])
    lo, hi = frames[0], frames[-1] + rec.frame_step
    cut = lo + (1.0 - WITHIN_VAL_FRACTION) * (hi - lo)
    train = track_windows(rec, obs_len, pred_len, stride, frame_range=(lo, cut))
    val = track_windows(rec, obs_len, pred_len, stride, frame_range=(cut, hi))
    return train, val


def split_from_recordings(
    dataset: str,
    protocol: str,
    *,
    train: list[Recording],
    val: list[Recording] | None = None,
    test: list[Recording],
    obs_len: int = 8,
    pred_len: int = 12,
    stride: int = 1,
    seed: int = 0,
) -> Split:
    """Build a split from recordings already loaded (used for named and custom scenes).

    Parameters
    ----------
    dataset, protocol : str
    train : list of Recording
        Under ``within``, the files whose first 90 % train and last 10 % validate;
        under ``loo``, the training files; under ``random``, the scene's whole files.
    val : list of Recording, optional
        Validation files under ``loo``.
    test : list of Recording
        Test files under ``within`` and ``loo``; ignored under ``random``.
    obs_len, pred_len, stride, seed : int
    """
    protocol = _check_protocol(protocol)
    cat = lambda parts: Windows.concat(parts, obs_len=obs_len, pred_len=pred_len)  # noqa: E731
    if protocol == "within":
        pairs = [_within_train_val(r, obs_len, pred_len, stride) for r in train]
        tr = cat([p[0] for p in pairs])
        va = cat([p[1] for p in pairs])
        te = cat([track_windows(r, obs_len, pred_len, stride) for r in test])
        return Split(dataset, protocol, tr, va, te)
    if protocol == "loo":
        tr = cat([social_gan_windows(r, obs_len, pred_len, stride) for r in train])
        va = cat([social_gan_windows(r, obs_len, pred_len, stride) for r in (val or [])])
        te = cat([social_gan_windows(r, obs_len, pred_len, stride) for r in test])
        return Split(dataset, protocol, tr, va, te)
    # random
    every = cat([track_windows(r, obs_len, pred_len, 1) for r in train])
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(every))
    n_test = int(round(RANDOM_TEST_FRACTION * len(every)))
    test_idx, rest = np.sort(order[:n_test]), order[n_test:]
    n_val = int(round(WITHIN_VAL_FRACTION * len(rest)))
    val_idx, train_idx = np.sort(rest[:n_val]), np.sort(rest[n_val:])
    return Split(
        dataset, protocol, every.subset(train_idx), every.subset(val_idx), every.subset(test_idx), leaky=True
    )


def make_split(
    dataset: str,
    protocol: str = "within",
    *,
    data_dir: str | Path | None = None,
    obs_len: int = 8,
    pred_len: int = 12,
    stride: int = 1,
    seed: int = 0,
) -> Split:
    """Train, validation and test windows of a named scene under a protocol.

    Parameters
    ----------
    dataset : str
        ``eth``, ``hotel``, ``univ``, ``zara1`` or ``zara2``.
    protocol : str
        ``within``, ``loo`` or ``random`` (see the module docstring).
    data_dir : str or Path, optional
        See :func:`toolkit.data.scenes.resolve_data_dir`.
    obs_len, pred_len : int
        Observed and predicted steps.
    stride : int
        Steps between window starts (``within``; the Social-GAN skip under ``loo``).
    seed : int
        Shuffling seed of ``random``.

    Raises
    ------
    ConfigError, DataMissingError, DataError
    """
    from toolkit.data.scenes import resolve_data_dir

    scene = scene_files(dataset)
    protocol = _check_protocol(protocol)
    root = resolve_data_dir(data_dir)
    load = lambda part, stem: load_recording(file_path(root, part, stem))  # noqa: E731
    if protocol == "within":
        return split_from_recordings(
            scene.name, protocol,
            train=[load("train", s) for s in scene.test_files],
            test=[load("val", s) for s in scene.test_files],
            obs_len=obs_len, pred_len=pred_len, stride=stride, seed=seed,
        )
    if protocol == "loo":
        others = [f for sc in SCENES.values() for f in sc.all_files if f not in scene.test_files]
        return split_from_recordings(
            scene.name, protocol,
            train=[load("train", s) for s in others],
            val=[load("val", s) for s in others],
            test=[load("all_data", s) for s in scene.test_files],
            obs_len=obs_len, pred_len=pred_len, stride=stride, seed=seed,
        )
    return split_from_recordings(
        scene.name, protocol,
        train=[load("all_data", s) for s in scene.test_files],
        test=[],
        obs_len=obs_len, pred_len=pred_len, stride=stride, seed=seed,
    )
