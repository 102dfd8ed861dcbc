"""Evaluation protocols on the real ETH/UCY data (toolkit.data.protocols).

* ``within`` and ``loo`` never let a test frame into training;
* ``random`` is flagged leaky (and the leak check does find its leaks);
* ``loo`` test windows are exactly those of the public Social-GAN loader rule,
  recomputed here by an independent, deliberately plain loop.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.data.protocols import make_split
from toolkit.data.scenes import SCENES
from toolkit.windows import Windows

SCENE_NAMES = ["eth", "hotel", "univ", "zara1", "zara2"]
OBS_LEN, PRED_LEN = 8, 12
SEQ_LEN = OBS_LEN + PRED_LEN
FRAME_STEP = 10.0


@pytest.fixture(scope="module")
def splits(data_dir):
    cache: dict[tuple[str, str], object] = {}

    def get(scene: str, protocol: str):
        if (scene, protocol) not in cache:
            cache[scene, protocol] = make_split(scene, protocol, data_dir=data_dir)
        return cache[scene, protocol]

    return get


def recording_of(source: str) -> str:
    """The recording a file part comes from: ``biwi_eth_train`` -> ``biwi_eth``."""
    for suffix in ("_train", "_val"):
        if source.endswith(suffix):
            return source[: -len(suffix)]
    return source


def window_frames(w: Windows) -> np.ndarray:
    """Frame numbers of every step, shape ``(n, obs_len + pred_len)``."""
    return w.start_frame[:, None] + FRAME_STEP * np.arange(w.obs_len + w.pred_len)[None, :]


RECORDING_IDS = {stem: i for i, stem in enumerate(sorted(f for sc in SCENES.values() for f in sc.all_files))}


def frame_triples(w: Windows) -> np.ndarray:
    """``(recording, pedestrian, frame)`` of every step of every window, encoded as
    sorted unique integers ``(recording_id * 10**6 + 10 * ped) * 10**6 + frame``."""
    frames = window_frames(w).astype(np.int64)
    recs = np.array([RECORDING_IDS[recording_of(str(s))] for s in w.source], dtype=np.int64)
    peds = np.array([round(10 * float(str(a).split(":", 1)[1])) for a in w.agent], dtype=np.int64)
    assert frames.size == 0 or (frames.max() < 10**6 and peds.max() < 10**6)
    return np.unique(((recs * 10**6 + peds) * 10**6)[:, None] + frames)


def shared_triples(a: Windows, b: Windows) -> np.ndarray:
    """The ``(recording, pedestrian, frame)`` keys present in both ``a`` and ``b``."""
    return np.intersect1d(frame_triples(a), frame_triples(b), assume_unique=True)


def frames_inside_training_spans(test: Windows, training: Windows) -> int:
    """How many distinct (recording, frame) of ``test`` lie inside a training window's
    frame span ``[start, start + (seq_len - 1) * step]`` of the same recording."""
    hits = 0
    test_frames = window_frames(test)
    test_recs = np.array([recording_of(str(s)) for s in test.source])
    train_recs = np.array([recording_of(str(s)) for s in training.source])
    span = (training.obs_len + training.pred_len - 1) * FRAME_STEP
    for rec in np.unique(test_recs):
        frames = np.unique(test_frames[test_recs == rec])
        starts = training.start_frame[train_recs == rec]
        if starts.size == 0:
            continue
        inside = (frames[:, None] >= starts[None, :]) & (frames[:, None] <= starts[None, :] + span)
        hits += int(inside.any(axis=1).sum())
    return hits


@pytest.mark.parametrize("scene", SCENE_NAMES)
def test_within_test_frames_never_in_training(scene, splits):
    split = splits(scene, "within")
    assert not split.leaky
    assert min(len(split.train), len(split.val), len(split.test)) > 0
    test_recs = {recording_of(str(s)) for s in split.test.source}
    assert test_recs == set(SCENES[scene].test_files)
    # the same recordings train and test, in disjoint time ranges
    assert {recording_of(str(s)) for s in split.train.source} == test_recs
    for part in (split.train, split.val):
        assert frames_inside_training_spans(split.test, part) == 0
        assert shared_triples(split.test, part).size == 0
    # validation comes after training: no validation frame inside a training window either
    assert frames_inside_training_spans(split.val, split.train) == 0


@pytest.mark.parametrize("scene", SCENE_NAMES)
def test_loo_trains_on_other_scenes_only(scene, splits):
    split = splits(scene, "loo")
    assert not split.leaky
    test_files = set(SCENES[scene].test_files)
    assert {recording_of(str(s)) for s in split.test.source} == test_files
    for part in (split.train, split.val):
        assert len(part) > 0
        assert not {recording_of(str(s)) for s in part.source} & test_files
        assert frames_inside_training_spans(split.test, part) == 0
        assert shared_triples(split.test, part).size == 0


def test_random_is_flagged_leaky_and_does_leak(splits):
    split = splits("eth", "random")
    assert split.leaky
    assert not splits("eth", "within").leaky and not splits("eth", "loo").leaky
    # the checks above would catch it: overlapping windows land on both sides
    assert frames_inside_training_spans(split.test, split.train) > 0
    assert shared_triples(split.test, split.train).size > 0


def test_within_uses_the_train_and_val_parts(splits, data_dir):
    split = splits("zara1", "within")
    assert set(split.train.source) == {"crowds_zara01_train"} == set(split.val.source)
    assert set(split.test.source) == {"crowds_zara01_val"}
    assert split.train.start_frame.max() < split.val.start_frame.min()


# ------------------------------------------------ Social-GAN reference rule
def read_rows_plainly(path: Path) -> list[tuple[float, float, float, float]]:
    rows = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            parts = line.split()
            if parts:
                rows.append(tuple(float(p) for p in parts))
    return rows


def social_gan_reference(path: Path, obs_len: int = OBS_LEN, pred_len: int = PRED_LEN,
                         skip: int = 1, min_ped: int = 1):
    """Windows of one file by the public Social-GAN ``TrajectoryDataset`` rule, as a plain loop.

    Returns
    -------
    list of (start_frame, ped_id, ndarray (seq_len, 2), list of frames)
    """
    seq_len = obs_len + pred_len
    rows = read_rows_plainly(path)
    frames = sorted({r[0] for r in rows})
    rows_of_frame: dict[float, list[tuple[float, float, float, float]]] = {f: [] for f in frames}
    for r in rows:
        rows_of_frame[r[0]].append(r)
    position_of_frame = {f: i for i, f in enumerate(frames)}
    out = []
    for idx in range(0, len(frames) - seq_len + 1, skip):
        rows_of_ped: dict[float, list[tuple[float, float, float, float]]] = {}
        for f in frames[idx: idx + seq_len]:
            for r in rows_of_frame[f]:
                rows_of_ped.setdefault(r[1], []).append(r)
        kept = []
        for ped in sorted(rows_of_ped):
            ped_rows = sorted(rows_of_ped[ped], key=lambda r: r[0])
            first = position_of_frame[ped_rows[0][0]] - idx
            last = position_of_frame[ped_rows[-1][0]] - idx + 1
            if first != 0 or last - first != seq_len or len(ped_rows) != seq_len:
                continue
            coords = np.array([[r[2], r[3]] for r in ped_rows])
            kept.append((frames[idx], ped, coords, [r[0] for r in ped_rows]))
        if len(kept) > min_ped:
            out.extend(kept)
    return out


@pytest.mark.parametrize("scene", SCENE_NAMES)
def test_loo_test_windows_follow_the_social_gan_rule(scene, splits, data_dir):
    reference = []
    for stem in SCENES[scene].test_files:
        reference.extend((stem, *w) for w in social_gan_reference(data_dir / "all_data" / f"{stem}.txt"))
    test = splits(scene, "loo").test
    assert len(test) == len(reference)
    assert [str(s) for s in test.source] == [r[0] for r in reference]
    np.testing.assert_array_equal(test.start_frame, [r[1] for r in reference])
    assert [str(a).split(":", 1)[1] for a in test.agent] == [str(int(r[2])) for r in reference]
    coords = np.stack([r[3] for r in reference])
    np.testing.assert_array_equal(test.obs, coords[:, :OBS_LEN])
    np.testing.assert_array_equal(test.future, coords[:, OBS_LEN:])
    # the rule may join frames across annotation gaps; none of these test windows
    # does, so their frames are start_frame + 10 k (as the leak checks assume)
    np.testing.assert_array_equal(np.array([r[4] for r in reference]), window_frames(test))


def test_reference_rule_on_a_hand_made_file(tmp_path):
    # Frames 0..40 (5 unique), seq_len 3: blocks start at 0, 1, 2.
    # ped 1 at every frame; ped 2 at 0..20; ped 3 at 20..40; ped 4 at 0, 20 only.
    lines = []
    for f in range(0, 50, 10):
        lines.append(f"{f}\t1\t{f}\t0")
    lines += [f"{f}\t2\t{f}\t1" for f in (0, 10, 20)]
    lines += [f"{f}\t3\t{f}\t2" for f in (20, 30, 40)]
    lines += [f"{f}\t4\t{f}\t3" for f in (0, 20)]
    path = tmp_path / "hand.txt"
    path.write_text("\n".join(sorted(lines, key=lambda s: float(s.split()[0]))) + "\n")
    got = [(start, ped) for start, ped, _, _ in social_gan_reference(path, obs_len=2, pred_len=1)]
    # block 0 (0..20): peds 1, 2 -> kept; block 1 (10..30): ped 1 only -> dropped;
    # block 2 (20..40): peds 1, 3 -> kept
    assert got == [(0.0, 1.0), (0.0, 2.0), (20.0, 1.0), (20.0, 3.0)]


@pytest.mark.parametrize("scene", ["eth", "zara1"])
def test_loo_stride_is_the_social_gan_skip(scene, data_dir):
    test = make_split(scene, "loo", data_dir=data_dir, stride=2).test
    stem = SCENES[scene].test_files[0]
    reference = social_gan_reference(data_dir / "all_data" / f"{stem}.txt", skip=2)
    assert len(test) == len(reference)
    np.testing.assert_array_equal(test.start_frame, [r[0] for r in reference])
    np.testing.assert_array_equal(test.obs, np.stack([r[2][:OBS_LEN] for r in reference]))
