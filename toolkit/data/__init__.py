"""Data: reading recordings, cutting windows, the ETH/UCY scenes, datasets of one's own and protocols.

Floors inside: :mod:`~toolkit.data.formats` (CSV, Trajnet++, Stanford Drone
readers) and :mod:`~toolkit.data.resampling` (the window clock) below
:mod:`~toolkit.data.recordings` (reading files), :mod:`~toolkit.data.cutting`
(windows of tracks); :mod:`~toolkit.data.embedded` (the packed ETH/UCY copy)
below :mod:`~toolkit.data.scenes` (ETH/UCY names, data directory, download);
:mod:`~toolkit.data.synthetic` (seeded synthetic scenes);
:mod:`~toolkit.data.datasets` (files, folders, dataset cards, registered
names) and :mod:`~toolkit.data.protocols` (train / validation / test splits)
on top, and :mod:`~toolkit.data.splits` (the one split builder of a run:
:class:`SplitSettings`, :func:`build_split`, built once per process) above them.
"""

from toolkit.data.cutting import social_gan_windows, track_windows
from toolkit.data.datasets import (
    Dataset,
    open_dataset,
    read_card,
    register_dataset,
    registered_datasets,
    unregister_dataset,
)
from toolkit.data.protocols import (
    PROTOCOLS,
    Split,
    dataset_split,
    loo_folds,
    make_split,
    split_by_agent,
    split_from_recordings,
)
from toolkit.data.recordings import (
    FRAME_DT,
    Recording,
    Track,
    infer_frame_step,
    load_recording,
    read_trajectory_file,
    write_recording,
)
from toolkit.data.scenes import (
    SCENES,
    DataLocation,
    SceneFiles,
    locate_data,
    resolve_data_dir,
    scene_files,
)
from toolkit.data.splits import SplitSettings, build_split, clear_split_memo
from toolkit.data.synthetic import synthetic_recording, write_synthetic_data

__all__ = [
    "FRAME_DT",
    "Track",
    "Recording",
    "read_trajectory_file",
    "infer_frame_step",
    "load_recording",
    "write_recording",
    "track_windows",
    "social_gan_windows",
    "synthetic_recording",
    "write_synthetic_data",
    "SCENES",
    "SceneFiles",
    "scene_files",
    "resolve_data_dir",
    "locate_data",
    "DataLocation",
    "Dataset",
    "open_dataset",
    "read_card",
    "register_dataset",
    "registered_datasets",
    "unregister_dataset",
    "PROTOCOLS",
    "Split",
    "make_split",
    "dataset_split",
    "loo_folds",
    "split_from_recordings",
    "split_by_agent",
    "SplitSettings",
    "build_split",
    "clear_split_memo",
]
