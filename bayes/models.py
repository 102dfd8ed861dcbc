"""The three networks of the MC-dropout study, in PyTorch.

Every network maps standardised input features ``(batch, obs_len, 4)`` to
standardised future targets ``(batch, pred_len, 2)``. Dropout is applied by
:func:`seeded_dropout` with an explicit :class:`torch.Generator`: a network
called with ``generator=None`` runs deterministically (dropout off, the
deterministic forecasters), and with a generator it draws fresh dropout masks
from that generator (training, and the stochastic passes of MC dropout).
Masks never come from torch's global random state, so a forecast depends on
its seed only.

Architectures (the paper's description; choices where it is silent are
marked *choice* and are constructor parameters):

``lstm`` — :class:`LSTMEncoderDecoder`
    Two LSTM encoder layers, each followed by dropout and ``tanh``; the last
    output of the second layer (the encoded state) is repeated once per
    future step and fed to one LSTM decoder layer, followed by dropout and a
    linear layer applied to each future step. *Choice*: hidden size 64 for
    all three LSTM layers.
``cnn`` — :class:`CNN1D`
    Three causal 1-D convolutions (128, 64, 64 filters, kernel 5, ReLU), with
    dropout after each of the first two; max-pooling (size 2) followed by
    up-sampling (nearest, back to the observed length); a dense layer
    predicting all future steps at once. *Choice*: the dense layer reads the
    flattened up-sampled sequence (``head="flatten"``). The literal reading
    ``head="time-distributed"`` up-samples to ``pred_len`` steps and applies
    one shared dense layer per step; it makes consecutive future steps that
    come from the same pooled step identical, so it is not the default.
``cnn-lstm`` — :class:`CNNLSTM`
    Two causal 1-D convolutions (128, 64 filters, kernel 5, ReLU), each
    followed by dropout; flatten; the flattened vector is repeated once per
    future step and fed to an LSTM decoder; a linear layer per future step.
    *Choice*: kernel 5 and ReLU as in the 1D CNN, decoder hidden size 64.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from toolkit.errors import ConfigError

__all__ = [
    "ARCHITECTURES",
    "seeded_dropout",
    "TrajectoryNet",
    "LSTMEncoderDecoder",
    "CNN1D",
    "CNNLSTM",
    "build_network",
    "GAUSSIAN_OUTPUTS",
    "CHOLESKY_FLOOR",
    "gaussian_parameters",
    "gaussian_nll",
]

#: Number of input features per observed step: ``{x, y, u, v}``.
N_FEATURES = 4
#: Number of outputs per future step: ``{x, y}``.
N_OUTPUTS = 2
#: Outputs per future step of a heteroscedastic (Gaussian) head: mean ``{x, y}`` and three Cholesky entries.
GAUSSIAN_OUTPUTS = 5
#: Smallest diagonal entry of the predicted Cholesky factor (standardised units).
CHOLESKY_FLOOR = 1e-3


def gaussian_parameters(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and lower Cholesky factor of a heteroscedastic head's outputs.

    The diagonal of the factor is ``softplus(raw) + CHOLESKY_FLOOR``, the
    off-diagonal entry is free, so ``L L^T`` is positive definite.

    Parameters
    ----------
    out : Tensor, shape (..., 5)
        ``mu_x, mu_y, raw_l11, raw_l22, l21``.

    Returns
    -------
    mean : Tensor, shape (..., 2)
    chol : Tensor, shape (..., 2, 2)
        Lower triangular ``[[l11, 0], [l21, l22]]``.
    """
    if out.shape[-1] != GAUSSIAN_OUTPUTS:
        raise ValueError(f"a Gaussian head has {GAUSSIAN_OUTPUTS} outputs per step, got shape {tuple(out.shape)}")
    l11 = F.softplus(out[..., 2]) + CHOLESKY_FLOOR
    l22 = F.softplus(out[..., 3]) + CHOLESKY_FLOOR
    l21 = out[..., 4]
    zero = torch.zeros_like(l11)
    chol = torch.stack([torch.stack([l11, zero], -1), torch.stack([l21, l22], -1)], -2)
    return out[..., :2], chol


def gaussian_nll(out: torch.Tensor, y: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Bivariate Gaussian negative log-likelihood per step of a heteroscedastic head's outputs.

    Parameters
    ----------
    out : Tensor, shape (..., 5)
        Outputs of a Gaussian head (see :func:`bayes.models.gaussian_parameters`).
    y : Tensor, shape (..., 2)
        Targets.
    reduction : {"mean", "sum", "none"}
        Over all steps (``none``: shape ``out.shape[:-1]``).

    Returns
    -------
    Tensor
        In nats per step: ``0.5 |L^-1 (y - mu)|^2 + log l11 + log l22 + log 2 pi``.
    """
    mean, chol = gaussian_parameters(out)
    l11, l21, l22 = chol[..., 0, 0], chol[..., 1, 0], chol[..., 1, 1]
    d = y - mean
    z1 = d[..., 0] / l11
    z2 = (d[..., 1] - l21 * z1) / l22
    nll = 0.5 * (z1 * z1 + z2 * z2) + torch.log(l11) + torch.log(l22) + math.log(2.0 * math.pi)
    if reduction == "none":
        return nll
    return nll.sum() if reduction == "sum" else nll.mean()


def seeded_dropout(x: torch.Tensor, p: float, generator: torch.Generator | None) -> torch.Tensor:
    """Inverted dropout whose mask comes from ``generator``; identity when it is ``None``.

    Parameters
    ----------
    x : Tensor
        Any shape.
    p : float
        Probability of zeroing an element, ``0 <= p < 1``.
    generator : torch.Generator or None
        Source of the Bernoulli mask; ``None`` switches dropout off.

    Returns
    -------
    Tensor
        Same shape as ``x``; kept elements are scaled by ``1 / (1 - p)``.
    """
    if generator is None or p <= 0.0:
        return x
    keep = 1.0 - p
    mask = torch.empty_like(x).bernoulli_(keep, generator=generator)
    return x * mask / keep


class _CausalConv1d(nn.Module):
    """A 1-D convolution padded on the left only: output step ``t`` sees inputs ``<= t``.

    Input and output are ``(batch, channels, time)``.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int):
        super().__init__()
        self.left_pad = kernel_size - 1
        self.conv = nn.Conv1d(in_channels, out_channels, kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(F.pad(x, (self.left_pad, 0)))


class TrajectoryNet(nn.Module):
    """Base class: a network from observed features to future targets.

    Parameters
    ----------
    obs_len, pred_len : int
        Observed and predicted steps the network is built for.
    dropout : float
        Dropout probability ``p``.
    n_outputs : int
        Outputs per future step: 2 (a point, ``{x, y}``), 5 (a Gaussian head,
        see :func:`gaussian_parameters`) or ``5 K`` (``K`` Gaussian heads, the
        modes of a mixture-density network, :mod:`bayes.mdn`).
    """

    arch: str = "?"

    def __init__(self, obs_len: int, pred_len: int, dropout: float, n_outputs: int = N_OUTPUTS):
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ConfigError(f"{self.arch}: dropout must be in [0, 1), got {dropout}")
        if obs_len < 2 or pred_len < 1:
            raise ConfigError(f"{self.arch}: need obs_len >= 2 and pred_len >= 1, got {obs_len}, {pred_len}")
        if n_outputs != N_OUTPUTS and (n_outputs < GAUSSIAN_OUTPUTS or n_outputs % GAUSSIAN_OUTPUTS):
            raise ConfigError(f"{self.arch}: n_outputs must be {N_OUTPUTS} or a multiple of {GAUSSIAN_OUTPUTS} "
                              f"(K Gaussian heads), got {n_outputs}")
        self.obs_len = int(obs_len)
        self.pred_len = int(pred_len)
        self.p = float(dropout)
        self.n_outputs = int(n_outputs)

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Map features to targets.

        Parameters
        ----------
        x : Tensor, shape (batch, obs_len, 4)
            Standardised input features.
        generator : torch.Generator, optional
            Dropout masks are drawn from it; ``None`` runs without dropout.

        Returns
        -------
        Tensor, shape (batch, pred_len, n_outputs)
        """
        return self.outputs_of(self.output(self.features(x, generator)))

    def features(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """What the last layer (``self.output``, a linear layer) reads: the penultimate features.

        Parameters
        ----------
        x : Tensor, shape (batch, obs_len, 4)
        generator : torch.Generator, optional
            As in :meth:`forward`.

        Returns
        -------
        Tensor, shape (batch, n_features) or (batch, pred_len, n_features)
            Flat for a dense layer predicting every step at once, per step for
            a layer applied to each future step.
        """
        raise NotImplementedError

    def outputs_of(self, last: torch.Tensor) -> torch.Tensor:
        """The last layer's output ``(batch, ...)`` arranged as ``(batch, pred_len, n_outputs)``."""
        return last


class LSTMEncoderDecoder(TrajectoryNet):
    """LSTM encoder-decoder: 2 encoder layers (dropout, tanh), 1 decoder layer (dropout), linear per step.

    Parameters
    ----------
    obs_len, pred_len : int
    dropout : float
    hidden_size : int
        Units of each LSTM layer.
    """

    arch = "lstm"

    def __init__(self, obs_len: int, pred_len: int, dropout: float = 0.2, hidden_size: int = 64,
                 n_outputs: int = N_OUTPUTS):
        super().__init__(obs_len, pred_len, dropout, n_outputs)
        self.encoder1 = nn.LSTM(N_FEATURES, hidden_size, batch_first=True)
        self.encoder2 = nn.LSTM(hidden_size, hidden_size, batch_first=True)
        self.decoder = nn.LSTM(hidden_size, hidden_size, batch_first=True)
        self.output = nn.Linear(hidden_size, self.n_outputs)

    def features(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        h, _ = self.encoder1(x)
        h = torch.tanh(seeded_dropout(h, self.p, generator))
        h, _ = self.encoder2(h)
        h = torch.tanh(seeded_dropout(h, self.p, generator))
        encoded = h[:, -1:, :].expand(-1, self.pred_len, -1)
        d, _ = self.decoder(encoded)
        return seeded_dropout(d, self.p, generator)


class CNN1D(TrajectoryNet):
    """1D CNN: 3 causal convolutions (ReLU; dropout after the first two), max-pool, up-sample, dense.

    Parameters
    ----------
    obs_len, pred_len : int
    dropout : float
    filters : sequence of 3 ints
        Filters of the three convolutions.
    kernel_size : int
    pool_size : int
        Max-pooling size (and up-sampling factor back to ``obs_len``).
    head : {"flatten", "time-distributed"}
        ``flatten``: one dense layer from the flattened up-sampled sequence
        to all ``pred_len x 2`` outputs. ``time-distributed``: up-sample to
        ``pred_len`` steps and apply one shared dense layer per step.
    """

    arch = "cnn"

    def __init__(
        self,
        obs_len: int,
        pred_len: int,
        dropout: float = 0.2,
        filters: Sequence[int] = (128, 64, 64),
        kernel_size: int = 5,
        pool_size: int = 2,
        head: str = "flatten",
        n_outputs: int = N_OUTPUTS,
    ):
        super().__init__(obs_len, pred_len, dropout, n_outputs)
        filters = [int(f) for f in filters]
        if len(filters) != 3:
            raise ConfigError(f"cnn: filters must hold 3 numbers, got {filters}")
        if head not in ("flatten", "time-distributed"):
            raise ConfigError(f"cnn: head must be 'flatten' or 'time-distributed', got {head!r}")
        if pool_size < 1 or obs_len // pool_size < 1:
            raise ConfigError(f"cnn: pool_size {pool_size} does not fit obs_len {obs_len}")
        self.head = head
        self.conv1 = _CausalConv1d(N_FEATURES, filters[0], kernel_size)
        self.conv2 = _CausalConv1d(filters[0], filters[1], kernel_size)
        self.conv3 = _CausalConv1d(filters[1], filters[2], kernel_size)
        self.pool = nn.MaxPool1d(pool_size)
        upsampled_len = obs_len if head == "flatten" else pred_len
        self.upsample = nn.Upsample(size=upsampled_len, mode="nearest")
        if head == "flatten":
            self.output = nn.Linear(filters[2] * upsampled_len, pred_len * self.n_outputs)
        else:
            self.output = nn.Linear(filters[2], self.n_outputs)

    def features(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        h = x.transpose(1, 2)  # (batch, features, time)
        h = seeded_dropout(F.relu(self.conv1(h)), self.p, generator)
        h = seeded_dropout(F.relu(self.conv2(h)), self.p, generator)
        h = F.relu(self.conv3(h))
        h = self.upsample(self.pool(h))
        return h.flatten(1) if self.head == "flatten" else h.transpose(1, 2)

    def outputs_of(self, last: torch.Tensor) -> torch.Tensor:
        return last.view(-1, self.pred_len, self.n_outputs) if self.head == "flatten" else last


class CNNLSTM(TrajectoryNet):
    """CNN-LSTM: 2 causal convolutions (ReLU, dropout each), flatten, LSTM decoder, linear per step.

    Parameters
    ----------
    obs_len, pred_len : int
    dropout : float
    filters : sequence of 2 ints
    kernel_size : int
    hidden_size : int
        Units of the LSTM decoder.
    """

    arch = "cnn-lstm"

    def __init__(
        self,
        obs_len: int,
        pred_len: int,
        dropout: float = 0.2,
        filters: Sequence[int] = (128, 64),
        kernel_size: int = 5,
        hidden_size: int = 64,
        n_outputs: int = N_OUTPUTS,
    ):
        super().__init__(obs_len, pred_len, dropout, n_outputs)
        filters = [int(f) for f in filters]
        if len(filters) != 2:
            raise ConfigError(f"cnn-lstm: filters must hold 2 numbers, got {filters}")
        self.conv1 = _CausalConv1d(N_FEATURES, filters[0], kernel_size)
        self.conv2 = _CausalConv1d(filters[0], filters[1], kernel_size)
        self.decoder = nn.LSTM(filters[1] * obs_len, hidden_size, batch_first=True)
        self.output = nn.Linear(hidden_size, self.n_outputs)

    def features(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        h = x.transpose(1, 2)
        h = seeded_dropout(F.relu(self.conv1(h)), self.p, generator)
        h = seeded_dropout(F.relu(self.conv2(h)), self.p, generator)
        flat = h.flatten(1).unsqueeze(1).expand(-1, self.pred_len, -1)
        d, _ = self.decoder(flat)
        return d


ARCHITECTURES: dict[str, type[TrajectoryNet]] = {
    "lstm": LSTMEncoderDecoder,
    "cnn": CNN1D,
    "cnn-lstm": CNNLSTM,
}


def build_network(arch: str, obs_len: int, pred_len: int, **kwargs) -> TrajectoryNet:
    """Instantiate a network by architecture name.

    Parameters
    ----------
    arch : {"lstm", "cnn", "cnn-lstm"}
    obs_len, pred_len : int
    **kwargs
        Constructor arguments of the architecture (``dropout``, sizes).

    Raises
    ------
    ConfigError
        Unknown architecture.
    """
    if arch not in ARCHITECTURES:
        raise ConfigError(f"unknown architecture {arch!r}; known: {', '.join(ARCHITECTURES)}")
    return ARCHITECTURES[arch](obs_len, pred_len, **kwargs)
