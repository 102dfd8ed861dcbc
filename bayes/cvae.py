"""A conditional variational autoencoder of whole future paths (``lstm-cvae``).

The network (:class:`TrajectoryCVAE`) reads the observed past with the input
representation of every network (:class:`bayes.training.Normaliser`: the
standardised ``{x, y, u, v}``, relative, constant-velocity residual and
speed-normalised targets alike) and has four parts:

past encoder
    The two LSTM layers (dropout, ``tanh``) of the ``lstm`` architecture
    (:class:`bayes.models.LSTMEncoderDecoder`); their last output ``h`` is
    the encoding of the past.
prior ``p(z | past)``
    A learned conditional prior: a hidden layer (``tanh``) on ``h`` giving
    the mean and standard deviation of a diagonal Gaussian over the latent
    ``z`` of ``latent_dim`` dimensions (default :data:`DEFAULT_LATENT_DIM`).
    Conditional rather than a fixed ``N(0, I)``: how far the futures spread
    depends on the past (a standing walker, a fast one), and a learned prior
    lets the latent describe that spread per window instead of asking the
    decoder to undo one global scale.
recognition network ``q(z | past, future)``
    Training only: an LSTM over the standardised future targets, its last
    output joined with ``h``, a hidden layer (``tanh``), a diagonal Gaussian.
decoder ``p(future | past, z)``
    ``[h, z]`` repeated once per future step into one LSTM layer, a linear
    layer per step giving a Gaussian head's five outputs
    (:func:`bayes.models.gaussian_parameters`: a mean and a Cholesky factor
    per step, steps independent given ``z``).

Standard deviations are ``softplus(raw) + STD_FLOOR``, so every KL term and
likelihood is finite.

Training objectives (:meth:`TrajectoryCVAE.objective`, reported per step,
the sum over windows divided by ``batch * pred_len`` like the mixture
heads' NLL):

``elbo`` (``variety_k = 1``, the default)
    The negative evidence lower bound of the whole path with one
    reparameterised draw ``z ~ q(z | past, future)``:
    ``-log p(future | past, z) + kl_weight * KL(q || p)``, the KL of two
    diagonal Gaussians in closed form (:func:`gaussian_kl`). ``kl_weight``
    1 (the default) is the ELBO itself; other values are a beta-VAE and no
    longer bound the likelihood.
``variety`` (``variety_k = K >= 2``)
    The best-of-K "variety loss" (Gupta et al. 2018, Social GAN): ``K``
    draws ``z_k ~ p(z | past)`` and the smallest of their paths' negative
    log-likelihoods. It changes what the model learns: it trains the best of
    K prior samples to fit the future (a spread that covers the futures in
    K tries), not the ELBO's likelihood, so its samples are not meant to be
    calibrated. The recognition network and the KL are not used (and the
    recognition network is not built).

Prediction (:func:`cvae_samples`): ``n_samples`` draws ``z ~ p(z | past)``
per window, each decoded and one path drawn from the decoder's Gaussians:
samples of the model's predictive distribution ``p(future | past)``, seeded.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from bayes.models import (
    GAUSSIAN_OUTPUTS,
    N_FEATURES,
    N_OUTPUTS,
    TrajectoryNet,
    gaussian_nll,
    gaussian_parameters,
    seeded_dropout,
)
from toolkit.errors import ConfigError

__all__ = ["DEFAULT_LATENT_DIM", "DEFAULT_CVAE_SAMPLES", "STD_FLOOR", "CVAE_LOSSES", "TrajectoryCVAE", "gaussian_kl",
           "cvae_samples"]

#: Dimensions of the latent ``z`` by default: the futures of a walker vary in few ways (heading, speed, a
#: turn); a dimension the data does not need costs nothing, its posterior falling back to the prior.
DEFAULT_LATENT_DIM = 8
#: Paths drawn per window at prediction by default: the MC-dropout networks' number of passes
#: (``mc_samples`` 30), at least the 20 of best-of-20.
DEFAULT_CVAE_SAMPLES = 30
#: Smallest standard deviation of the prior and the recognition network's Gaussians.
STD_FLOOR = 1e-3
#: The training objectives of a CVAE (:meth:`TrajectoryCVAE.objective`).
CVAE_LOSSES = ("elbo", "variety")


def _std(raw: torch.Tensor) -> torch.Tensor:
    return F.softplus(raw) + STD_FLOOR


def gaussian_kl(mu_q: torch.Tensor, std_q: torch.Tensor, mu_p: torch.Tensor, std_p: torch.Tensor) -> torch.Tensor:
    """``KL(N(mu_q, diag std_q^2) || N(mu_p, diag std_p^2))`` over the last axis, in closed form.

    ``sum_i log(std_p / std_q) + (std_q^2 + (mu_q - mu_p)^2) / (2 std_p^2) - 1/2``.

    Returns
    -------
    Tensor, shape ``mu_q.shape[:-1]``
    """
    ratio = (std_q / std_p) ** 2
    return 0.5 * (ratio + ((mu_q - mu_p) / std_p) ** 2 - 1.0 - torch.log(ratio)).sum(dim=-1)


class TrajectoryCVAE(TrajectoryNet):
    """The CVAE of the module docstring.

    Parameters
    ----------
    obs_len, pred_len : int
    dropout : float
        Dropout after each past-encoder layer and the decoder (training only).
    hidden_size : int
        Units of every LSTM and hidden layer.
    latent_dim : int
        Dimensions of ``z`` (>= 1).
    kl_weight : float
        Weight of ``KL(q || p)`` in the ``elbo`` objective (> 0; 1 is the ELBO).
    variety_k : int
        1: the ``elbo`` objective; K >= 2: the best-of-K ``variety`` loss.

    ``forward(x)`` decodes the prior's mean (one deterministic path's Gaussians,
    ``(batch, pred_len, 5)``); ``forward(x, generator)`` one draw of the prior.
    """

    arch = "lstm-cvae"

    def __init__(self, obs_len: int, pred_len: int, dropout: float = 0.0, hidden_size: int = 64,
                 latent_dim: int = DEFAULT_LATENT_DIM, kl_weight: float = 1.0, variety_k: int = 1):
        super().__init__(obs_len, pred_len, dropout, n_outputs=GAUSSIAN_OUTPUTS)
        check_cvae_params(latent_dim, kl_weight, variety_k, self.arch)
        self.latent_dim, self.kl_weight, self.variety_k = int(latent_dim), float(kl_weight), int(variety_k)
        h = int(hidden_size)
        self.encoder1 = nn.LSTM(N_FEATURES, h, batch_first=True)
        self.encoder2 = nn.LSTM(h, h, batch_first=True)
        self.prior_net = nn.Sequential(nn.Linear(h, h), nn.Tanh(), nn.Linear(h, 2 * self.latent_dim))
        if self.variety_k == 1:
            self.future_encoder = nn.LSTM(N_OUTPUTS, h, batch_first=True)
            self.recognition_net = nn.Sequential(nn.Linear(2 * h, h), nn.Tanh(), nn.Linear(h, 2 * self.latent_dim))
        self.decoder = nn.LSTM(h + self.latent_dim, h, batch_first=True)
        self.output = nn.Linear(h, GAUSSIAN_OUTPUTS)

    @property
    def loss_kind(self) -> str:
        """``elbo`` or ``variety`` (by ``variety_k``)."""
        return "elbo" if self.variety_k == 1 else "variety"

    # --------------------------------------------------------------- parts
    def encode(self, x: torch.Tensor, dropout: torch.Generator | None = None) -> torch.Tensor:
        """The past's encoding ``h`` ``(batch, hidden)`` of features ``(batch, obs_len, 4)``."""
        h, _ = self.encoder1(x)
        h = torch.tanh(seeded_dropout(h, self.p, dropout))
        h, _ = self.encoder2(h)
        return torch.tanh(seeded_dropout(h, self.p, dropout))[:, -1, :]

    def prior(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation ``(batch, latent_dim)`` each of ``p(z | past)``."""
        mu, raw = self.prior_net(h).chunk(2, dim=-1)
        return mu, _std(raw)

    def posterior(self, h: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation of ``q(z | past, future)``; ``y``: the standardised targets."""
        if self.variety_k != 1:
            raise ConfigError(f"{self.arch}: a CVAE trained with the variety loss has no recognition network")
        f, _ = self.future_encoder(y)
        mu, raw = self.recognition_net(torch.cat([h, f[:, -1, :]], dim=-1)).chunk(2, dim=-1)
        return mu, _std(raw)

    def decode(self, h: torch.Tensor, z: torch.Tensor, dropout: torch.Generator | None = None) -> torch.Tensor:
        """Gaussian-head outputs ``(batch, pred_len, 5)`` of the paths of encodings ``h`` and latents ``z``."""
        joined = torch.cat([h, z], dim=-1)[:, None, :].expand(-1, self.pred_len, -1)
        d, _ = self.decoder(joined)
        return self.output(seeded_dropout(d, self.p, dropout))

    def features(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        raise NotImplementedError(f"{self.arch}: the decoder reads a latent; use encode and decode")

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        h = self.encode(x, generator)
        mu, std = self.prior(h)
        z = mu if generator is None else mu + std * _normal(mu.shape, generator, mu)
        return self.decode(h, z, generator)

    # ----------------------------------------------------------- objectives
    def objective(self, x: torch.Tensor, y: torch.Tensor, kind: str, noise: torch.Generator,
                  dropout: torch.Generator | None = None, reduction: str = "mean") -> torch.Tensor:
        """The training objective ``kind`` on features ``x`` and standardised targets ``y``.

        Parameters
        ----------
        x : Tensor, shape (batch, obs_len, 4)
        y : Tensor, shape (batch, pred_len, 2)
        kind : {"elbo", "variety"}
            Must be this network's :attr:`loss_kind`.
        noise : torch.Generator
            Source of the latent draws.
        dropout : torch.Generator, optional
            Source of the dropout masks; ``None`` runs without dropout (validation).
        reduction : {"mean", "sum", "none"}
            ``none``: per window ``(batch,)``; ``sum``: their sum; ``mean``:
            their sum over ``batch * pred_len`` (per step).
        """
        if kind != self.loss_kind:
            raise ConfigError(f"{self.arch}: trained with variety_k={self.variety_k}, its objective is "
                              f"{self.loss_kind!r}, not {kind!r}")
        h = self.encode(x, dropout)
        mu_p, std_p = self.prior(h)
        if kind == "elbo":
            mu_q, std_q = self.posterior(h, y)
            z = mu_q + std_q * _normal(mu_q.shape, noise, mu_q)
            recon = gaussian_nll(self.decode(h, z, dropout), y, reduction="none").sum(dim=-1)
            per_window = recon + self.kl_weight * gaussian_kl(mu_q, std_q, mu_p, std_p)
        else:
            k, b = self.variety_k, h.shape[0]
            z = mu_p + std_p * _normal((k, *mu_p.shape), noise, mu_p)  # (K, batch, latent)
            out = self.decode(h[None].expand(k, -1, -1).reshape(k * b, -1), z.reshape(k * b, -1), dropout)
            recon = gaussian_nll(out, y.repeat(k, 1, 1), reduction="none").sum(dim=-1).view(k, b)
            per_window = recon.min(dim=0).values
        if reduction == "none":
            return per_window
        total = per_window.sum()
        return total if reduction == "sum" else total / max(y[..., 0].numel(), 1)


def _normal(shape, generator: torch.Generator, like: torch.Tensor) -> torch.Tensor:
    return torch.randn(*shape, generator=generator, device=like.device, dtype=like.dtype)


def check_cvae_params(latent_dim, kl_weight, variety_k, name: str) -> None:
    """Raise a one-line ``ConfigError`` naming the first bad CVAE parameter."""
    if isinstance(latent_dim, bool) or not isinstance(latent_dim, (int, np.integer)) or latent_dim < 1:
        raise ConfigError(f"{name}: latent_dim must be an integer >= 1, got {latent_dim!r}")
    if isinstance(variety_k, bool) or not isinstance(variety_k, (int, np.integer)) or variety_k < 1:
        raise ConfigError(f"{name}: variety_k must be an integer >= 1 (1: the ELBO; K >= 2: the best-of-K "
                          f"variety loss), got {variety_k!r}")
    try:
        weight = float(kl_weight)
    except (TypeError, ValueError):
        weight = math.nan
    if not weight > 0 or not math.isfinite(weight):
        raise ConfigError(f"{name}: kl_weight must be a positive number, got {kl_weight!r}")


def cvae_samples(net: TrajectoryCVAE, x: torch.Tensor, n_samples: int, seed: int,
                 rows_per_call: int = 1024) -> np.ndarray:
    """``n_samples`` paths per window from the predictive ``p(future | past)``, standardised, dropout off.

    Per window and sample: ``z ~ p(z | past)``, decoded, and one draw per
    step from the decoder's Gaussian ``N(mu, L L^T)``. Every draw comes from
    one :class:`torch.Generator` seeded with ``seed`` (on the device of
    ``x``), the windows taken in calls of about ``rows_per_call`` rows: the
    same seed and windows give the same numbers.

    Returns
    -------
    ndarray, shape (n, n_samples, pred_len, 2)
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
        raise ConfigError(f"{net.arch}: n_samples must be an integer >= 1, got {n_samples!r}")
    n, s = x.shape[0], int(n_samples)
    out = np.empty((n, s, net.pred_len, N_OUTPUTS), dtype=np.float32)
    if n == 0:
        return out
    generator = torch.Generator(device=x.device).manual_seed(int(seed))
    windows_per_call = max(1, rows_per_call // s)
    with torch.no_grad():
        for start in range(0, n, windows_per_call):
            h = net.encode(x[start:start + windows_per_call])
            m = h.shape[0]
            mu, std = net.prior(h)
            z = mu + std * _normal((s, *mu.shape), generator, mu)  # (S, m, latent)
            decoded = net.decode(h[None].expand(s, -1, -1).reshape(s * m, -1), z.reshape(s * m, -1))
            mean, chol = gaussian_parameters(decoded)
            eps = _normal((*mean.shape, 1), generator, mean)
            paths = (mean + (chol @ eps).squeeze(-1)).view(s, m, net.pred_len, N_OUTPUTS)
            out[start:start + m] = paths.transpose(0, 1).cpu().numpy()
    return out
