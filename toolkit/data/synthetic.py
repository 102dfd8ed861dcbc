"""Seeded synthetic scenes of constant-velocity walkers with known noise (offline demos and tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.data.recordings import FRAME_DT, Recording, write_recording
from toolkit.data.scenes import SCENES
from toolkit.errors import ConfigError

__all__ = ["synthetic_recording", "write_synthetic_data"]


def synthetic_recording(
    n_agents: int = 40,
    n_steps: int = 40,
    *,
    process_std: float = 0.05,
    measurement_std: float = 0.05,
    speed: tuple[float, float] = (0.8, 1.6),
    dt: float = FRAME_DT,
    seed: int = 0,
    name: str = "synthetic",
    stagger: bool = True,
) -> Recording:
    """A seeded scene of constant-velocity walkers with Gaussian noise of known size.

    Each walker follows the discrete white-noise-acceleration model of a
    Kalman filter with state ``[x, y, vx, vy]``: per step, the state moves by
    ``F = [[I, dt I], [0, I]]`` and receives Gaussian process noise whose
    covariance is ``process_std**2 * Q(dt)`` with
    ``Q(dt) = [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`` per axis (``process_std``
    is the standard deviation of the acceleration, m/s^2); the recorded
    position adds white measurement noise of standard deviation
    ``measurement_std`` (m) per axis.

    Parameters
    ----------
    n_agents, n_steps : int
        Walkers and steps per walker.
    process_std : float
        Acceleration noise standard deviation (m/s^2).
    measurement_std : float
        Position measurement noise standard deviation (m).
    speed : (float, float)
        Range of initial speeds (m/s); headings are uniform.
    dt : float
        Seconds between steps.
    seed : int
    name : str
    stagger : bool
        Start walkers at different frames, so that several are on screen at once.

    Returns
    -------
    Recording
    """
    rng = np.random.default_rng(seed)
    rows = []
    for a in range(n_agents):
        heading = rng.uniform(0, 2 * np.pi)
        v = rng.uniform(*speed) * np.array([np.cos(heading), np.sin(heading)])
        p = rng.uniform(-10, 10, size=2)
        start = int(rng.integers(0, max(n_steps // 2, 1))) if stagger else 0
        for t in range(n_steps):
            acc = rng.standard_normal(2) * process_std
            p = p + v * dt + 0.5 * acc * dt**2
            v = v + acc * dt
            z = p + rng.standard_normal(2) * measurement_std
            rows.append((float((start + t) * 10), float(a + 1), z[0], z[1]))
    arr = np.asarray(rows)
    arr = arr[np.lexsort((arr[:, 1], arr[:, 0]))]
    return Recording(name=name, rows=arr, frame_step=10.0, dt=dt)


def write_synthetic_data(
    root: str | Path, *, n_agents: int = 30, n_steps: int = 60, seed: int = 0,
    process_std: float = 0.05, measurement_std: float = 0.05, force: bool = False,
) -> Path:
    """Write a synthetic data directory with the layout and file names of ETH/UCY.

    Every file of every scene holds seeded constant-velocity walkers
    (:func:`toolkit.data.synthetic.synthetic_recording`); ``train/`` and ``val/`` hold
    the first 60 % and the last 40 % of each file's frames (every walker
    is present throughout, so both parts hold whole windows). For offline demos
    and tests: every command runs on it with ``--data-dir ROOT``.

    Parameters
    ----------
    force : bool
        Replace files of these names that are there already (else refused).

    Returns
    -------
    Path
        ``root``.

    Raises
    ------
    ConfigError
        Without ``force``, when ``root`` holds a file of one of these names
        already (real data, perhaps): nothing is written.
    """
    root = Path(root)
    stems = [s for sc in SCENES.values() for s in sc.all_files]
    targets = [root / "all_data" / f"{stem}.txt" for stem in stems]
    targets += [root / part / f"{stem}_{part}.txt" for stem in stems for part in ("train", "val")]
    there = [t for t in targets if t.exists() or t.is_symlink()]
    if there and not force:
        raise ConfigError(f"{root} holds {there[0].relative_to(root)} already ({len(there)} of the "
                          f"{len(targets)} files it would write); nothing written (--force replaces them)")
    for i, stem in enumerate(stems):
        rec = synthetic_recording(n_agents=n_agents, n_steps=n_steps, seed=seed * 1000 + i, name=stem,
                                  process_std=process_std, measurement_std=measurement_std, stagger=False)
        frames = np.unique(rec.rows[:, 0])
        cut = frames[int(0.6 * len(frames))]
        write_recording(rec, root / "all_data" / f"{stem}.txt")
        for part, mask in (("train", rec.rows[:, 0] < cut), ("val", rec.rows[:, 0] >= cut)):
            sub = Recording(f"{stem}_{part}", rec.rows[mask], rec.frame_step, rec.dt)
            write_recording(sub, root / part / f"{stem}_{part}.txt")
    return root
