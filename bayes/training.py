"""Input representation, normalisation and the training loop of the networks.

Representation (``relative=True``, the default)
    Inputs are the features ``{x, y, u, v}`` of :meth:`Windows.features`
    (backward-difference velocities) with the positions taken relative to
    the last observed position; targets are the future positions relative
    to that same position. A forecast is therefore invariant to where in the
    scene a pedestrian walks, and the network only learns motion. With
    ``relative=False`` inputs and targets are absolute coordinates.
    With ``cv_residual=True`` (off by default, not in the paper) the targets
    are the future positions minus the constant-velocity extrapolation of
    the last observed step, so the network learns corrections to constant
    velocity; this helps where the training pedestrians walk at other
    speeds than the test ones (ETH under ``within``).
    With ``speed_norm=True`` (off by default, not in the paper; needs
    ``relative``) every window's positions relative to its last observation,
    its velocity features and its targets are divided by the window's speed
    scale, its mean observed step length floored at
    :data:`toolkit.speed.SPEED_FLOOR` (:func:`toolkit.speed.speed_scale`), so
    the network sees and predicts motion in "mean observed steps" and a
    window walked twice as fast gets twice the offsets and four times the
    covariances. It combines with ``cv_residual`` (the constant-velocity
    extrapolation is taken in the same units).
    Either way, every input channel and every target channel is standardised
    with the mean and standard deviation of the *training* windows.

Training recipe (the paper's, as defaults)
    Adam (learning rate ``1e-3``), mean squared error on the standardised
    targets (a heteroscedastic head: the bivariate Gaussian negative
    log-likelihood instead, ``TrainConfig.loss``), mini-batches of 32 shuffled each epoch, up to 100 epochs,
    validation loss after every epoch (dropout off), ``ReduceLROnPlateau``
    on the validation loss (factor 0.5 after 5 epochs without improvement),
    early stopping after ``patience`` (default 10) epochs without
    improvement, restoring the weights of the best epoch.

Randomness: the weight initialisation, the order of mini-batches and the
dropout masks all derive from one training seed, through a forked torch
random state, a NumPy generator and a :class:`torch.Generator`; torch's
global random state is left as it was. On one CPU and thread count, the
same seed gives the same weights.

Device: training runs where the network's parameters are (``net.to(device)``
before :func:`train_network`); the windows, the batch order and the dropout
generator follow it, by one code path for every device. The weights are
initialised on the CPU whatever the device, so a seed starts every device
from the same network.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from bayes.cvae import CVAE_LOSSES
from bayes.mdn import mdn_nll
from bayes.models import TrajectoryNet, gaussian_nll
from toolkit.data.protocols import split_by_agent
from toolkit.errors import ConfigError
from toolkit.progress import report_phase
from toolkit.speed import SPEED_FLOOR, speed_scale
from toolkit.windows import Windows

__all__ = [
    "Normaliser",
    "TrainConfig",
    "TrainReport",
    "LOSSES",
    "gaussian_nll",
    "holdout_validation",
    "train_network",
    "network_device",
    "compiled",
    "VAL_FRACTION",
]

log = logging.getLogger(__name__)

#: Training losses: ``mse`` for point heads, ``gaussian_nll`` for heteroscedastic (Gaussian) heads,
#: ``mdn_nll`` for mixture-density heads (:mod:`bayes.mdn`), ``elbo`` and ``variety`` for the CVAE
#: (:mod:`bayes.cvae`; the network computes them from its inputs *and* targets, :data:`OBJECTIVE_LOSSES`).
LOSSES = ("mse", "gaussian_nll", "mdn_nll", *CVAE_LOSSES)
#: Losses a network computes itself (``net.objective(x, y, kind, noise, dropout, reduction)``): they read the
#: targets (a recognition network) and draw latents, from the training generator, and in validation from a
#: generator seeded afresh at every evaluation (:data:`VALIDATION_SEED_OFFSET`), so that every epoch's
#: validation loss is the same draw's and the numbers stay deterministic.
OBJECTIVE_LOSSES = frozenset(CVAE_LOSSES)
#: The validation draws of an objective loss are seeded ``seed + VALIDATION_SEED_OFFSET``.
VALIDATION_SEED_OFFSET = 2
#: Share of the training windows held out for validation when a split has none.
VAL_FRACTION = 0.10
_MIN_STD = 1e-6


@dataclass
class Normaliser:
    """Maps windows to standardised network inputs/targets and network outputs back to metres.

    Parameters
    ----------
    relative : bool
        Positions relative to the last observed position (see the module docstring).
    feature_mean, feature_std : ndarray, shape (4,)
        Per-channel statistics of the input features ``{x, y, u, v}``.
    target_mean, target_std : ndarray, shape (2,)
        Per-channel statistics of the targets.
    cv_residual : bool
        Targets relative to the constant-velocity extrapolation.
    speed_norm : bool
        Positions, velocities and targets in units of each window's speed
        scale (:func:`toolkit.speed.speed_scale`); needs ``relative``.
    speed_floor : float
        The floor (m/s) of that scale, :data:`toolkit.speed.SPEED_FLOOR` when
        fitted; kept with the statistics so a stored model keeps its units.
    """

    relative: bool
    feature_mean: np.ndarray
    feature_std: np.ndarray
    target_mean: np.ndarray
    target_std: np.ndarray
    cv_residual: bool = False
    speed_norm: bool = False
    speed_floor: float = SPEED_FLOOR

    def __post_init__(self) -> None:
        if self.speed_norm and not self.relative:
            raise ConfigError("speed_norm needs relative=True: the speed units are of positions relative to "
                              "the last observation")

    # ------------------------------------------------------------- building
    @classmethod
    def fit(cls, train: Windows, relative: bool = True, cv_residual: bool = False,
            speed_norm: bool = False) -> Normaliser:
        """Statistics of training windows (with futures).

        Parameters
        ----------
        train : Windows
            ``(n, obs_len, 2)`` observed and ``(n, pred_len, 2)`` future positions, ``n >= 1``.
        relative, cv_residual, speed_norm : bool
        """
        if len(train) == 0 or train.future is None:
            raise ConfigError("normalisation needs at least one training window with its future")
        if speed_norm and not relative:
            raise ConfigError("speed_norm needs relative=True: the speed units are of positions relative to "
                              "the last observation")
        scale = speed_scale(train.obs, train.dt) if speed_norm else None
        feats = _raw_features(train, relative, scale)
        targets = _raw_targets(train.obs, train.future, relative, cv_residual, scale)
        return cls(
            relative=bool(relative),
            cv_residual=bool(cv_residual),
            speed_norm=bool(speed_norm),
            speed_floor=SPEED_FLOOR,
            feature_mean=feats.reshape(-1, feats.shape[-1]).mean(axis=0),
            feature_std=np.maximum(feats.reshape(-1, feats.shape[-1]).std(axis=0), _MIN_STD),
            target_mean=targets.reshape(-1, 2).mean(axis=0),
            target_std=np.maximum(targets.reshape(-1, 2).std(axis=0), _MIN_STD),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (lists of floats); the speed fields only when ``speed_norm`` is on."""
        out = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}
        if not self.speed_norm:
            del out["speed_norm"], out["speed_floor"]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Normaliser:
        """Inverse of :meth:`to_dict`."""
        return cls(
            relative=bool(data["relative"]),
            feature_mean=np.asarray(data["feature_mean"], dtype=np.float64),
            feature_std=np.asarray(data["feature_std"], dtype=np.float64),
            target_mean=np.asarray(data["target_mean"], dtype=np.float64),
            target_std=np.asarray(data["target_std"], dtype=np.float64),
            cv_residual=bool(data.get("cv_residual", False)),
            speed_norm=bool(data.get("speed_norm", False)),
            speed_floor=float(data.get("speed_floor", SPEED_FLOOR)),
        )

    # ------------------------------------------------------------- mapping
    def window_scale(self, obs: np.ndarray, dt: float) -> np.ndarray | None:
        """Speed scale (m) of each window, ``(n,)``, under ``speed_norm``; ``None`` without it.

        Parameters
        ----------
        obs : ndarray, shape (n, obs_len, 2)
        dt : float
            Seconds per step of the windows.
        """
        return speed_scale(obs, dt, self.speed_floor) if self.speed_norm else None

    def inputs(self, windows: Windows) -> torch.Tensor:
        """Standardised input features, float32 tensor of shape ``(n, obs_len, 4)``."""
        raw = _raw_features(windows, self.relative, self.window_scale(windows.obs, windows.dt))
        feats = (raw - self.feature_mean) / self.feature_std
        return torch.from_numpy(np.ascontiguousarray(feats, dtype=np.float32))

    def targets(self, windows: Windows) -> torch.Tensor:
        """Standardised targets, float32 tensor of shape ``(n, pred_len, 2)``."""
        raw = _raw_targets(windows.obs, windows.future, self.relative, self.cv_residual,
                           self.window_scale(windows.obs, windows.dt))
        return torch.from_numpy(np.ascontiguousarray((raw - self.target_mean) / self.target_std, dtype=np.float32))

    def _scale_of(self, obs: np.ndarray, dt: float | None, what: str) -> np.ndarray | None:
        if not self.speed_norm:
            return None
        if dt is None:
            raise ConfigError(f"{what}: a speed-normalised model needs the windows' dt to map back to metres")
        return speed_scale(obs, dt, self.speed_floor)

    def to_world(self, outputs: np.ndarray, obs: np.ndarray, dt: float | None = None) -> np.ndarray:
        """Network outputs back to positions in metres.

        Parameters
        ----------
        outputs : ndarray, shape (n, ..., horizon, 2)
            Standardised outputs; any axes between the window and the step
            axes (e.g. MC passes) are broadcast.
        obs : ndarray, shape (n, obs_len, 2)
            Observed positions of the same windows.
        dt : float, optional
            Seconds per step of the windows; needed under ``speed_norm``
            (the outputs are in units of each window's speed scale).

        Returns
        -------
        ndarray, same shape as ``outputs``, float64
        """
        world = np.asarray(outputs, dtype=np.float64) * self.target_std + self.target_mean
        scale = self._scale_of(obs, dt, "to_world")
        if scale is not None:
            # speed units: the targets are the relative (or constant-velocity residual) offsets over the scale
            world = world * scale.reshape(-1, *([1] * (world.ndim - 1)))
        if self.cv_residual:
            base = _cv_extrapolation(obs, world.shape[-2])
            return world + base.reshape(base.shape[0], *([1] * (world.ndim - 3)), *base.shape[1:])
        if self.relative:
            last = obs[:, -1, :]
            world = world + last.reshape(last.shape[0], *([1] * (world.ndim - 2)), 2)
        return world

    def cov_to_world(self, cov: np.ndarray, obs: np.ndarray | None = None, dt: float | None = None) -> np.ndarray:
        """Covariances of standardised outputs as covariances in square metres.

        Positions are ``s * (target_std * output + shift)`` (``s`` = 1, or
        the window's speed scale under ``speed_norm``), so a covariance
        ``C`` of the outputs is ``s^2 D C D`` in the world,
        ``D = diag(target_std)`` (the shift, relative or constant-velocity,
        adds nothing).

        Parameters
        ----------
        cov : ndarray, shape (n, ..., 2, 2)
            With the window axis first when ``speed_norm`` is on.
        obs : ndarray, shape (n, obs_len, 2), optional
        dt : float, optional
            The windows and their step (s); needed under ``speed_norm``.

        Returns
        -------
        ndarray, same shape, float64
        """
        std = np.asarray(self.target_std, dtype=np.float64)
        world = np.asarray(cov, dtype=np.float64) * std[:, None] * std[None, :]
        if self.speed_norm:
            if obs is None:
                raise ConfigError("cov_to_world: a speed-normalised model needs the windows to map back to metres")
            scale = self._scale_of(obs, dt, "cov_to_world")
            world = world * (scale ** 2).reshape(-1, *([1] * (world.ndim - 1)))
        return world

    def scale_squared(self, obs: np.ndarray, dt: float) -> np.ndarray:
        """``s^2`` per window ``(n,)``: the factor of covariances in the world (ones without ``speed_norm``)."""
        scale = self._scale_of(obs, dt, "scale_squared")
        return np.ones(len(obs)) if scale is None else scale ** 2


def _raw_features(windows: Windows, relative: bool, scale: np.ndarray | None = None) -> np.ndarray:
    """Features ``(n, obs_len, 4)``; positions relative to the last one, all four divided by ``scale`` ``(n,)``.

    The velocity features are linear in the positions, so dividing them by
    the scale gives the features of the scaled track.
    """
    feats = windows.features()
    if relative:
        feats = feats.copy()
        feats[:, :, :2] -= windows.obs[:, -1:, :]
    if scale is not None:
        feats = feats / scale[:, None, None]
    return feats


def _cv_extrapolation(obs: np.ndarray, steps: int) -> np.ndarray:
    """Constant-velocity positions ``(n, steps, 2)`` from the last observed step of ``obs`` ``(n, obs_len, 2)``."""
    step = obs[:, -1, :] - obs[:, -2, :]
    return obs[:, -1:, :] + step[:, None, :] * np.arange(1, steps + 1)[None, :, None]


def _raw_targets(obs: np.ndarray, future: np.ndarray | None, relative: bool, cv_residual: bool = False,
                 scale: np.ndarray | None = None) -> np.ndarray:
    """Targets ``(n, pred_len, 2)``: relative, absolute or constant-velocity residuals; divided by ``scale`` ``(n,)``.

    With a scale the targets are relative by definition (``relative`` must be
    True), and the constant-velocity residual of the scaled track is the
    scaled residual.
    """
    if future is None:
        raise ConfigError("targets need windows with their futures")
    if cv_residual:
        targets = future - _cv_extrapolation(obs, future.shape[1])
    else:
        targets = future - obs[:, -1:, :] if relative else np.array(future, dtype=np.float64)
    return targets if scale is None else targets / scale[:, None, None]


# ----------------------------------------------------------------- splitting
def holdout_validation(train: Windows, seed: int, fraction: float = VAL_FRACTION) -> tuple[Windows, Windows]:
    """Hold out about ``fraction`` of the training windows for validation.

    Whole pedestrians are held out (a seeded permutation of the agents,
    taken until ``floor(fraction * n)`` windows are reached; see
    :func:`toolkit.data.protocols.split_by_agent`), so that the overlapping
    windows of one pedestrian do not land on both sides. With a single
    pedestrian, the last windows are held out instead.

    Parameters
    ----------
    train : Windows
    seed : int
    fraction : float

    Returns
    -------
    (Windows, Windows)
        The remaining training windows and the validation windows (possibly empty
        when there are fewer than 10 windows).
    """
    return split_by_agent(train, n_windows=int(math.floor(fraction * len(train))), order="random", seed=seed)


# ------------------------------------------------------------------ training
@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of the training loop.

    Parameters
    ----------
    epochs : int
        Maximum epochs (0: keep the initial weights).
    batch_size : int
    lr : float
        Adam's initial learning rate.
    patience : int
        Epochs without validation improvement before stopping.
    lr_patience : int
        Epochs without improvement before the learning rate is reduced.
    lr_factor : float
        Factor of each learning-rate reduction.
    seed : int
    loss : {"mse", "gaussian_nll", "mdn_nll", "elbo", "variety"}
        Mean squared error of a point head, the bivariate Gaussian
        negative log-likelihood per step of a heteroscedastic head, the
        mixture negative log-likelihood of the whole path of a
        mixture-density head (:func:`bayes.mdn.mdn_nll`), or a CVAE's
        negative ELBO or best-of-K variety loss
        (:meth:`bayes.cvae.TrajectoryCVAE.objective`), all on the
        standardised targets.
    compile : bool
        Run the training steps through :func:`torch.compile` (off by
        default; compiling costs seconds to minutes per network before the
        first step; see ``bench/train.py``).
    """

    epochs: int = 100
    batch_size: int = 32
    lr: float = 1e-3
    patience: int = 10
    lr_patience: int = 5
    lr_factor: float = 0.5
    seed: int = 0
    loss: str = "mse"
    compile: bool = False

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise ConfigError(f"loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if self.epochs < 0:
            raise ConfigError(f"epochs must be >= 0, got {self.epochs}")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")
        if not self.lr > 0:
            raise ConfigError(f"lr must be positive, got {self.lr}")
        if self.patience < 1 or self.lr_patience < 0:
            raise ConfigError(f"patience must be >= 1 and lr_patience >= 0, got {self.patience}, {self.lr_patience}")
        if not 0 < self.lr_factor < 1:
            raise ConfigError(f"lr_factor must be in (0, 1), got {self.lr_factor}")


@dataclass
class TrainReport:
    """What happened during training (JSON-able)."""

    epochs_run: int = 0
    best_epoch: int = 0
    best_val_loss: float = float("nan")
    final_train_loss: float = float("nan")
    final_lr: float = float("nan")
    stopped_early: bool = False
    monitored: str = "val"
    train_seconds: float = 0.0
    history: list[dict[str, float]] = field(default_factory=list)


def _loss(out: torch.Tensor, y: torch.Tensor, kind: str, reduction: str = "mean") -> torch.Tensor:
    """The training loss ``kind`` (see :data:`LOSSES`); ``sum`` sums over elements (mse) or steps (nll)."""
    if kind == "gaussian_nll":
        return gaussian_nll(out, y, reduction)
    if kind == "mdn_nll":
        return mdn_nll(out, y, reduction)
    return F.mse_loss(out, y, reduction=reduction)


def network_device(net: torch.nn.Module) -> torch.device:
    """The device of ``net``'s parameters (the CPU for a network without any)."""
    first = next(net.parameters(), None)
    return first.device if first is not None else torch.device("cpu")


def compiled(fn, enabled: bool):
    """``torch.compile(fn)`` when ``enabled``, else ``fn`` itself.

    ``fn`` is a network (the compiled one shares its parameters) or a function of tensors.
    """
    return torch.compile(fn) if enabled else fn


def _mean_over_chunks(loss_sum, x: torch.Tensor, y: torch.Tensor, kind: str, chunk: int, total: Any = 0.0) -> Any:
    """Mean loss per element (mse) or per step (nll) of the windows ``x``, ``y``, ``chunk`` windows at a time.

    ``loss_sum(x_chunk, y_chunk)`` is the summed loss of a chunk (a float, or a tensor of one sum per
    ensemble member), added to ``total``; no gradients are recorded.
    """
    with torch.no_grad():
        for start in range(0, x.shape[0], chunk):
            total += loss_sum(x[start:start + chunk], y[start:start + chunk])
    units = y.numel() if kind == "mse" else y[..., 0].numel()
    return total / max(units, 1)


def _mean_loss(net: TrajectoryNet, x: torch.Tensor, y: torch.Tensor, chunk: int = 4096,
               kind: str = "mse", seed: int = 0) -> float:
    """The loss ``kind`` per element or step of ``x``, ``y`` with dropout off (an objective loss's latents drawn
    from a generator seeded ``seed + VALIDATION_SEED_OFFSET``)."""
    if kind in OBJECTIVE_LOSSES:
        noise = torch.Generator(device=x.device).manual_seed(int(seed) + VALIDATION_SEED_OFFSET)
        return _mean_over_chunks(lambda xc, yc: float(net.objective(xc, yc, kind, noise, None, reduction="sum")),
                                 x, y, kind, chunk)
    return _mean_over_chunks(lambda xc, yc: float(_loss(net(xc), yc, kind, reduction="sum")), x, y, kind, chunk)


def _step_loss(step, xb: torch.Tensor, yb: torch.Tensor, kind: str, generator: torch.Generator) -> torch.Tensor:
    """The mean training loss of a mini-batch; ``step`` is the (compiled) network, or its objective for an
    objective loss, the latents and the dropout masks then both drawn from ``generator``."""
    if kind in OBJECTIVE_LOSSES:
        return step(xb, yb, kind, generator, generator)
    return _loss(step(xb, generator), yb, kind)


def _on_device(module: torch.nn.Module, x_train: torch.Tensor, y_train: torch.Tensor, x_val: torch.Tensor | None,
               y_val: torch.Tensor | None) -> tuple[torch.device, torch.Tensor, torch.Tensor, Any, Any, bool]:
    """The device of ``module``, the windows moved to it, and whether a non-empty validation set is given."""
    device = network_device(module)
    has_val = x_val is not None and y_val is not None and x_val.shape[0] > 0
    if has_val:
        x_val, y_val = x_val.to(device), y_val.to(device)
    return device, x_train.to(device), y_train.to(device), x_val, y_val, has_val


@dataclass
class _EarlyStopping:
    """Early stopping on the monitored loss: the best epoch so far and the epochs without improvement since."""

    patience: int
    best_loss: Any = math.inf
    best_epoch: int = 0
    bad_epochs: int = 0

    def improved(self, epoch: int, loss: Any) -> bool:
        """Record ``epoch``'s monitored loss; whether it is the best so far (the first epoch always is)."""
        if epoch == 1 or loss < self.best_loss:
            self.best_loss, self.best_epoch, self.bad_epochs = loss, epoch, 0
            return True
        self.bad_epochs += 1
        return False

    @property
    def stop(self) -> bool:
        return self.bad_epochs >= self.patience


def _record_epoch(report: TrainReport, entry: dict[str, Any], epochs: int, has_val: bool) -> None:
    """Add an epoch's ``entry`` (``epoch``, ``loss``, ``val_loss``, ...) to the history and report the phase."""
    report.history.append(entry)
    report_phase("training", step=entry["epoch"], total=epochs, loss=entry["loss"],
                 val_loss=entry["val_loss"] if has_val else None)


def train_network(
    net: TrajectoryNet,
    x_train: torch.Tensor,
    y_train: torch.Tensor,
    x_val: torch.Tensor | None,
    y_val: torch.Tensor | None,
    config: TrainConfig,
    *,
    desc: str = "train",
) -> TrainReport:
    """Train ``net`` in place by the recipe of the module docstring; restore its best weights.

    Parameters
    ----------
    net : TrajectoryNet
        Trained on the device of its parameters.
    x_train : Tensor, shape (n, obs_len, 4)
    y_train : Tensor, shape (n, pred_len, 2)
    x_val, y_val : Tensor, optional
        Validation inputs and targets; when absent or empty the training loss
        is monitored instead. Moved to the network's device.
    config : TrainConfig
    desc : str
        Label of the log messages.

    Returns
    -------
    TrainReport

    Each epoch is reported as the phase ``training`` (epoch, epochs, training
    and validation loss) through :func:`toolkit.progress.report_phase`.
    """
    t0 = time.perf_counter()
    device, x_train, y_train, x_val, y_val, has_val = _on_device(net, x_train, y_train, x_val, y_val)
    report = TrainReport(monitored="val" if has_val else "train")
    order_rng = np.random.default_rng(config.seed)
    dropout_gen = torch.Generator(device=device).manual_seed(int(config.seed) + 1)
    step_net = compiled(net.objective if config.loss in OBJECTIVE_LOSSES else net, config.compile)
    optimiser = torch.optim.Adam(net.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimiser, mode="min", factor=config.lr_factor, patience=config.lr_patience
    )
    n = x_train.shape[0]
    net.train()
    # the initial weights are only kept when no epoch runs (epochs=0)
    stopping = _EarlyStopping(config.patience)
    if config.epochs == 0:
        stopping.best_loss = (_mean_loss(net, x_val, y_val, kind=config.loss, seed=config.seed) if has_val
                              else _mean_loss(net, x_train, y_train, kind=config.loss, seed=config.seed))
    best_state = copy.deepcopy(net.state_dict())
    report_phase("training", total=config.epochs)
    for epoch in range(1, config.epochs + 1):
        perm = torch.from_numpy(order_rng.permutation(n)).to(device)
        running, seen = 0.0, 0
        for start in range(0, n, config.batch_size):
            idx = perm[start:start + config.batch_size]
            xb, yb = x_train[idx], y_train[idx]
            optimiser.zero_grad(set_to_none=True)
            loss = _step_loss(step_net, xb, yb, config.loss, dropout_gen)
            loss.backward()
            optimiser.step()
            running += loss.detach().item() * idx.numel()
            seen += idx.numel()
        train_loss = running / max(seen, 1)
        monitored = _mean_loss(net, x_val, y_val, kind=config.loss, seed=config.seed) if has_val else train_loss
        scheduler.step(monitored)
        report.epochs_run, report.final_train_loss = epoch, train_loss
        if stopping.improved(epoch, monitored):
            best_state = copy.deepcopy(net.state_dict())
        _record_epoch(report, {"epoch": epoch, "loss": train_loss, "val_loss": monitored}, config.epochs, has_val)
        log.info("%s epoch %d: loss %.4f, %s loss %.4f", desc, epoch, train_loss, report.monitored, monitored)
        if stopping.stop:
            report.stopped_early = True
            break
    net.load_state_dict(best_state)
    net.eval()
    best_loss, best_epoch = stopping.best_loss, stopping.best_epoch
    report.best_epoch, report.best_val_loss = best_epoch, float(best_loss)
    report.final_lr = float(optimiser.param_groups[0]["lr"])
    report.train_seconds = time.perf_counter() - t0
    log.debug("%s: %d epochs, best %s loss %.4g at epoch %d (%.1f s)", desc, report.epochs_run,
              report.monitored, best_loss, best_epoch, report.train_seconds)
    return report
