"""How fast each built-in scene walks at its assumed time step (shown by ``data info``).

A scene's median speed is the median length of its annotated steps (between
consecutive frames of one pedestrian's tracks, over the scene's whole files
in ``all_data/``) divided by the window step ``dt`` the toolkit assumes for
the file (0.4 s: ten frames at 25 fps). A step length is what the file
holds; the speed is only as right as that ``dt``: the standard ETH file's
median step of 0.981 m is 2.45 m/s at 0.4 s, but 1.47 m/s (the original
annotation's own median speed) at 0.667 s per step (see docs/data.md, the data
section).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.data.recordings import FRAME_DT, Recording, load_recording
from toolkit.data.scenes import SCENES, file_path

__all__ = ["SceneSpeed", "median_step", "scene_speed", "scene_speeds"]


@dataclass(frozen=True)
class SceneSpeed:
    """The median step of one scene and the speed it is at the assumed step.

    Parameters
    ----------
    scene : str
    median_step : float
        Median step length (m) between consecutive annotated frames of one pedestrian.
    dt : float
        Seconds per annotated step assumed for the scene's files.
    steps : int
        Steps the median is taken over.
    """

    scene: str
    median_step: float
    dt: float
    steps: int

    @property
    def speed(self) -> float:
        """``median_step / dt`` (m/s)."""
        return self.median_step / self.dt


def median_step(recordings: list[Recording]) -> tuple[float, int]:
    """Median step length (m) over every track of ``recordings``, and the number of steps (NaN for none)."""
    steps = [np.linalg.norm(np.diff(t.xy, axis=0), axis=1) for r in recordings for t in r.tracks() if len(t.xy) > 1]
    flat = np.concatenate(steps) if steps else np.zeros(0)
    return (float(np.median(flat)) if len(flat) else float("nan")), int(len(flat))


def scene_speed(data_dir: str | Path, scene: str) -> SceneSpeed:
    """The :class:`SceneSpeed` of a built-in scene over its whole files.

    Raises
    ------
    DataMissingError, DataError
        A file is absent or unreadable.
    """
    files = SCENES[scene].all_files
    recordings = [load_recording(file_path(Path(data_dir), "all_data", stem)) for stem in files]
    step, n = median_step(recordings)
    return SceneSpeed(scene, step, recordings[0].dt if recordings else FRAME_DT, n)


def scene_speeds(data_dir: str | Path) -> dict[str, SceneSpeed]:
    """:func:`scene_speed` of every built-in scene, in the order of :data:`toolkit.data.scenes.SCENES`."""
    return {name: scene_speed(data_dir, name) for name in SCENES}
