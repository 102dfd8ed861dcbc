"""The :class:`Windows` type: fixed-length trajectory windows of many agents."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["Windows", "Neighbours", "velocity_features", "ARRAY_FIELDS"]

#: The array fields of :class:`Windows` (its ``neighbours`` hold arrays of their own).
ARRAY_FIELDS = ("obs", "future", "agent", "start_frame", "source")
#: The array fields of :class:`Neighbours`.
NEIGHBOUR_FIELDS = ("obs", "future", "mask", "agent")


def _frozen_copy(value: np.ndarray | None) -> np.ndarray | None:
    """A private copy that cannot be written (``None`` stays ``None``)."""
    if value is None:
        return None
    out = np.array(value, copy=True)
    out.flags.writeable = False
    return out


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
class Neighbours:
    """The other pedestrians around each of ``n`` windows, ``K`` slots per window.

    Slot ``k`` of window ``i`` holds one other pedestrian of the same file at
    the window's frames; slots are ordered nearest first (see
    :mod:`toolkit.data.neighbours` for who is included and how they are
    ranked). Absent steps (the pedestrian is not annotated at that frame, or
    the slot is empty) are ``NaN`` in the positions and ``False`` in ``mask``.

    Parameters
    ----------
    obs : ndarray, shape (n, K, obs_len, 2)
        Observed positions in metres.
    future : ndarray, shape (n, K, pred_len, 2), optional
        True future positions, for evaluation only; ``None`` in what a
        predictor sees (:meth:`Windows.observed`).
    mask : ndarray of bool, shape (n, K, obs_len + pred_len)
        ``True`` where the pedestrian is present; ``(n, K, obs_len)`` when
        ``future`` is ``None``.
    agent : ndarray of str, shape (n, K)
        Identity (``"<file>:<ped_id>"``) per slot, ``""`` for an empty slot.
    """

    obs: np.ndarray
    future: np.ndarray | None
    mask: np.ndarray
    agent: np.ndarray

    def __post_init__(self) -> None:
        obs = np.asarray(self.obs, dtype=np.float64)
        if obs.ndim != 4 or obs.shape[3] != 2:
            raise ValueError(f"Neighbours.obs must have shape (n, K, obs_len, 2), got {obs.shape}")
        n, k, obs_len, _ = obs.shape
        object.__setattr__(self, "obs", obs)
        steps = obs_len
        if self.future is not None:
            fut = np.asarray(self.future, dtype=np.float64)
            if fut.ndim != 4 or fut.shape[:2] != (n, k) or fut.shape[3] != 2:
                raise ValueError(f"Neighbours.future must have shape ({n}, {k}, pred_len, 2), got {fut.shape}")
            object.__setattr__(self, "future", fut)
            steps += fut.shape[2]
        mask = np.asarray(self.mask, dtype=bool)
        if mask.shape != (n, k, steps):
            raise ValueError(f"Neighbours.mask must have shape ({n}, {k}, {steps}), got {mask.shape}")
        object.__setattr__(self, "mask", mask)
        agent = np.asarray(self.agent)
        if agent.shape != (n, k):
            raise ValueError(f"Neighbours.agent must have shape ({n}, {k}), got {agent.shape}")
        object.__setattr__(self, "agent", agent)

    def __len__(self) -> int:
        return self.obs.shape[0]

    @property
    def max_neighbours(self) -> int:
        """Number of slots ``K`` per window."""
        return self.obs.shape[1]

    @property
    def obs_mask(self) -> np.ndarray:
        """Presence at the observed steps, shape ``(n, K, obs_len)``."""
        return self.mask[:, :, : self.obs.shape[2]]

    @property
    def future_mask(self) -> np.ndarray | None:
        """Presence at the future steps, shape ``(n, K, pred_len)``; ``None`` when the future is hidden."""
        return None if self.future is None else self.mask[:, :, self.obs.shape[2]:]

    def observed(self) -> Neighbours:
        """A copy with the observed steps only: no future positions, no future presence."""
        return Neighbours(obs=self.obs.copy(), future=None, mask=self.obs_mask.copy(), agent=self.agent.copy())

    def subset(self, index: np.ndarray) -> Neighbours:
        """The neighbours of the windows selected by ``index`` (array of ints or bools)."""
        return Neighbours(
            obs=self.obs[index],
            future=None if self.future is None else self.future[index],
            mask=self.mask[index],
            agent=self.agent[index],
        )

    def padded(self, k: int) -> Neighbours:
        """The same neighbours with ``k >= K`` slots (new slots empty)."""
        extra = k - self.max_neighbours
        if extra < 0:
            raise ValueError(f"cannot pad {self.max_neighbours} neighbour slots down to {k}")
        if extra == 0:
            return self
        pad = lambda a, fill: np.concatenate(  # noqa: E731
            [a, np.full((a.shape[0], extra) + a.shape[2:], fill, dtype=a.dtype)], axis=1
        )
        return Neighbours(
            obs=pad(self.obs, np.nan),
            future=None if self.future is None else pad(self.future, np.nan),
            mask=pad(self.mask, False),
            agent=pad(self.agent.astype(object), "").astype(str),
        )

    @staticmethod
    def concat(parts: list[Neighbours]) -> Neighbours:
        """Concatenate along windows, padding every part to the largest ``K``."""
        k = max(p.max_neighbours for p in parts)
        parts = [p.padded(k) for p in parts]
        has_future = all(p.future is not None for p in parts)
        if not has_future:
            parts = [p.observed() if p.future is not None else p for p in parts]
        return Neighbours(
            obs=np.concatenate([p.obs for p in parts]),
            future=np.concatenate([p.future for p in parts]) if has_future else None,
            mask=np.concatenate([p.mask for p in parts]),
            agent=np.concatenate([p.agent.astype(object) for p in parts]).astype(str),
        )


@dataclass(frozen=True)
class Windows:
    """A batch of ``n`` trajectory windows.

    Parameters
    ----------
    obs : ndarray, shape (n, obs_len, 2)
        Observed positions in metres.
    future : ndarray, shape (n, pred_len, 2), optional
        True future positions; ``None`` for what a predictor sees at test time.
        A future cut short (the track ended after ``h < pred_len`` steps,
        windows of the ``cvm`` rule) holds NaN after its ``h`` steps; see
        :attr:`future_steps`.
    agent : ndarray of str, shape (n,)
        Pedestrian identity (``"<file>:<ped_id>"``), used to resample
        pedestrians rather than windows.
    start_frame : ndarray of float, shape (n,)
        Frame number of the first observed step.
    source : ndarray of str, shape (n,)
        Name of the file each window comes from.
    dt : float
        Seconds between steps (0.4 for ETH/UCY).
    neighbours : Neighbours, optional
        The other pedestrians at the same frames of the same file (built by
        the windowing functions when asked, ``neighbours=True``); ``None``
        (the default) when not built.
    """

    obs: np.ndarray
    future: np.ndarray | None
    agent: np.ndarray
    start_frame: np.ndarray
    source: np.ndarray
    dt: float = 0.4
    neighbours: Neighbours | None = None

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
        if self.neighbours is not None:
            nb = self.neighbours
            if len(nb) != n or nb.obs.shape[2] != obs.shape[1]:
                raise ValueError(
                    f"Windows.neighbours.obs must have shape ({n}, K, {obs.shape[1]}, 2), got {nb.obs.shape}"
                )
            if nb.future is not None and self.future is not None and nb.future.shape[2] != self.future.shape[1]:
                raise ValueError(
                    f"Windows.neighbours.future must have {self.future.shape[1]} steps, got {nb.future.shape}"
                )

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

    @property
    def future_steps(self) -> np.ndarray:
        """Future steps present in each window, shape ``(n,)`` int: ``pred_len`` unless cut short.

        A future cut short has finite positions for its first ``h`` steps and
        NaN after them; ``h`` is what every metric scores
        (:func:`toolkit.scoring.evaluate.score_forecast`). Zeros when the
        future is hidden.
        """
        if self.future is None:
            return np.zeros(len(self), dtype=np.int64)
        finite = np.isfinite(self.future).all(axis=-1)
        return np.where(finite.all(axis=1), finite.shape[1], np.argmin(finite, axis=1)).astype(np.int64)

    @property
    def cut_short(self) -> bool:
        """Whether some window's future ends before ``pred_len`` steps (see :attr:`future_steps`)."""
        return self.future is not None and bool(np.any(self.future_steps < self.pred_len))

    def horizon_groups(self) -> list[tuple[int, np.ndarray]]:
        """The windows by the number of future steps they have: ``(h, index)`` pairs, ``h`` ascending.

        ``index`` holds the positions (ints) of the windows of ``h`` future
        steps (:attr:`future_steps`); one pair ``(pred_len, all)`` when no
        future is cut short.
        """
        steps = self.future_steps
        return [(int(h), np.flatnonzero(steps == h)) for h in np.unique(steps)]

    def first_steps(self, horizon: int) -> Windows:
        """The same windows with their futures (and neighbours' futures) cut to the first ``horizon`` steps."""
        if self.future is None:
            return self
        nb = self.neighbours
        if nb is not None and nb.future is not None:
            nb = Neighbours(obs=nb.obs, future=nb.future[:, :, :horizon],
                            mask=nb.mask[:, :, : self.obs_len + horizon], agent=nb.agent)
        return replace(self, future=self.future[:, :horizon], neighbours=nb)

    def features(self) -> np.ndarray:
        """Input features ``{x, y, u, v}``, shape ``(n, obs_len, 4)``.

        See :func:`velocity_features`.
        """
        return velocity_features(self.obs, self.dt)

    @property
    def scene_id(self) -> np.ndarray:
        """Scene sequence of each window, shape ``(n,)``, str ``"<source>@<start_frame>"``.

        Windows of one file that start at the same frame cover the same
        frames (the Social-GAN windowing cuts one sequence into one window
        per pedestrian), so they are forecast and scored together as one
        scene.
        """
        return np.char.add(np.char.add(self.source.astype(str), "@"), np.char.mod("%.17g", self.start_frame))

    def observed(self) -> Windows:
        """A copy without the future: all a predictor may see at test time.

        Every array is copied (``obs``, ``agent``, ``start_frame``, ``source``),
        so nothing done to the copy reaches these windows; neighbours keep
        their observed steps only (:meth:`Neighbours.observed`).
        """
        nb = None if self.neighbours is None else self.neighbours.observed()
        return replace(self, obs=self.obs.copy(), future=None, agent=self.agent.copy(),
                       start_frame=self.start_frame.copy(), source=self.source.copy(), neighbours=nb)

    def read_only(self) -> Windows:
        """A private copy whose arrays cannot be written (``writeable=False``), neighbours included.

        What a predictor is handed: an in-place change raises ``ValueError``
        inside the predictor, and nothing it does to the copy reaches these
        windows or any other job sharing them.
        """
        copies = {name: _frozen_copy(getattr(self, name)) for name in ARRAY_FIELDS}
        nb = self.neighbours
        if nb is not None:
            nb = Neighbours(**{name: _frozen_copy(getattr(nb, name)) for name in NEIGHBOUR_FIELDS})
        return replace(self, **copies, neighbours=nb)

    def differences(self, other: Windows) -> list[str]:
        """Names of the arrays (and ``dt``) whose contents differ from ``other``'s; empty when equal."""
        out = []
        pairs = [(name, getattr(self, name), getattr(other, name)) for name in ARRAY_FIELDS]
        if (self.neighbours is None) != (other.neighbours is None):
            out.append("neighbours")
        elif self.neighbours is not None:
            pairs += [(f"neighbours.{name}", getattr(self.neighbours, name), getattr(other.neighbours, name))
                      for name in NEIGHBOUR_FIELDS]
        for name, a, b in pairs:
            if (a is None) != (b is None):
                out.append(name)
            elif a is not None and (a.shape != b.shape or a.dtype != b.dtype
                                    or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f")):
                out.append(name)
        if self.dt != other.dt:
            out.append("dt")
        return out

    def subset(self, index: np.ndarray) -> Windows:
        """The windows selected by ``index`` (array of ints or bools)."""
        return Windows(
            obs=self.obs[index],
            future=None if self.future is None else self.future[index],
            agent=self.agent[index],
            start_frame=self.start_frame[index],
            source=self.source[index],
            dt=self.dt,
            neighbours=None if self.neighbours is None else self.neighbours.subset(index),
        )

    @staticmethod
    def concat(parts: list[Windows], *, obs_len: int = 8, pred_len: int = 12, dt: float = 0.4) -> Windows:
        """Concatenate windows of equal lengths; an empty list gives zero windows.

        Neighbours are kept when every part has them (padded to the largest
        number of slots), else dropped.
        """
        parts = [p for p in parts if len(p) > 0]
        if not parts:
            return Windows.empty(obs_len, pred_len, dt)
        has_future = all(p.future is not None for p in parts)
        has_neighbours = all(p.neighbours is not None for p in parts)
        return Windows(
            obs=np.concatenate([p.obs for p in parts]),
            future=np.concatenate([p.future for p in parts]) if has_future else None,
            agent=np.concatenate([p.agent for p in parts]),
            start_frame=np.concatenate([p.start_frame for p in parts]),
            source=np.concatenate([p.source for p in parts]),
            dt=parts[0].dt,
            neighbours=Neighbours.concat([p.neighbours for p in parts]) if has_neighbours else None,
        )

    @staticmethod
    def empty(obs_len: int, pred_len: int, dt: float = 0.4) -> Windows:
        """Zero windows of the given lengths."""
        return Windows(
            obs=np.zeros((0, obs_len, 2)),
            future=np.zeros((0, pred_len, 2)),
            agent=np.zeros(0, dtype=str),
            start_frame=np.zeros(0),
            source=np.zeros(0, dtype=str),
            dt=dt,
        )

    def fingerprint(self, *, neighbours: bool = True) -> str:
        """A short hash of the contents, to key caches of models trained on them.

        Parameters
        ----------
        neighbours : bool
            Include the neighbours' observed positions (when the windows carry
            them); a model that never reads them keys on the rest alone, so
            its key does not depend on whether they were built.
        """
        import hashlib

        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.obs).tobytes())
        if self.future is not None:
            h.update(np.ascontiguousarray(self.future).tobytes())
        h.update(repr(self.dt).encode())
        if neighbours and self.neighbours is not None:
            h.update(np.ascontiguousarray(np.nan_to_num(self.neighbours.obs, nan=1e300)).tobytes())
        return h.hexdigest()[:16]
