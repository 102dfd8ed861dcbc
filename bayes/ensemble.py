"""Deep ensembles of the networks, trained as one vectorised model.

An :class:`Ensemble` holds ``M`` networks of one architecture, member ``m``
initialised from its own seed :func:`member_seed` ``(seed, m)``.
:func:`train_ensemble` trains all members at once as one wide network with
grouped weights: their parameters are stacked
(:func:`torch.func.stack_module_state`) and
:func:`torch.func.functional_call` runs the architecture's own ``forward``
on a copy whose layers are grouped over the members (a batched matrix
product per linear layer, one convolution with ``groups=M`` per convolution,
the LSTM cell unrolled over the steps with batched matrix products), every
member on its own mini-batch stacked along the batch axis.
(``torch.func.vmap`` has no batching rule for the fused LSTM kernel.)

Each member follows the recipe of :func:`bayes.training.train_network` with
the seed :func:`member_seed` ``(seed, m)``: its own batch order (a NumPy
generator of that seed), Adam (the update of :class:`torch.optim.Adam`, through
torch's fused kernel, one call per learning rate; a learning rate per member),
``ReduceLROnPlateau`` and early stopping on its
own validation loss; a member that stops is frozen and its best weights are
restored at the end. Training the members one by one with
:func:`train_network` gives the same members up to floating-point rounding.
Members train without dropout (the masks of :func:`bayes.models.seeded_dropout`
would need one generator per member). Training runs on the device of the
members' parameters, like :func:`bayes.training.train_network`.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import replace

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, stack_module_state
from torch.nn import functional as F

from bayes.models import TrajectoryNet, build_network
from bayes.training import (
    TrainConfig,
    TrainReport,
    _EarlyStopping,
    _loss,
    _mean_over_chunks,
    _on_device,
    _record_epoch,
    compiled,
)
from toolkit.errors import ConfigError
from toolkit.progress import report_phase

__all__ = ["Ensemble", "TRAINING_REVISION", "member_seed", "train_ensemble", "member_configs"]

log = logging.getLogger(__name__)

_ADAM_BETAS = (0.9, 0.999)
_ADAM_EPS = 1e-8
#: ``ReduceLROnPlateau`` defaults (relative threshold, eps between learning rates).
_PLATEAU_THRESHOLD = 1e-4
_PLATEAU_EPS = 1e-8

#: Revision of the grouped training arithmetic per architecture, part of an
#: ensemble's model-cache key. A change that rounds differently (the same
#: members in exact arithmetic, other weights after 100 epochs) raises the
#: architecture's number, so an ensemble cached by the older arithmetic is
#: trained again rather than mixed with the new one. Revision 2 of the CNN
#: and CNN-LSTM: a first convolution of few input channels runs as one
#: batched product over unfolded windows (``_GroupedConv1d.UNFOLD_MAX``).
#: An architecture without a number keeps the key it always had.
TRAINING_REVISION = {"cnn": 2, "cnn-lstm": 2}


def member_seed(seed: int, member: int) -> int:
    """The seed of ensemble member ``member`` of an ensemble seeded ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(member)]).generate_state(1)[0])


def member_configs(config: TrainConfig, members: int) -> list[TrainConfig]:
    """The training configuration of each member: ``config`` with the member's seed."""
    return [replace(config, seed=member_seed(config.seed, m)) for m in range(members)]


class Ensemble(nn.Module):
    """``M`` networks of one architecture.

    Parameters
    ----------
    members : sequence of TrajectoryNet
        Networks of one architecture and window lengths.
    """

    def __init__(self, members: list[TrajectoryNet]):
        super().__init__()
        if not members:
            raise ConfigError("an ensemble needs at least one member")
        self.members = nn.ModuleList(members)
        self.obs_len, self.pred_len = members[0].obs_len, members[0].pred_len
        self.n_outputs = members[0].n_outputs

    @classmethod
    def build(cls, arch: str, obs_len: int, pred_len: int, members: int, seed: int, **kwargs) -> Ensemble:
        """``members`` networks, member ``m`` initialised with :func:`member_seed` ``(seed, m)``.

        ``kwargs`` go to :func:`bayes.models.build_network`; torch's global random state is left as it was.
        """
        nets = []
        for m in range(members):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(member_seed(seed, m))
                nets.append(build_network(arch, obs_len, pred_len, **kwargs))
        return cls(nets)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Every member on ``x`` ``(batch, obs_len, 4)``: ``(batch, M, pred_len, n_outputs)``."""
        return torch.stack([member(x) for member in self.members], dim=1)


class _Grouped(nn.Module):
    """Base of the member-grouped layers: parameters stacked over ``M`` members (leading axis).

    The input of a grouped layer is the members' inputs stacked member-major
    along the batch axis, ``(M * batch, ...)``; so is its output. Every other
    operation of an architecture's ``forward`` acts on each row alone, so
    the architecture's own ``forward`` runs all members at once.
    """

    def __init__(self, module: nn.Module, members: int):
        super().__init__()
        self.members = members
        for name, param in module.named_parameters(recurse=False):
            self.register_parameter(name, nn.Parameter(torch.empty(members, *param.shape, device="meta")))


class _GroupedLinear(_Grouped):
    """:class:`torch.nn.Linear` per member: a batched matrix product."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead, n_in = x.shape[:-1], x.shape[-1]
        out = torch.baddbmm(self.bias.unsqueeze(1), x.reshape(self.members, -1, n_in), self.weight.transpose(1, 2))
        return out.reshape(*lead, self.weight.shape[1])


class _GroupedConv1d(_Grouped):
    """:class:`torch.nn.Conv1d` (stride 1, no padding) per member: one convolution with ``groups=M``.

    A convolution of few input channels (the first, on the 4 input features)
    runs instead as a batched matrix product over the unfolded windows
    (faster there than a grouped convolution; the same sums in another order).
    """

    #: Input channels times kernel size up to which the unfolded product is used.
    UNFOLD_MAX = 32

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m = self.members
        rows, channels, steps = x.shape
        out_channels, _, kernel = self.weight.shape[1:]
        if channels * kernel <= self.UNFOLD_MAX:
            cols = x.unfold(2, kernel, 1).permute(0, 2, 1, 3).reshape(m, -1, channels * kernel)
            out = torch.baddbmm(self.bias.unsqueeze(1), cols, self.weight.reshape(m, out_channels, -1).transpose(1, 2))
            return out.reshape(rows, -1, out_channels).transpose(1, 2)
        grouped = x.reshape(m, rows // m, channels, steps).transpose(0, 1).reshape(rows // m, m * channels, steps)
        out = F.conv1d(grouped, self.weight.reshape(m * out_channels, channels, kernel),
                       self.bias.reshape(m * out_channels), groups=m)
        return out.reshape(rows // m, m, out_channels, -1).transpose(0, 1).reshape(rows, out_channels, -1)


class _GroupedLSTM(_Grouped):
    """A one-layer, batch-first :class:`torch.nn.LSTM` per member: the cell unrolled over steps, batched over members.

    Same parameters (``weight_ih_l0``, ...) and gate order (``i, f, g, o``) as
    :class:`torch.nn.LSTM`; the input projections of all steps are one
    batched matrix product (one step's, when the input is one vector
    repeated over the steps as an ``expand``-ed view), each step one more
    for the recurrence. (A wide
    LSTM with block-diagonal weights would run the fused kernel but wastes
    ``M`` times the products, slower for the CNN-LSTM's wide input.)
    """

    def __init__(self, lstm: nn.LSTM, members: int):
        if lstm.num_layers != 1 or not lstm.batch_first or lstm.bidirectional or not lstm.bias or lstm.proj_size:
            raise ConfigError("ensembles support one-layer, batch-first, biased, unidirectional LSTMs only")
        super().__init__(lstm, members)
        self.hidden_size = lstm.hidden_size

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        m, hidden = self.members, self.hidden_size
        rows, steps, n_in = x.shape
        bias = (self.bias_ih_l0 + self.bias_hh_l0).unsqueeze(1)
        if steps > 1 and x.stride(1) == 0:
            # one input repeated at every step (the decoders read their encoding ``expand``-ed over the
            # future steps): its projection is computed once and shared by the steps
            gates = torch.baddbmm(bias, x[:, 0].reshape(m, -1, n_in), self.weight_ih_l0.transpose(1, 2))
            gates_x = [gates] * steps
        else:
            gates_x = torch.baddbmm(bias, x.reshape(m, -1, n_in), self.weight_ih_l0.transpose(1, 2))
            # unbind, not indexing per step: its backward stacks the step gradients once
            gates_x = gates_x.reshape(m, rows // m, steps, 4 * hidden).unbind(dim=2)
        w_hh = self.weight_hh_l0.transpose(1, 2)
        h = x.new_zeros(m, rows // m, hidden)
        c = x.new_zeros(m, rows // m, hidden)
        outputs = []
        for t in range(steps):
            i, f, g, o = torch.baddbmm(gates_x[t], h, w_hh).chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            outputs.append(h)
        return torch.stack(outputs, dim=2).reshape(rows, steps, hidden), None


_GROUPED = {nn.Linear: _GroupedLinear, nn.Conv1d: _GroupedConv1d, nn.LSTM: _GroupedLSTM}


def _grouped_template(net: TrajectoryNet, members: int) -> nn.Module:
    """A copy of ``net`` whose layers run ``members`` members at once (parameters on the meta device)."""
    template = copy.deepcopy(net).to("meta")
    for module in list(template.modules()):
        for child_name, child in list(module.named_children()):
            grouped = _GROUPED.get(type(child))
            if grouped is not None:
                if isinstance(child, nn.Conv1d) and (child.stride != (1,) or child.padding != (0,)
                                                     or child.dilation != (1,) or child.groups != 1):
                    raise ConfigError("ensembles support stride-1, unpadded, ungrouped convolutions only")
                setattr(module, child_name, grouped(child, members))
            elif any(True for _ in child.parameters(recurse=False)):
                raise ConfigError(f"ensembles cannot group a {type(child).__name__} layer")
    return template


def _member_losses(forward, params: dict, x: torch.Tensor, y: torch.Tensor, kind: str) -> torch.Tensor:
    """Mean training loss of each member on its own batch: ``x`` ``(M, B, obs_len, 4)``, ``y`` ``(M, B, h, 2)``."""
    out = forward(params, x)
    per = _loss(out, y, kind, reduction="none")
    return per.reshape(per.shape[0], -1).mean(dim=1)


def _member_mean_loss(forward, params: dict, x: torch.Tensor, y: torch.Tensor, kind: str,
                      chunk: int = 2048) -> np.ndarray:
    """Mean loss of every member on the same windows ``x`` ``(n, obs_len, 4)``: ``(M,)``."""
    first = next(iter(params.values()))
    members = first.shape[0]

    def member_sums(x_chunk: torch.Tensor, y_chunk: torch.Tensor) -> torch.Tensor:
        xc = x_chunk.unsqueeze(0).expand(members, -1, -1, -1)
        yc = y_chunk.unsqueeze(0).expand(members, -1, -1, -1)
        per = _loss(forward(params, xc), yc, kind, reduction="none")
        return per.reshape(members, -1).sum(dim=1).double()

    total = torch.zeros(members, dtype=torch.float64, device=first.device)
    return _mean_over_chunks(member_sums, x, y, kind, chunk, total).cpu().numpy()


def _adam_step(grads, active: np.ndarray, lr: np.ndarray, member_params: list, member_avg: list,
               member_avg_sq: list, adam_steps: list) -> None:
    """One Adam update of every active member (members of one learning rate in one fused call)."""
    grads = [g.contiguous() for g in grads]
    by_rate: dict[float, list[int]] = {}
    for m in np.flatnonzero(active):
        by_rate.setdefault(float(lr[m]), []).append(int(m))
    with torch.no_grad():
        for rate, group in by_rate.items():
            ps, gs, avg, avg_sq, steps = [], [], [], [], []
            for m in group:
                adam_steps[m] += 1
                ps += member_params[m]
                gs += [g[m] for g in grads]
                avg += member_avg[m]
                avg_sq += member_avg_sq[m]
                steps += [adam_steps[m]] * len(member_params[m])
            torch._fused_adam_(ps, gs, avg, avg_sq, [], steps, lr=rate, beta1=_ADAM_BETAS[0],
                               beta2=_ADAM_BETAS[1], weight_decay=0.0, eps=_ADAM_EPS, amsgrad=False,
                               maximize=False)


def train_ensemble(
    ensemble: Ensemble,
    x_train: torch.Tensor,
    y_train: torch.Tensor,
    x_val: torch.Tensor | None,
    y_val: torch.Tensor | None,
    config: TrainConfig,
    *,
    desc: str = "train ensemble",
) -> TrainReport:
    """Train every member of ``ensemble`` in place at once; restore each member's best weights.

    Parameters
    ----------
    ensemble : Ensemble
        Members without dropout (``p == 0``), trained on the device of their parameters.
    x_train : Tensor, shape (n, obs_len, 4)
    y_train : Tensor, shape (n, pred_len, 2)
    x_val, y_val : Tensor, optional
        Validation windows, shared by the members; when absent or empty each
        member monitors its training loss. Moved to the members' device.
    config : TrainConfig
        The ensemble's configuration; member ``m`` uses its seed
        :func:`member_seed` ``(config.seed, m)``.
    desc : str
        Label of the log messages (each epoch is reported as the phase
        ``training`` through :func:`toolkit.progress.report_phase`).

    Returns
    -------
    TrainReport
        ``epochs_run`` and ``best_epoch`` the largest over members,
        ``best_val_loss`` the mean of the members' best losses; each epoch
        of ``history`` lists ``member_val_loss`` (None once a member stopped).

    Raises
    ------
    ConfigError
        A member has dropout on.
    """
    t0 = time.perf_counter()
    members = list(ensemble.members)
    n_members = len(members)
    if any(member.p > 0 for member in members):
        raise ConfigError(f"{desc}: ensemble members train without dropout, got p={members[0].p}")
    device, x_train, y_train, x_val, y_val, has_val = _on_device(ensemble, x_train, y_train, x_val, y_val)
    report = TrainReport(monitored="val" if has_val else "train")
    configs = member_configs(config, n_members)
    order_rngs = [np.random.default_rng(c.seed) for c in configs]
    params, _ = stack_module_state(members)
    params = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
    template = _grouped_template(members[0], n_members)

    def forward(p, x):
        """Every member on its own rows: ``x`` ``(M, batch, obs_len, 4)`` -> ``(M, batch, pred_len, k)``."""
        out = functional_call(template, p, (x.reshape(-1, *x.shape[2:]),))
        return out.reshape(n_members, x.shape[1], *out.shape[1:])

    step_forward = compiled(forward, config.compile)

    exp_avg = {k: torch.zeros_like(v) for k, v in params.items()}
    exp_avg_sq = {k: torch.zeros_like(v) for k, v in params.items()}
    # member m's slice of every stacked tensor, for torch's fused Adam kernel (one pass over the memory
    # instead of one per operation of the update); each member counts its own Adam steps
    member_params = [[v.detach()[m] for v in params.values()] for m in range(n_members)]
    member_avg = [[v[m] for v in exp_avg.values()] for m in range(n_members)]
    member_avg_sq = [[v[m] for v in exp_avg_sq.values()] for m in range(n_members)]
    adam_steps = [torch.zeros((), dtype=torch.float32, device=device) for _ in range(n_members)]
    lr = np.full(n_members, float(config.lr))
    plateau_best = np.full(n_members, math.inf)
    plateau_bad = np.zeros(n_members, dtype=int)
    stopping = [_EarlyStopping(config.patience) for _ in range(n_members)]
    epochs_run = np.zeros(n_members, dtype=int)
    active = np.ones(n_members, dtype=bool)
    best_state = {k: v.detach().clone() for k, v in params.items()}
    if config.epochs == 0:
        initial = (_member_mean_loss(forward, params, x_val, y_val, config.loss) if has_val
                   else _member_mean_loss(forward, params, x_train, y_train, config.loss))
        for member_stopping, loss in zip(stopping, initial):
            member_stopping.best_loss = loss
    n = x_train.shape[0]
    report_phase("training", total=config.epochs)
    for epoch in range(1, config.epochs + 1):
        perms = torch.from_numpy(np.stack([rng.permutation(n) for rng in order_rngs])).to(device)
        running, seen = np.zeros(n_members), 0
        for start in range(0, n, config.batch_size):
            idx = perms[:, start:start + config.batch_size]
            losses = _member_losses(step_forward, params, x_train[idx], y_train[idx], config.loss)
            grads = torch.autograd.grad(losses.sum(), list(params.values()))
            _adam_step(grads, active, lr, member_params, member_avg, member_avg_sq, adam_steps)
            running += losses.detach().double().cpu().numpy() * idx.shape[1]
            seen += idx.shape[1]
        train_loss = running / max(seen, 1)
        monitored = (_member_mean_loss(forward, params, x_val, y_val, config.loss) if has_val
                     else train_loss)
        for m in np.flatnonzero(active):
            epochs_run[m] = epoch
            # ReduceLROnPlateau (mode min, relative threshold)
            if monitored[m] < plateau_best[m] * (1 - _PLATEAU_THRESHOLD):
                plateau_best[m], plateau_bad[m] = monitored[m], 0
            else:
                plateau_bad[m] += 1
            if plateau_bad[m] > config.lr_patience:
                new_lr = lr[m] * config.lr_factor
                if lr[m] - new_lr > _PLATEAU_EPS:
                    lr[m] = new_lr
                plateau_bad[m] = 0
            # early stopping, keeping the best weights
            if stopping[m].improved(epoch, monitored[m]):
                for name, p in params.items():
                    best_state[name][m] = p.detach()[m]
            if stopping[m].stop:
                active[m] = False
        _record_epoch(report, {
            "epoch": epoch,
            "loss": float(train_loss[epochs_run == epoch].mean()),
            "val_loss": float(monitored[epochs_run == epoch].mean()),
            "member_val_loss": [float(v) if epochs_run[m] == epoch else None for m, v in enumerate(monitored)],
        }, config.epochs, has_val)
        log.info("%s epoch %d: %d members training, mean %s loss %.4f", desc, epoch,
                 int((epochs_run == epoch).sum()), report.monitored, float(monitored.mean()))
        if not active.any():
            break
    with torch.no_grad():
        for m, member in enumerate(members):
            for name, p in member.named_parameters():
                p.copy_(best_state[name][m])
    ensemble.eval()
    report.epochs_run = int(epochs_run.max()) if config.epochs else 0
    report.best_epoch = max(s.best_epoch for s in stopping)
    report.best_val_loss = float(np.mean([s.best_loss for s in stopping]))
    report.final_train_loss = float(np.mean(running)) / max(seen, 1) if config.epochs else float("nan")
    report.final_lr = float(lr.min())
    report.stopped_early = bool(not active.all())
    report.train_seconds = time.perf_counter() - t0
    return report
