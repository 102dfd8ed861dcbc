"""Mixture-density heads: ``K`` whole-path Gaussian modes with weights, for every architecture (``-mdn`` names).

A mixture-density network (:class:`MixtureDensityNet`) wraps one of the three
architectures of :mod:`bayes.models`, built with ``K`` heteroscedastic heads
instead of one: per future step and mode the five outputs of a Gaussian head
(mean ``{x, y}`` and the Cholesky entries of :func:`bayes.models.gaussian_parameters`),
so that each mode is a Gaussian over the whole horizon exactly as a ``-het``
head's (steps independent given the mode: a block-diagonal joint covariance).
A linear layer on the same penultimate features (their mean over the future
steps where they are per step) gives the ``K`` logits of the modes' weights,
one set per window: the weights belong to whole paths, not to steps.

With ``rank`` r > 0 both read a linear bottleneck of width r instead of the
penultimate features (the last layer is then a rank-r map, the product of
two linear layers). The CNN's flatten head needs it: its last layer maps 512
features to all ``pred_len x 5 K`` outputs at once, so that five modes make
it five times the heteroscedastic head's (153 600 weights against 30 720);
with ``r = 64`` (the width of its last convolution) the whole network has
117 000 weights against the ``-het`` network's 95 000, and it trains at
about 1.2x its cost per epoch instead of 1.5x (``bench/train.py``). The
recurrent architectures' last layer reads 64 features per step and keeps
full rank.

The network's output per step is ``K * 6`` numbers: the ``K * 5`` Gaussian
outputs, mode-major, then the ``K`` logits (repeated on every step, so the
output keeps the ``(batch, pred_len, n_outputs)`` shape every network has).

Training minimises the mixture's negative log-likelihood of the whole true
path (:func:`mdn_nll`): ``-log sum_k w_k prod_t N(y_t; mu_kt, S_kt)``, with
``log w = log_softmax(logits)`` and the sum by log-sum-exp (stable at any
scale), reported per step (divided by the horizon) so that its numbers read
like the ``-het`` heads' Gaussian NLL. The forecast (:func:`mdn_forecast`) is
the mixture itself (:class:`toolkit.mixture.GaussianMixture`, in metres): its
moments, paths drawn from it, and its exact log-density for ``mixture_nll``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from bayes.models import GAUSSIAN_OUTPUTS, TrajectoryNet, build_network, gaussian_nll, gaussian_parameters
from toolkit.errors import ConfigError
from toolkit.forecast import Forecast
from toolkit.mixture import GaussianMixture

__all__ = ["DEFAULT_MODES", "DEFAULT_CNN_RANK", "MixtureDensityNet", "build_mdn", "check_mdn_rank", "mdn_nll",
           "mdn_outputs", "mdn_components", "mdn_forecast", "modes_of"]

#: Modes ``K`` of a mixture-density head by default (the ``modes`` parameter of the ``-mdn`` names).
DEFAULT_MODES = 5
#: The rank of the CNN flatten head's mixture layer by default (the ``mdn_rank`` of ``cnn-mdn``; 0 is full rank).
DEFAULT_CNN_RANK = 64
#: Outputs per future step and mode: a Gaussian head's five, plus the mode's logit (repeated per step).
OUTPUTS_PER_MODE = GAUSSIAN_OUTPUTS + 1


def modes_of(n_outputs: int) -> int:
    """The number of modes ``K`` of a mixture-density output of ``n_outputs = 6 K`` per step."""
    if n_outputs % OUTPUTS_PER_MODE or n_outputs < OUTPUTS_PER_MODE:
        raise ValueError(f"a mixture-density head has {OUTPUTS_PER_MODE} K outputs per step, got {n_outputs}")
    return n_outputs // OUTPUTS_PER_MODE


class MixtureDensityNet(TrajectoryNet):
    """An architecture of :mod:`bayes.models` with ``K`` Gaussian heads and a weight per mode.

    Parameters
    ----------
    base : TrajectoryNet
        The architecture, built with ``n_outputs = 5 K`` (its last layer gives the modes' Gaussians).
    modes : int
        ``K``.
    rank : int
        0: the Gaussian layer and the weights' layer read the base network's
        penultimate features; r > 0: both read a linear bottleneck of width r
        (see the module docstring).

    The output is ``(batch, pred_len, 6 K)`` (see the module docstring).
    """

    def __init__(self, base: TrajectoryNet, modes: int, rank: int = 0):
        self.arch = base.arch
        if base.n_outputs != GAUSSIAN_OUTPUTS * int(modes):
            raise ConfigError(f"{base.arch}: a mixture-density head of {modes} modes needs a base network of "
                              f"{GAUSSIAN_OUTPUTS * int(modes)} outputs per step, got {base.n_outputs}")
        super().__init__(base.obs_len, base.pred_len, base.p, n_outputs=base.n_outputs)
        self.n_outputs = OUTPUTS_PER_MODE * int(modes)
        self.modes = int(modes)
        self.rank = int(rank)
        self.base = base
        if self.rank:
            self.bottleneck = nn.Linear(base.output.in_features, self.rank)
            base.output = nn.Linear(self.rank, base.output.out_features)
        self.output = base.output
        self.weights_head = nn.Linear(self.output.in_features, self.modes)

    @property
    def p(self) -> float:
        """The base network's dropout probability."""
        return self.base.p

    @p.setter
    def p(self, value: float) -> None:
        if "base" in self._modules:
            self.base.p = float(value)

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        features = self.features(x, generator)
        gaussians = self.base.outputs_of(self.output(features))  # (batch, pred_len, 5 K)
        pooled = features.mean(dim=1) if features.dim() == 3 else features
        logits = self.weights_head(pooled)  # (batch, K)
        return torch.cat([gaussians, logits[:, None, :].expand(-1, self.pred_len, -1)], dim=-1)

    def features(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        features = self.base.features(x, generator)
        return self.bottleneck(features) if self.rank else features


def check_mdn_rank(rank, what: str) -> int:
    """``rank`` as an int when it is an integer >= 0 (0: full rank).

    Raises
    ------
    ConfigError
        Anything else, in one line naming ``what``.
    """
    if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)) or rank < 0:
        raise ConfigError(f"{what}: mdn_rank must be an integer >= 0 (0: full rank), got {rank!r}")
    return int(rank)


def build_mdn(arch: str, obs_len: int, pred_len: int, modes: int, rank: int = 0, **kwargs) -> MixtureDensityNet:
    """A mixture-density network of ``modes`` modes on architecture ``arch`` (``kwargs``: its parameters).

    ``rank``: 0, full rank; r > 0, the modes' layers read a bottleneck of width r (:class:`MixtureDensityNet`).

    Raises
    ------
    ConfigError
        ``modes`` below 1, ``rank`` below 0, or an unknown architecture.
    """
    if int(modes) < 1:
        raise ConfigError(f"{arch}-mdn: modes must be >= 1, got {modes}")
    rank = check_mdn_rank(rank, f"{arch}-mdn")
    kwargs = {k: v for k, v in kwargs.items() if k != "n_outputs"}
    base = build_network(arch, obs_len, pred_len, n_outputs=GAUSSIAN_OUTPUTS * int(modes), **kwargs)
    return MixtureDensityNet(base, int(modes), rank)


def mdn_outputs(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The Gaussian outputs and the logits of a mixture-density output.

    Parameters
    ----------
    out : Tensor, shape (..., pred_len, 6 K)

    Returns
    -------
    gaussians : Tensor, shape (..., pred_len, K, 5)
        Each mode's Gaussian-head outputs per step (:func:`bayes.models.gaussian_parameters`).
    logits : Tensor, shape (..., K)
        The modes' weight logits (those of the first step; every step repeats them).
    """
    k = modes_of(out.shape[-1])
    gaussians = out[..., : GAUSSIAN_OUTPUTS * k].reshape(*out.shape[:-1], k, GAUSSIAN_OUTPUTS)
    return gaussians, out[..., 0, GAUSSIAN_OUTPUTS * k:]


def mdn_nll(out: torch.Tensor, y: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Negative log-likelihood of whole true paths under a mixture-density output, stable by log-sum-exp.

    Parameters
    ----------
    out : Tensor, shape (batch, pred_len, 6 K)
    y : Tensor, shape (batch, pred_len, 2)
        Standardised targets.
    reduction : {"mean", "sum", "none"}
        ``none``: ``-log p(path)`` per window ``(batch,)``; ``sum``: their
        sum; ``mean``: their sum over ``batch * pred_len`` (nats per step,
        as :func:`bayes.training.gaussian_nll` of a ``-het`` head).

    Returns
    -------
    Tensor
    """
    gaussians, logits = mdn_outputs(out)
    per_step = gaussian_nll(gaussians, y[..., None, :], reduction="none")  # (batch, pred_len, K)
    log_path = -per_step.sum(dim=-2)  # (batch, K)
    nll = -torch.logsumexp(F.log_softmax(logits, dim=-1) + log_path, dim=-1)  # (batch,)
    if reduction == "none":
        return nll
    total = nll.sum()
    return total if reduction == "sum" else total / max(y[..., 0].numel(), 1)


def mdn_components(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights, means and covariances of mixture-density outputs, in standardised units.

    Parameters
    ----------
    raw : ndarray, shape (n, pred_len, 6 K)

    Returns
    -------
    weights : ndarray, shape (n, K)
        Softmax of the logits (float64).
    means : ndarray, shape (n, K, pred_len, 2)
    covs : ndarray, shape (n, K, pred_len, 2, 2)
        ``L L^T`` of each mode's Cholesky factor per step.
    """
    out = torch.from_numpy(np.ascontiguousarray(raw))
    gaussians, logits = mdn_outputs(out)
    mean, chol = gaussian_parameters(gaussians)  # (n, pred_len, K, 2), (n, pred_len, K, 2, 2)
    cov = (chol @ chol.transpose(-1, -2)).double().numpy()
    weights = torch.softmax(logits.double(), dim=-1).numpy()
    return weights, np.moveaxis(mean.double().numpy(), 2, 1), np.moveaxis(cov, 2, 1)


def mdn_forecast(raw: np.ndarray, normaliser, obs: np.ndarray, horizon: int, n_samples: int,
                 seed: int, dt: float | None = None) -> Forecast:
    """The forecast of mixture-density outputs: the Gaussian mixture in metres, its moments and samples.

    Parameters
    ----------
    raw : ndarray, shape (n, pred_len, 6 K)
        Outputs of a :class:`MixtureDensityNet` (dropout off).
    normaliser : bayes.training.Normaliser
        Maps standardised means and covariances to metres (relative,
        constant-velocity residual and speed-normalised targets alike).
    obs : ndarray, shape (n, obs_len, 2)
        Observed positions of the windows.
    horizon : int
        Steps forecast (the first ``horizon`` of ``pred_len``).
    n_samples, seed : int
        Paths drawn from the mixture (:meth:`toolkit.forecast.Forecast.from_mixture`).
    dt : float, optional
        Seconds per step of the windows (needed under ``speed_norm``).

    Returns
    -------
    Forecast
        With ``mixture`` set: weights ``(n, K)``, means ``(n, K, horizon, 2)``,
        covariances ``(n, K, horizon, 2, 2)``.
    """
    weights, means, covs = mdn_components(raw)
    means = normaliser.to_world(means, obs, dt)[:, :, :horizon]
    covs = normaliser.cov_to_world(covs, obs, dt)[:, :, :horizon]
    return Forecast.from_mixture(GaussianMixture(means, covs, weights), n_samples, seed)
