"""The :class:`Windows` type: fixed-length trajectory windows of many agents."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["Windows", "velocity_features", "ARRAY_FIELDS"]

#: The array fields of :class:`Windows`.
ARRAY_FIELDS = ("obs", "future", "agent", "start_frame", "source")


def velocity_features(obs: np.ndarray, dt: float) -> np.ndarray:
    """Input features ``{x, y, u, v}`` of observed positions.

    Velocities are **backward** differences, ``u_t = (x_t - x_{t-1}) / dt``,
    so the feature at step ``t >= 1`` depends only on positions at steps
    ``<= t``; step 0 has no predecessor and repeats the velocity of step 1
    (an observed position). Nothing here can see a future position.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
        Observed positions, ``obs_len >= 2``.
    dt : float
        Seconds between steps.

    Returns
    -------
    ndarray, shape (n, obs_len, 4)
    """
    obs = np.asarray(obs, dtype=np.float64)
    if obs.ndim != 3 or obs.shape[2] != 2 or obs.shape[1] < 2:
        raise ValueError(f"observed positions must have shape (n, obs_len>=2, 2), got {obs.shape}")
    vel = np.empty_like(obs)
    vel[:, 1:] = (obs[:, 1:] - obs[:, :-1]) / dt
    vel[:, 0] = vel[:, 1]
    return np.concatenate([obs, vel], axis=2)


@dataclass(frozen=True)
class Windows:
    """A batch of ``n`` trajectory windows.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
        Observed positions in metres.
    future : ndarray, shape (n, pred_len, 2), optional
        True future positions; ``None`` for what a predictor sees at test time.
    agent : ndarray of str, shape (n,)
        Pedestrian identity (``"<file>:<ped_id>"``), used to resample
        pedestrians rather than windows.
    start_frame : ndarray of float, shape (n,)
        Frame number of the first observed step.
    source : ndarray of str, shape (n,)
        Name of the file each window comes from.
    dt : float
        Seconds between steps (0.4 for ETH/UCY).
    """

    obs: np.ndarray
    future: np.ndarray | None
    agent: np.ndarray
    start_frame: np.ndarray
    source: np.ndarray
    dt: float = 0.4

    def __post_init__(self) -> None:
        obs = np.asarray(self.obs, dtype=np.float64)
        if obs.ndim != 3 or obs.shape[2] != 2:
            raise ValueError(f"Windows.obs must have shape (n, obs_len, 2), got {obs.shape}")
        object.__setattr__(self, "obs", obs)
        n = obs.shape[0]
        if self.future is not None:
            fut = np.asarray(self.future, dtype=np.float64)
            if fut.ndim != 3 or fut.shape[0] != n or fut.shape[2] != 2:
                raise ValueError(
                    f"Windows.future must have shape ({n}, pred_len, 2), got {fut.shape}"
                )
            object.__setattr__(self, "future", fut)
        for name in ("agent", "start_frame", "source"):
            value = np.asarray(getattr(self, name))
            if value.shape != (n,):
                raise ValueError(f"Windows.{name} must have shape ({n},), got {value.shape}")
            object.__setattr__(self, name, value)
        if not (self.dt > 0):
            raise ValueError(f"Windows.dt must be positive, got {self.dt}")

    def __len__(self) -> int:
        return self.obs.shape[0]

    @property
    def obs_len(self) -> int:
        """Number of observed steps."""
        return self.obs.shape[1]

    @property
    def pred_len(self) -> int:
        """Number of future steps (0 when the future is hidden)."""
        return 0 if self.future is None else self.future.shape[1]

    def features(self) -> np.ndarray:
        """Input features ``{x, y, u, v}``, shape ``(n, obs_len, 4)``.

        See :func:`velocity_features`.
        """
        return velocity_features(self.obs, self.dt)

    def observed(self) -> "Windows":
        """A copy without the future: all a predictor may see at test time.

        Every array is copied (``obs``, ``agent``, ``start_frame``, ``source``),
        so nothing done to the copy reaches these windows.
        """
        return replace(self, obs=self.obs.copy(), future=None, agent=self.agent.copy(),
                       start_frame=self.start_frame.copy(), source=self.source.copy())

    def read_only(self) -> "Windows":
        """A private copy whose arrays cannot be written (``writeable=False``).

        What a predictor is handed: an in-place change raises ``ValueError``
        inside the predictor, and nothing it does to the copy reaches these
        windows or any other job sharing them.
        """
        arrays = {name: getattr(self, name) for name in ARRAY_FIELDS}
        copies = {}
        for name, value in arrays.items():
            if value is None:
                copies[name] = None
                continue
            value = np.array(value, copy=True)
            value.flags.writeable = False
            copies[name] = value
        return replace(self, **copies)

    def differences(self, other: "Windows") -> list[str]:
        """Names of the arrays (and ``dt``) whose contents differ from ``other``'s; empty when equal."""
        out = []
        for name in ARRAY_FIELDS:
            a, b = getattr(self, name), getattr(other, name)
            if (a is None) != (b is None):
                out.append(name)
            elif a is not None and (a.shape != b.shape or a.dtype != b.dtype or not np.array_equal(a, b)):
                out.append(name)
        if self.dt != other.dt:
            out.append("dt")
        return out

    def subset(self, index: np.ndarray) -> "Windows":
        """The windows selected by ``index`` (array of ints or bools)."""
        return Windows(
            obs=self.obs[index],
            future=None if self.future is None else self.future[index],
            agent=self.agent[index],
            start_frame=self.start_frame[index],
            source=self.source[index],
            dt=self.dt,
        )

    @staticmethod
    def concat(parts: "list[Windows]", *, obs_len: int = 8, pred_len: int = 12, dt: float = 0.4) -> "Windows":
        """Concatenate windows of equal lengths; an empty list gives zero windows."""
        parts = [p for p in parts if len(p) > 0]
        if not parts:
            return Windows.empty(obs_len, pred_len, dt)
        has_future = all(p.future is not None for p in parts)
        return Windows(
            obs=np.concatenate([p.obs for p in parts]),
            future=np.concatenate([p.future for p in parts]) if has_future else None,
            agent=np.concatenate([p.agent for p in parts]),
            start_frame=np.concatenate([p.start_frame for p in parts]),
            source=np.concatenate([p.source for p in parts]),
            dt=parts[0].dt,
        )

    @staticmethod
    def empty(obs_len: int, pred_len: int, dt: float = 0.4) -> "Windows":
        """Zero windows of the given lengths."""
        return Windows(
            obs=np.zeros((0, obs_len, 2)),
            future=np.zeros((0, pred_len, 2)),
            agent=np.zeros(0, dtype=str),
            start_frame=np.zeros(0),
            source=np.zeros(0, dtype=str),
            dt=dt,
        )

    def fingerprint(self) -> str:
        """A short hash of the contents, to key caches of models trained on them."""
        import hashlib

        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.obs).tobytes())
        if self.future is not None:
            h.update(np.ascontiguousarray(self.future).tobytes())
        h.update(repr(self.dt).encode())
        return h.hexdigest()[:16]
