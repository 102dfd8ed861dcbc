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
    Social-GAN windowing rule (:func:`toolkit.data.cutting.social_gan_windows`), so
    test windows equal those of published tables. Other papers cut the same
    files by other rules, named by ``windows`` (:data:`WINDOW_RULES`):

    ``sgan`` (default)
        Social-GAN's loader, as above: runs of 20 consecutive unique frames
        in which every pedestrian of the window is present, kept when more
        than one pedestrian is (the crowd rule).
    ``trajectron``
        Trajectron++'s evaluation (Salzmann et al., ECCV 2020): every
        pedestrian at every time step with ``obs_len`` observed positions
        and ``pred_len`` future steps of its own track, no crowd rule
        (:func:`~toolkit.data.cutting.track_windows`, stride 1).
        Trajectron++ itself also scores pedestrians with as few as two
        observed positions (its history padded); windows here always have
        ``obs_len``.
    ``cvm``
        The constant-velocity paper's evaluation (Schöller et al., RA-L
        2020): as ``trajectron``, but test windows whose track ends early
        are kept down to :data:`CVM_MIN_FUTURE` future steps (10 positions in
        all), their futures NaN-padded and scored over the steps that exist;
        training and validation windows are whole, as under ``trajectron``.
``random``
    The seed paper's literal split: stride-1 windows of the scene's whole
    file(s), shuffled with the seed and cut 80 / 20 into train and test; the
    last 10 % of the shuffled train part validates. Overlapping windows of one
    pedestrian land on both sides, so this protocol is **leaky**; it is kept
    for reproduction only and flagged as such in every output.

Datasets of one's own (a file, folder, dataset card or registered name, see
:mod:`toolkit.data.datasets`) have no ``train/`` and ``val/`` files; for them
(:func:`dataset_split`):

``within``
    Each recording is cut in time: the first ``1 - test_fraction`` of its
    frames (default 80 %) train, the last ``val_fraction`` (10 %) of that
    part validating; the rest tests.
``loo``
    One file (``fold``) tests whole; the other files train on their first
    90 % and validate on the last 10 %. The split is named ``<name>/<fold>``.
``random``
    As above: every file's stride-1 windows shuffled; leaky and flagged.
``card``
    The files or time ranges the dataset card's ``[split]`` names.

Windows are cut per file and inside each part (:func:`toolkit.data.cutting.track_windows`),
and a split whose test frames overlap its training or validation frames in
any file is refused with one line; only ``random``, asked for by name, overlaps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.choices import CARD_PROTOCOL, DEFAULT_WINDOW_RULE, PROTOCOLS, WINDOW_RULES
from toolkit.data.cutting import social_gan_windows, track_windows
from toolkit.data.datasets import Dataset, open_dataset
from toolkit.data.neighbours import DEFAULT_MAX_NEIGHBOURS
from toolkit.data.recordings import FRAME_DT, Recording, load_recording
from toolkit.data.scenes import SCENES, file_path, scene_files
from toolkit.errors import ConfigError, did_you_mean
from toolkit.windows import Windows

__all__ = [
    "Split",
    "PROTOCOLS",
    "AGENT_ORDERS",
    "CARD_PROTOCOL",
    "make_split",
    "split_from_recordings",
    "split_by_agent",
    "dataset_split",
    "loo_folds",
    "WINDOW_RULES",
    "CVM_MIN_FUTURE",
    "check_window_rule",
]

log = logging.getLogger(__name__)

#: Fewest future steps of a test window under the ``cvm`` rule (10 positions with 8 observed).
CVM_MIN_FUTURE = 2
#: Share of a scene's training frames (the last ones) held out for validation under ``within``.
WITHIN_VAL_FRACTION = 0.10
#: Test share of the ``random`` protocol.
RANDOM_TEST_FRACTION = 0.20
#: Orders in which :func:`split_by_agent` takes pedestrians.
AGENT_ORDERS = ("appearance", "id", "random")
#: Share of each recording's frames (the last ones) tested on under ``within``, for datasets of one's own.
WITHIN_TEST_FRACTION = 0.20
#: Frames per second of the ETH/UCY frame numbers (they step by 10 at 2.5 annotated frames a second).
SCENE_FPS = 25.0


@dataclass(frozen=True)
class Split:
    """Train, validation and test windows of one dataset under one protocol.

    Parameters
    ----------
    dataset, protocol : str
    train, val, test : Windows
    leaky : bool
        True when train and test windows overlap in time (``random``).
    windows : str
        The window rule the windows were cut by (``loo``; :data:`WINDOW_RULES`).
    """

    dataset: str
    protocol: str
    train: Windows
    val: Windows
    test: Windows
    leaky: bool = False
    windows: str = DEFAULT_WINDOW_RULE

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
        raise ConfigError(f"unknown protocol {protocol!r}{did_you_mean(key, PROTOCOLS)}; known: {', '.join(PROTOCOLS)}")
    return key


def check_window_rule(windows: str, protocol: str = "loo", *, scene: bool = True) -> str:
    """The window rule in lower case; ``ConfigError`` for an unknown one, or a rule other than
    :data:`~toolkit.choices.DEFAULT_WINDOW_RULE` outside ``loo`` on the built-in scenes."""
    key = str(windows).strip().lower()
    if key not in WINDOW_RULES:
        raise ConfigError(f"unknown window rule {windows!r}{did_you_mean(key, WINDOW_RULES)}; "
                          f"known: {', '.join(WINDOW_RULES)}")
    if key != DEFAULT_WINDOW_RULE and (protocol != "loo" or not scene):
        where = f"protocol {protocol!r}" if protocol != "loo" else "a dataset of one's own"
        raise ConfigError(f"the window rule {key!r} applies to the loo protocol of the built-in scenes, "
                          f"not to {where}")
    return key


def _loo_windows(rule: str, rec: Recording, obs_len: int, pred_len: int, stride: int, test: bool,
                 **scene: object) -> Windows:
    """One file's windows under ``loo`` by the window rule ``rule`` (test windows: ``test``)."""
    if rule == "sgan":
        return social_gan_windows(rec, obs_len, pred_len, stride, **scene)
    short = CVM_MIN_FUTURE if rule == "cvm" and test else None
    return track_windows(rec, obs_len, pred_len, stride, min_pred_len=short and min(short, pred_len), **scene)


def _within_train_val(
    rec: Recording, obs_len: int, pred_len: int, stride: int, **scene: object
) -> tuple[Windows, Windows]:
    frames = np.unique(rec.rows[:, 0])
    lo, hi = frames[0], frames[-1] + rec.frame_step
    cut = lo + (1.0 - WITHIN_VAL_FRACTION) * (hi - lo)
    train = track_windows(rec, obs_len, pred_len, stride, frame_range=(lo, cut), **scene)
    val = track_windows(rec, obs_len, pred_len, stride, frame_range=(cut, hi), **scene)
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
    neighbours: bool = False,
    max_neighbours: int = DEFAULT_MAX_NEIGHBOURS,
    windows: str = DEFAULT_WINDOW_RULE,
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
    neighbours : bool
        Give every window its neighbours (:mod:`toolkit.data.neighbours`); default off.
    max_neighbours : int
        Neighbour slots per window.
    windows : str
        The window rule of ``loo`` (:data:`WINDOW_RULES`, see the module docstring).
    """
    protocol = _check_protocol(protocol)
    rule = check_window_rule(windows, protocol)
    dt = next((r.dt for r in [*train, *test]), FRAME_DT)
    cat = lambda parts: Windows.concat(parts, obs_len=obs_len, pred_len=pred_len, dt=dt)  # noqa: E731
    scene = {"neighbours": bool(neighbours), "max_neighbours": int(max_neighbours)}
    if protocol == "within":
        pairs = [_within_train_val(r, obs_len, pred_len, stride, **scene) for r in train]
        tr = cat([p[0] for p in pairs])
        va = cat([p[1] for p in pairs])
        te = cat([track_windows(r, obs_len, pred_len, stride, **scene) for r in test])
        return Split(dataset, protocol, tr, va, te)
    if protocol == "loo":
        tr = cat([_loo_windows(rule, r, obs_len, pred_len, stride, False, **scene) for r in train])
        va = cat([_loo_windows(rule, r, obs_len, pred_len, stride, False, **scene) for r in (val or [])])
        te = cat([_loo_windows(rule, r, obs_len, pred_len, stride, True, **scene) for r in test])
        return Split(dataset, protocol, tr, va, te, windows=rule)
    # random
    every = cat([track_windows(r, obs_len, pred_len, 1, **scene) for r in train])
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
    dataset: str | Path | Dataset | dict,
    protocol: str = "within",
    *,
    data_dir: str | Path | None = None,
    obs_len: int = 8,
    pred_len: int = 12,
    stride: int = 1,
    seed: int = 0,
    dt: float | None = None,
    fps: float | None = None,
    fold: str | None = None,
    test_fraction: float = WITHIN_TEST_FRACTION,
    val_fraction: float = WITHIN_VAL_FRACTION,
    neighbours: bool = False,
    max_neighbours: int = DEFAULT_MAX_NEIGHBOURS,
    windows: str = DEFAULT_WINDOW_RULE,
) -> Split:
    """Train, validation and test windows of a dataset under a protocol.

    Parameters
    ----------
    dataset : str, Path, Dataset or dict
        A built-in scene (``eth``, ``hotel``, ``univ``, ``zara1``, ``zara2``),
        or anything :func:`toolkit.data.datasets.open_dataset` takes: a
        registered name, a file, a folder, a dataset card, a
        :class:`~toolkit.data.datasets.Dataset` or its ``to_dict()``
        description (what a job carries to a worker).
    protocol : str
        ``within``, ``loo`` or ``random`` (see the module docstring); ``card``
        for a dataset card with a ``[split]``.
    data_dir : str or Path, optional
        Built-in scenes: see :func:`toolkit.data.scenes.resolve_data_dir`.
    obs_len, pred_len : int
        Observed and predicted steps.
    stride : int
        Steps between window starts (``within``; the Social-GAN skip under ``loo`` of built-in scenes).
    seed : int
        Shuffling seed of ``random``.
    dt : float, optional
        Window step (s); default the dataset card's, else 0.4. Built-in scenes
        are resampled only when it differs from 0.4.
    fps : float, optional
        Frames per second of the files' frame numbers (datasets of one's own).
    fold : str, optional
        ``loo`` on a dataset of one's own: the file tested on (see :func:`loo_folds`).
    test_fraction, val_fraction : float
        ``within`` on a dataset of one's own: the share of each recording
        tested on, and the share of the rest that validates.
    neighbours : bool
        Give every window its neighbours (:mod:`toolkit.data.neighbours`); default off.
    max_neighbours : int
        Neighbour slots per window.
    windows : str
        ``loo`` on a built-in scene: the window rule, ``sgan`` (default),
        ``trajectron`` or ``cvm`` (see the module docstring).

    Raises
    ------
    ConfigError, DataMissingError, DataError
    """
    from toolkit.data.scenes import resolve_data_dir

    if not (isinstance(dataset, str) and dataset.strip().lower() in SCENES):
        if isinstance(dataset, str) and not dataset.strip():
            raise ConfigError(f"unknown dataset {dataset!r}; known: {', '.join(SCENES)}")
        check_window_rule(windows, str(protocol).strip().lower(), scene=False)
        return dataset_split(
            open_dataset(dataset, fps=fps), protocol, obs_len=obs_len, pred_len=pred_len, stride=stride,
            seed=seed, dt=dt, fold=fold, test_fraction=test_fraction, val_fraction=val_fraction,
            neighbours=neighbours, max_neighbours=max_neighbours,
        )
    scene = scene_files(dataset)
    protocol = _check_protocol(protocol)
    check_window_rule(windows, protocol)
    if fold is not None or fps is not None:
        raise ConfigError(f"fold and fps apply to datasets of one's own, not to the built-in scene {scene.name!r}")
    root = resolve_data_dir(data_dir)
    clock = {} if dt is None or abs(dt - FRAME_DT) <= 1e-12 else {"fps": SCENE_FPS, "dt": dt}
    load = lambda part, stem: load_recording(file_path(root, part, stem), **clock)  # noqa: E731
    if protocol == "within":
        return split_from_recordings(
            scene.name, protocol,
            train=[load("train", s) for s in scene.test_files],
            test=[load("val", s) for s in scene.test_files],
            obs_len=obs_len, pred_len=pred_len, stride=stride, seed=seed,
            neighbours=neighbours, max_neighbours=max_neighbours,
        )
    if protocol == "loo":
        others = [f for sc in SCENES.values() for f in sc.all_files if f not in scene.test_files]
        return split_from_recordings(
            scene.name, protocol,
            train=[load("train", s) for s in others],
            val=[load("val", s) for s in others],
            test=[load("all_data", s) for s in scene.test_files],
            obs_len=obs_len, pred_len=pred_len, stride=stride, seed=seed,
            neighbours=neighbours, max_neighbours=max_neighbours, windows=windows,
        )
    return split_from_recordings(
        scene.name, protocol,
        train=[load("all_data", s) for s in scene.test_files],
        test=[],
        obs_len=obs_len, pred_len=pred_len, stride=stride, seed=seed,
        neighbours=neighbours, max_neighbours=max_neighbours,
    )


# ------------------------------------------------------- datasets of one's own
def loo_folds(dataset: str | Path | Dataset | dict) -> list[str]:
    """The ``fold`` values of ``loo`` on a dataset of one's own: its file stems."""
    return [Path(f).stem for f in open_dataset(dataset).files]


def _span(rec: Recording) -> tuple[float, float]:
    """First frame and one step past the last frame of a recording."""
    frames = rec.rows[:, 0]
    return float(frames.min()), float(frames.max()) + rec.frame_step


def _refuse_overlap(name: str, protocol: str, parts: dict[str, list[tuple[str, float, float, float]]]) -> None:
    """One line when a test range shares frames with a train or validation range of the same file."""
    for f, a, b, spf in parts["test"]:
        for other in ("train", "val"):
            for g, c, d, _ in parts[other]:
                if f == g and a < d and c < b:
                    raise ConfigError(
                        f"split {protocol!r} of dataset {name!r}: test range [{a * spf:g}, {b * spf:g}) s of "
                        f"{Path(f).name} overlaps its {other} range [{c * spf:g}, {d * spf:g}) s; test frames "
                        f"must not be trained on (only the leaky 'random' protocol, asked for by name, overlaps)"
                    )


def dataset_split(
    dataset: Dataset,
    protocol: str = "within",
    *,
    obs_len: int = 8,
    pred_len: int = 12,
    stride: int = 1,
    seed: int = 0,
    dt: float | None = None,
    fold: str | None = None,
    test_fraction: float = WITHIN_TEST_FRACTION,
    val_fraction: float = WITHIN_VAL_FRACTION,
    neighbours: bool = False,
    max_neighbours: int = DEFAULT_MAX_NEIGHBOURS,
) -> Split:
    """Train, validation and test windows of a dataset of one's own (see the module docstring).

    Parameters
    ----------
    dataset : Dataset
    protocol : str
        ``within``, ``loo``, ``random`` or ``card``.
    obs_len, pred_len, stride, seed : int
    dt : float, optional
        Window step (s); default the dataset's, else 0.4.
    fold : str, optional
        ``loo``: the file tested on (path, name or stem).
    test_fraction, val_fraction : float
        ``within``: each recording's tested share, and the validating share of the rest
        (``loo`` uses ``val_fraction`` on the training files).
    neighbours : bool
        Give every window its neighbours (:mod:`toolkit.data.neighbours`); default off.
    max_neighbours : int
        Neighbour slots per window.

    Raises
    ------
    ConfigError
        Unknown protocol, missing or unknown fold, a card without ``[split]``,
        fractions outside (0, 1), or test frames overlapping training ones.
    DataMissingError, DataError
        A file cannot be read.
    """
    key = protocol.strip().lower()
    known = (*PROTOCOLS, CARD_PROTOCOL)
    if key not in known:
        raise ConfigError(f"unknown protocol {protocol!r}; known: {', '.join(known)}")
    for label, value in (("test_fraction", test_fraction), ("val_fraction", val_fraction)):
        if not (0.0 < value < 1.0):
            raise ConfigError(f"{label} must lie strictly between 0 and 1, got {value!r}")
    if key == CARD_PROTOCOL and dataset.split is None:
        raise ConfigError(f"dataset {dataset.name!r} has no [split] in a dataset card; use within, loo or random")
    if key == "loo":
        if len(dataset.files) < 2:
            raise ConfigError(f"loo needs a dataset of two or more files; {dataset.name!r} has one (use within)")
        if fold is None:
            raise ConfigError(
                f"loo on dataset {dataset.name!r} needs fold = the file to test on, one of: "
                f"{', '.join(Path(f).stem for f in dataset.files)}"
            )
        test_file = dataset.find_file(fold)
    step = dt if dt is not None else (dataset.dt if dataset.dt is not None else FRAME_DT)
    recs = {f: dataset.load(f, dt=step) for f in dataset.files}
    if key == "random":
        return split_from_recordings(
            dataset.name, key, train=list(recs.values()), test=[], obs_len=obs_len, pred_len=pred_len, seed=seed,
            neighbours=neighbours, max_neighbours=max_neighbours,
        )
    parts: dict[str, list[tuple[str, float, float, float]]] = {"train": [], "val": [], "test": []}
    name = dataset.name
    for f, rec in recs.items():
        lo, hi = _span(rec)
        spf = rec.dt / rec.frame_step  # seconds per frame unit
        if key == "within":
            test_cut = lo + (1.0 - test_fraction) * (hi - lo)
            val_cut = lo + (1.0 - val_fraction) * (test_cut - lo)
            parts["train"].append((f, lo, val_cut, spf))
            parts["val"].append((f, val_cut, test_cut, spf))
            parts["test"].append((f, test_cut, hi, spf))
        elif key == "loo":
            if f == test_file:
                parts["test"].append((f, lo, hi, spf))
            else:
                cut = lo + (1.0 - val_fraction) * (hi - lo)
                parts["train"].append((f, lo, cut, spf))
                parts["val"].append((f, cut, hi, spf))
    if key == "loo":
        name = f"{dataset.name}/{Path(test_file).stem}"
    if key == CARD_PROTOCOL:
        for part, pieces in dataset.split.items():
            for piece in pieces:
                rec = recs[piece.file]
                lo, hi = _span(rec)
                spf = rec.dt / rec.frame_step
                a = lo if piece.start is None else piece.start / spf
                b = hi if piece.end is None else piece.end / spf
                parts[part].append((piece.file, a, b, spf))
    _refuse_overlap(name, key, parts)
    windows = {
        part: Windows.concat(
            [track_windows(recs[f], obs_len, pred_len, stride, frame_range=(a, b), neighbours=neighbours,
                           max_neighbours=max_neighbours) for f, a, b, _ in pieces],
            obs_len=obs_len, pred_len=pred_len, dt=step,
        )
        for part, pieces in parts.items()
    }
    return Split(name, key, windows["train"], windows["val"], windows["test"])
