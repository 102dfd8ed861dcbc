"""The network predictors: three architectures, each offered in eight uncertainty modes (see :mod:`bayes.variants`).

========================  =================================================
name                      forecast
========================  =================================================
``lstm``, ``cnn``,        one pass with dropout off: ``Forecast(mean)``
``cnn-lstm``
``lstm-mc``, ``cnn-mc``,  ``mc_samples`` passes with dropout on; the
``cnn-lstm-mc``           samples, their mean and their population
                          covariance per step (1/N, the paper's formulas)
``lstm-het``, ...         Gaussian head, one pass with dropout off:
                          ``Forecast(mean, cov)``
``lstm-het-mc``, ...      Gaussian head, ``mc_samples`` passes with dropout
                          on: the mixture of the passes' Gaussians
``lstm-ens``, ...         ``members`` Gaussian-head networks: the mixture
                          of the members' Gaussians
``lstm-la``, ...          the point network with a last-layer Laplace
                          approximation: its mean and the linearised
                          Gaussian of the whole horizon (``joint_cov``),
                          observation noise from its validation residuals
``lstm-het-la``, ...      the same on the Gaussian-head network, its
                          predicted covariance as the observation noise
``lstm-mdn``, ...         a mixture-density head (:mod:`bayes.mdn`),
                          one pass: ``modes`` whole-path Gaussians with
                          weights, the mixture forecast
``lstm-cvae``             a conditional VAE (:mod:`bayes.cvae`,
                          :class:`LSTMCVAEPredictor`, beside the grid):
                          ``n_samples`` paths from its learned prior
                          and its decoder's Gaussians, a sample forecast
========================  =================================================

A mixture forecast (:mod:`bayes.mixture`) has the mean of the component
means, the mean of their covariances plus the covariance of their means,
and :data:`MIXTURE_SAMPLES` paths, each drawn from one component picked
with the seed. The Laplace variants (:mod:`bayes.laplace`, needing the
optional laplace-torch) fit their posterior after training, on the trained
model of their base variant (``lstm-la`` shares ``lstm``'s, ``lstm-het-la``
``lstm-het``'s), whose cache key they leave as it is. The ``-het`` and ``-het-mc`` variants of an architecture
share one trained model (model group ``<arch>-het``).

One class per architecture (:class:`LSTMPredictor`, :class:`CNNPredictor`,
:class:`CNNLSTMPredictor`); each name is a variant of it, declared once as
data in the grid of :mod:`bayes.variants` (architecture x mode: the mode
flags ``mc``, ``gaussian``, ``ensemble``, ``laplace``, the kind, the
description and the model group of each name). A deterministic variant
neither takes nor reports the MC-only parameters (:data:`MC_ONLY_PARAMS`).

Both variants of an architecture train the same network with the same
hyper-parameters, so they share one model-cache entry: trained once,
predicted twice (see :mod:`bayes.cache`). The MC passes are batched: the
windows are repeated ``mc_samples`` times along the batch axis and run
through the network in one call per chunk of :data:`MC_ROWS_PER_CALL` rows,
each row drawing its own dropout masks from a :class:`torch.Generator`
seeded with ``predict``'s ``seed``. An ensemble's members run one after the
other, each batched over the windows the same way (a forward grouped over
the members, as in training, measured slower on the CPU and rounds
differently; see ``bench/train.py``).

Device: ``device`` (``cpu``, the default; ``cuda``; ``auto``) is where a
network trains and predicts (:mod:`toolkit.predictors.devices`), by the same
code on every device: the network, its inputs and its dropout generators are
moved there, and the outputs come back to the CPU. A runtime parameter
(:attr:`~toolkit.predictors.base.BasePredictor.runtime_params`): it is not
among the row's hyper-parameters nor in the model-cache key, and the cache
holds weights on the CPU, so a model trained on a GPU loads on a machine
without one. ``compile`` (off by default) runs training through
:func:`torch.compile`, also a runtime parameter (not among the row's
hyper-parameters); as compiled kernels may round differently (an ensemble's
do, measured), a compiled model has a cache key of its own.
"""

from __future__ import annotations

import inspect
import io
import logging
import time
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bayes import cache
from bayes.cvae import DEFAULT_CVAE_SAMPLES, DEFAULT_LATENT_DIM, TrajectoryCVAE, check_cvae_params, cvae_samples
from bayes.ensemble import TRAINING_REVISION, Ensemble, train_ensemble
from bayes.laplace import LastLayerLaplace, hessian_structure, residual_covariance
from bayes.mdn import DEFAULT_CNN_RANK, DEFAULT_MODES, build_mdn, check_mdn_rank, mdn_forecast
from bayes.mixture import GaussianMixture
from bayes.models import (
    GAUSSIAN_OUTPUTS,
    N_OUTPUTS,
    TrajectoryNet,
    build_network,
    gaussian_parameters,
)
from bayes.training import (
    Normaliser,
    TrainConfig,
    TrainReport,
    holdout_validation,
    train_network,
)
from toolkit._io import atomic_write_bytes
from toolkit.errors import ConfigError
from toolkit.forecast import MIN_SAMPLES, Forecast
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.devices import resolve_device
from toolkit.speed import SPEED_FLOOR
from toolkit.windows import Windows

__all__ = [
    "NetworkPredictor",
    "LSTMPredictor",
    "CNNPredictor",
    "CNNLSTMPredictor",
    "LSTMCVAEPredictor",
    "MIXTURE_SAMPLES",
    "mc_passes",
    "MC_ROWS_PER_CALL",
    "MC_ONLY_PARAMS",
    "INFERENCE_ONLY_PARAMS",
]

log = logging.getLogger(__name__)

#: Rows (window x pass) per network call in MC inference. Measured with bench/train.py on a 2-core
#: CPU: 512-2048 rows per call are fastest; one call for all rows is 1.5-2x slower (cache misses).
MC_ROWS_PER_CALL = 1024
#: Parameters of the MC variants only (a deterministic variant neither takes nor reports them).
MC_ONLY_PARAMS = frozenset({"mc_samples", "inference_dropout"})
#: Parameters of the Laplace variants only.
LAPLACE_ONLY_PARAMS = frozenset({"laplace_hessian"})
#: Parameters that do not change the trained weights (left out of the cache key).
INFERENCE_ONLY_PARAMS = frozenset({"mc_samples", "inference_dropout", "retrain", "cache_dir"}) | LAPLACE_ONLY_PARAMS
_WEIGHTS_FILE = "weights.pt"
#: Paths drawn from a mixture forecast (heteroscedastic MC dropout, ensembles).
MIXTURE_SAMPLES = 100

_QUICK = {"epochs": 10, "patience": 5}
_TINY_COMMON = {"epochs": 2, "patience": 2, "batch_size": 64}


def _stored(value: Any) -> Any:
    """Tuples (default layer sizes) as lists, as they read back from JSON."""
    return list(value) if isinstance(value, tuple) else value


class NetworkPredictor(BasePredictor):
    """Base class of the network predictors (training, cache, persistence, inference).

    A subclass sets ``arch`` and ``model_group`` and defines
    ``__init__(self, <architecture parameters>, **common)`` that stores its
    own parameters and passes ``common`` on to this ``__init__``; its
    parameters (:meth:`init_signature`, read by ``get_params``) are then its
    own followed by the ones below, common to every architecture.

    Parameters
    ----------
    dropout : float
        Dropout probability p (default 0.2).
    mc : bool
        The variant: False, one pass with dropout off (a mean); True, MC
        dropout (N passes with dropout on). Set by the registered name
        (``lstm`` / ``lstm-mc``), not a hyper-parameter of a result row.
    gaussian : bool
        The variant: a heteroscedastic head predicting a bivariate Gaussian
        per step (mean and Cholesky factor), trained with its negative
        log-likelihood (``-het`` names); False, a point head trained with
        MSE. Changes training, so it is part of the cache key.
    ensemble : bool
        The variant: a deep ensemble of ``members`` Gaussian-head networks
        (``-ens`` names; needs ``gaussian=True``, ``mc=False`` and
        ``dropout=0``), trained as one vectorised model (:mod:`bayes.ensemble`).
    laplace : bool
        The variant: a last-layer Laplace approximation fitted to the trained
        network (``-la`` names; needs ``mc=False``, ``ensemble=False`` and
        laplace-torch), see :mod:`bayes.laplace`. Changes prediction only: the
        network and its cache entry are its base variant's.
    mdn : bool
        The variant: a mixture-density head of ``modes`` whole-path
        Gaussian modes with weights, trained with the mixture's negative
        log-likelihood (``-mdn`` names; needs ``gaussian``, ``mc``,
        ``ensemble`` and ``laplace`` off), see :mod:`bayes.mdn`.
    modes : int
        Mixture-density variant only: number of modes K (default
        :data:`bayes.mdn.DEFAULT_MODES`, 5).
    mdn_rank : int or None
        Mixture-density variant only: the rank of the modes' last layer (0,
        full; r > 0, a linear bottleneck of width r, see
        :class:`bayes.mdn.MixtureDensityNet`). None (default): the
        architecture's own, :meth:`default_mdn_rank` (the CNN's flatten head
        :data:`bayes.mdn.DEFAULT_CNN_RANK`, 64; full rank otherwise).
    laplace_hessian : {"auto", "full", "kron"}
        Laplace variant only: structure of the last layer's posterior
        (``auto``: full up to :data:`bayes.laplace.FULL_HESSIAN_MAX_PARAMS`
        weights, else Kronecker-factored).
    members : int
        Ensemble variant only: number of members M (default 5).
    mc_samples : int
        MC variant only: stochastic forward passes N per forecast (default 30).
    inference_dropout : float or None
        MC variant only: dropout p of the stochastic passes when it should
        differ from the training p (None: the training p, as MC-dropout theory
        asks); for sweeps of the inference p over one trained model.
    epochs : int
        Maximum training epochs (default 100; 0 keeps the initial weights).
    batch_size : int
        Mini-batch size (default 32).
    lr : float
        Adam's initial learning rate (default 1e-3).
    patience : int
        Early stopping: epochs without validation improvement before
        stopping; the best epoch's weights are restored (default 10).
    lr_patience, lr_factor : int, float
        ReduceLROnPlateau: after ``lr_patience`` epochs without improvement
        the learning rate is multiplied by ``lr_factor`` (defaults 5, 0.5).
    relative : bool
        Positions relative to the last observed position (default True);
        see :mod:`bayes.training`.
    cv_residual : bool
        Targets as corrections to the constant-velocity extrapolation of the
        last observed step (default False; not in the paper); see
        :mod:`bayes.training`.
    speed_norm : bool
        Speed-equivariant forecasting (default False; not in the paper):
        each window's positions relative to its last observation, its
        velocities and its targets are divided by its mean observed step
        length, floored at :data:`toolkit.speed.SPEED_FLOOR` (0.2 m/s times
        ``dt``); the network predicts in those units, and the forecast's
        means (samples, MC passes) are multiplied back by that scale and its
        covariances (per step and joint) by its square. Needs
        ``relative=True``; combines with ``cv_residual``. Off, it leaves the
        cache key as it was; on, the key holds it and the floor.
    seed : int
        Training seed: initial weights, batch order, dropout masks.
    retrain : bool
        Train even when the disk cache holds the model (a model trained
        earlier in this process under the same key is still reused).
    cache_dir : str or None
        Model cache directory (None: ``$TRAJ_CACHE_DIR``, else the user cache).
    device : {"cpu", "cuda", "auto"}
        Where the network trains and predicts (default ``cpu``; ``auto``:
        ``cuda`` when torch sees a GPU). A runtime parameter: not reported by
        ``get_params``, not in the cache key.
    compile : bool
        Train through :func:`torch.compile` (default False). A runtime
        parameter like ``device``, but a compiled model has a cache key of
        its own (compiled kernels may round differently).

    Attributes
    ----------
    probabilistic : bool
        ``mc or gaussian or ensemble``: these variants forecast a distribution.
    net_ : TrajectoryNet
        The trained network (fitted).
    normaliser_ : Normaliser
        Statistics of the training windows (fitted).
    obs_len_, pred_len_ : int
        Window lengths the network was trained on (fitted).
    fit_info_ : dict
        What :meth:`describe_fit` returns (fitted).
    device_ : str
        The device in use, ``"cpu"`` or ``"cuda"`` (fitted).
    """

    arch: str = "?"
    probabilistic = False
    cost = "heavy"
    variant_params = ("mc", "gaussian", "ensemble", "laplace", "mdn")
    runtime_params = ("device", "compile")

    def __init__(
        self,
        *,
        dropout: float = 0.2,
        mc: bool = False,
        gaussian: bool = False,
        ensemble: bool = False,
        laplace: bool = False,
        mdn: bool = False,
        modes: int = DEFAULT_MODES,
        mdn_rank: int | None = None,
        laplace_hessian: str = "auto",
        members: int = 5,
        mc_samples: int = 30,
        inference_dropout: float | None = None,
        epochs: int = 100,
        batch_size: int = 32,
        lr: float = 1e-3,
        patience: int = 10,
        lr_patience: int = 5,
        lr_factor: float = 0.5,
        relative: bool = True,
        cv_residual: bool = False,
        speed_norm: bool = False,
        seed: int = 0,
        retrain: bool = False,
        cache_dir: str | None = None,
        device: str = "cpu",
        compile: bool = False,
    ):
        values = dict(locals())
        del values["self"]
        for name, value in values.items():
            setattr(self, name, _stored(value))
        self.probabilistic = bool(mc) or bool(gaussian) or bool(ensemble) or bool(laplace) or bool(mdn)

    @classmethod
    def init_signature(cls) -> inspect.Signature:
        """``(self, <own>, *, <common>)`` of an architecture whose ``__init__(self, <own>, **common)`` passes
        ``common`` on to :class:`NetworkPredictor`; the signature of any other ``__init__`` as it is.

        Its own parameters are the ones passed to the network (:meth:`arch_param_names`).
        """
        params = list(inspect.signature(cls.__init__).parameters.values())
        if cls.__init__ is NetworkPredictor.__init__ or not any(p.kind is p.VAR_KEYWORD for p in params):
            return inspect.signature(cls.__init__)
        common = list(inspect.signature(NetworkPredictor.__init__).parameters.values())[1:]
        common_names = {p.name for p in common}
        own = [p for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name not in common_names]
        return inspect.Signature(own + common)

    @classmethod
    def arch_param_names(cls) -> tuple[str, ...]:
        """The architecture's own constructor parameters (e.g. ``hidden_size``), passed to the network."""
        common = set(inspect.signature(NetworkPredictor.__init__).parameters)
        return tuple(p.name for p in cls._init_parameters() if p.name not in common)

    @classmethod
    def _unused_params(cls, variant: Mapping[str, Any]) -> Collection[str]:
        """A deterministic variant ignores the MC-only parameters, a single network the ensemble size, and
        every variant but the Laplace ones the Laplace parameters."""
        unused = set() if variant.get("mc") else set(MC_ONLY_PARAMS)
        if not variant.get("laplace"):
            unused |= LAPLACE_ONLY_PARAMS
        if not variant.get("mdn"):
            unused |= {"modes", "mdn_rank"}
        return unused if variant.get("ensemble") else unused | {"members"}

    # ------------------------------------------------------------ parameters
    def _train_config(self) -> TrainConfig:
        return TrainConfig(
            epochs=int(self.epochs), batch_size=int(self.batch_size), lr=float(self.lr),
            patience=int(self.patience), lr_patience=int(self.lr_patience),
            lr_factor=float(self.lr_factor), seed=int(self.seed),
            loss="mdn_nll" if self.mdn else "gaussian_nll" if self.gaussian else "mse", compile=bool(self.compile),
        )

    def _training_params(self) -> dict[str, Any]:
        """Hyper-parameters that determine the trained weights (the cache key's).

        The Gaussian head and the ensemble are variant parameters (not in
        ``get_params``) that change training, so they join the key; a point
        head of a single network keeps the key it always had. So does
        compiling, a runtime parameter whose kernels may round differently;
        the device never does. An ensemble of an architecture whose grouped
        training arithmetic was revised carries the revision
        (:data:`bayes.ensemble.TRAINING_REVISION`).
        """
        params = {k: v for k, v in self.get_params().items() if k not in INFERENCE_ONLY_PARAMS}
        if self.gaussian:
            params["gaussian"] = True
        params.pop("mdn_rank", None)
        if self.mdn:
            params["mdn"] = True
            # a full-rank head keeps the key it had before the option existed; a bottleneck joins it
            if self.resolved_mdn_rank():
                params["mdn_rank"] = self.resolved_mdn_rank()
        if self.ensemble:
            params["ensemble"] = True
            if self.arch in TRAINING_REVISION:
                params["ensemble_revision"] = TRAINING_REVISION[self.arch]
        if self.compile:
            params["compile"] = True
        # speed units: off, the key is the one it was before the option existed; on, it holds the floor too
        if params.pop("speed_norm", False):
            params["speed_norm"] = True
            params["speed_floor"] = SPEED_FLOOR
        return params

    def _new_network(self, obs_len: int, pred_len: int) -> TrajectoryNet | Ensemble:
        kwargs = {k: getattr(self, k) for k in self.arch_param_names()}
        kwargs["n_outputs"] = GAUSSIAN_OUTPUTS if self.gaussian else N_OUTPUTS
        if self.mdn:
            self._check_mdn()
        if self.ensemble:
            self._check_ensemble()
            return Ensemble.build(self.arch, obs_len, pred_len, int(self.members), int(self.seed),
                                  dropout=float(self.dropout), **kwargs)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.seed))
            if self.mdn:
                return build_mdn(self.arch, obs_len, pred_len, int(self.modes), self.resolved_mdn_rank(),
                                 dropout=float(self.dropout), **kwargs)
            return build_network(self.arch, obs_len, pred_len, dropout=float(self.dropout), **kwargs)

    def _check_ensemble(self) -> None:
        if int(self.members) < 1:
            raise ConfigError(f"{self.name}: members must be >= 1, got {self.members}")
        if not self.gaussian:
            raise ConfigError(f"{self.name}: an ensemble needs Gaussian-head members (gaussian=True)")
        if self.mc:
            raise ConfigError(f"{self.name}: an ensemble is not sampled with MC dropout (mc=True)")
        if float(self.dropout) != 0.0:
            raise ConfigError(f"{self.name}: ensemble members train without dropout, got dropout={self.dropout}")

    def _check_mdn(self) -> None:
        if self.gaussian or self.mc or self.ensemble or self.laplace:
            raise ConfigError(f"{self.name}: a mixture-density head is one network of its own, not combined with "
                              f"gaussian, mc, ensemble or laplace")
        if int(self.modes) < 1:
            raise ConfigError(f"{self.name}: modes must be >= 1, got {self.modes}")
        self.resolved_mdn_rank()

    def default_mdn_rank(self) -> int:
        """The rank of a mixture-density head when ``mdn_rank`` is None: full (0), but see :class:`CNNPredictor`."""
        return 0

    def resolved_mdn_rank(self) -> int:
        """``mdn_rank``, or the architecture's default when it is None (0: full rank).

        Raises
        ------
        ConfigError
            ``mdn_rank`` neither None nor an integer >= 0 (:func:`bayes.mdn.check_mdn_rank`).
        """
        return self.default_mdn_rank() if self.mdn_rank is None else check_mdn_rank(self.mdn_rank, self.name)

    def _check_laplace(self) -> str:
        """The Laplace variant's settings are consistent; returns the Hessian choice."""
        if self.mc or self.ensemble:
            raise ConfigError(f"{self.name}: a Laplace approximation is of one network without MC dropout "
                              f"(mc=False, ensemble=False)")
        choice = str(self.laplace_hessian)
        hessian_structure(choice, 0)  # an unknown choice is one line, before any work
        return choice

    # --------------------------------------------------------------- fitting
    def model_cache_key(self, train: Windows, val: Windows | None = None) -> str:
        """The model cache key of ``fit(train, val)`` (:func:`bayes.cache.cache_key`), known before fitting."""
        # the networks read no neighbours: their models are keyed on the windows without them
        data = {
            "train": train.fingerprint(neighbours=False),
            "val": val.fingerprint(neighbours=False) if val is not None and len(val) > 0 else None,
            "obs_len": train.obs_len,
            "pred_len": train.pred_len,
            "dt": train.dt,
        }
        return cache.cache_key(self.arch, self._training_params(), data)

    def _fit(self, train: Windows, val: Windows | None) -> None:
        t0 = time.perf_counter()
        self._train_config()  # validate hyper-parameters before any work
        self.device_ = resolve_device(self.device, f"{self.name}: device")
        if self.laplace:
            self._check_laplace()
        if self.mdn:
            self._check_mdn()
        if len(train) == 0:
            raise ConfigError(f"{self.name}: no training windows")
        if self.speed_norm and not self.relative:
            raise ConfigError(f"{self.name}: speed_norm needs relative=True (speed units are of positions relative "
                              f"to the last observation)")
        if val is not None and len(val) > 0 and (val.future is None or val.obs_len != train.obs_len
                                                 or val.pred_len != train.pred_len):
            raise ConfigError(
                f"{self.name}: validation windows must have futures and the training windows' lengths "
                f"({train.obs_len}, {train.pred_len}), got ({val.obs_len}, {val.pred_len})"
            )
        key = self.model_cache_key(train, val)
        directory = cache.resolve_cache_dir(self.cache_dir)
        # retrain=True skips the disk but still accepts a model trained in this process
        # (same key: same data, hyper-parameters and seed, hence the same weights)
        source = "trained"
        entry = cache.memory_get(directory, key, trained_only=bool(self.retrain))
        if entry is not None:
            source = "memory"
        elif not self.retrain:
            entry = cache.load_entry(directory, key)
            if entry is not None:
                source = "disk"
        if entry is not None and not self._adopt(entry):
            log.warning("model cache entry %s does not fit %s; retraining", cache.entry_dir(directory, key),
                        self.name)
            entry, source = None, "trained"
        if entry is None:
            entry = self._train(train, val, key)
            self._adopt(entry)
            try:
                cache.store_entry(directory, entry)
            except OSError as exc:
                log.warning("could not write the model cache entry under %s: %s", directory, exc)
        if source != "memory":
            cache.memory_put(directory, entry, trained_here=(source == "trained"))
        report = entry.meta.get("train_report", {})
        self.fit_info_ = {
            "arch": self.arch,
            "cache": source,
            "cache_hit": source != "trained",
            "cache_key": key,
            "epochs_run": report.get("epochs_run"),
            "best_epoch": report.get("best_epoch"),
            "best_val_loss": report.get("best_val_loss"),
            "monitored": report.get("monitored"),
            "stopped_early": report.get("stopped_early"),
            "final_lr": report.get("final_lr"),
            "train_seconds": report.get("train_seconds"),
            "n_train": entry.meta.get("n_train"),
            "n_val": entry.meta.get("n_val"),
            "device": self.device_,
            **({"compile": True} if self.compile else {}),
            "fit_seconds": time.perf_counter() - t0,
        }
        if self.laplace:
            self._fit_laplace(train, val)
            self.fit_info_["fit_seconds"] = time.perf_counter() - t0

    def _fit_laplace(self, train: Windows, val: Windows | None) -> None:
        """Fit the last-layer Laplace approximation to the adopted network (its weights stay as they are).

        The curvature comes from the training windows; a point network's
        observation noise from its residuals on the validation windows (the
        held-out share of the training windows when there are none).
        """
        t0 = time.perf_counter()
        choice = self._check_laplace()
        residual_cov = None
        if not self.gaussian:
            if val is None or len(val) == 0:
                _, val = holdout_validation(train, int(self.seed))
            residual_cov = residual_covariance(self.net_, self.normaliser_.inputs(val), self.normaliser_.targets(val))
        n_params = sum(p.numel() for p in self.net_.output.parameters())
        structure = hessian_structure(choice, n_params)
        self.laplace_ = LastLayerLaplace(self.net_, structure, residual_cov, name=self.name).fit(
            self.normaliser_.inputs(train), self.normaliser_.targets(train))
        self.fit_info_.update({
            "laplace_hessian": structure,
            "laplace_params": n_params,
            "prior_precision": self.laplace_.prior_precision(),
            "laplace_seconds": time.perf_counter() - t0,
        })

    def _train(self, train: Windows, val: Windows | None, key: str) -> cache.CacheEntry:
        if val is None or len(val) == 0:
            train, val = holdout_validation(train, int(self.seed))
        normaliser = Normaliser.fit(train, relative=bool(self.relative), cv_residual=bool(self.cv_residual),
                                    speed_norm=bool(self.speed_norm))
        net = self._new_network(train.obs_len, train.pred_len).to(self.device_)
        x_val = normaliser.inputs(val) if len(val) else None
        y_val = normaliser.targets(val) if len(val) else None
        trainer = train_ensemble if self.ensemble else train_network
        report: TrainReport = trainer(
            net, normaliser.inputs(train), normaliser.targets(train), x_val, y_val,
            self._train_config(), desc=f"{self.arch} ({len(train)} windows)",
        )
        report_dict = {k: v for k, v in vars(report).items() if k != "history"}
        meta = {
            "arch": self.arch,
            "obs_len": train.obs_len,
            "pred_len": train.pred_len,
            "normaliser": normaliser.to_dict(),
            "train_params": self._training_params(),
            "train_report": report_dict,
            "history": report.history,
            "n_train": len(train),
            "n_val": len(val),
        }
        # the cache holds CPU tensors: an entry trained on a GPU loads anywhere
        return cache.CacheEntry(key, {k: v.detach().cpu() for k, v in net.state_dict().items()}, meta)

    def _adopt(self, entry: cache.CacheEntry) -> bool:
        """Take the weights and statistics of ``entry``; ``False`` when they do not fit."""
        meta = entry.meta
        try:
            if meta.get("arch") != self.arch:
                return False
            net = self._new_network(int(meta["obs_len"]), int(meta["pred_len"]))
            net.load_state_dict(entry.state_dict, strict=True)
            normaliser = Normaliser.from_dict(meta["normaliser"])
        except (KeyError, TypeError, ValueError, RuntimeError, ConfigError) as exc:
            log.debug("cache entry %s rejected: %s", entry.key, exc)
            return False
        if normaliser.speed_norm != bool(self.speed_norm):
            return False
        net.to(self.device_).eval()
        self.net_ = net
        self.normaliser_ = normaliser
        self.obs_len_, self.pred_len_ = int(meta["obs_len"]), int(meta["pred_len"])
        return True

    def describe_fit(self) -> dict[str, Any]:
        """Facts of training: epochs run, best validation loss, cache hit or not, seconds."""
        return dict(getattr(self, "fit_info_", {}))

    # ------------------------------------------------------------ prediction
    def _check_obs(self, obs: Windows, horizon: int) -> None:
        if horizon > self.pred_len_:
            raise ConfigError(
                f"{self.name}: horizon {horizon} is longer than the trained pred_len {self.pred_len_}"
            )
        if obs.obs_len != self.obs_len_:
            raise ConfigError(f"{self.name}: windows observe {obs.obs_len} steps, the network was trained on "
                              f"{self.obs_len_}")

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        """The forecast of the variant's mode: Laplace, ensemble, MC dropout, else one pass."""
        self._check_obs(obs, horizon)
        x = self.normaliser_.inputs(obs).to(self.device_)
        if self.laplace:
            return self._laplace_forecast(x, obs, horizon)
        if self.mdn:
            return mdn_forecast(_batched(self.net_, x), self.normaliser_, obs.obs, horizon, MIXTURE_SAMPLES, seed,
                                dt=obs.dt)
        if self.ensemble:
            return self._ensemble_forecast(x, obs, horizon, seed)
        if self.mc:
            return self._mc_forecast(x, obs, horizon, seed)
        return self._one_pass_forecast(x, obs, horizon)

    def _one_pass_forecast(self, x: torch.Tensor, obs: Windows, horizon: int) -> Forecast:
        """One pass with dropout off: the mean, and the Gaussian head's covariance per step."""
        if self.gaussian:
            mean, cov = self._gaussian_to_world(_batched(self.net_, x), obs)
            return Forecast(mean=mean[:, :horizon], cov=cov[:, :horizon])
        mean = self.normaliser_.to_world(_batched(self.net_, x), obs.obs, obs.dt)[:, :horizon]
        return Forecast(mean=mean)

    def _ensemble_forecast(self, x: torch.Tensor, obs: Windows, horizon: int, seed: int) -> Forecast:
        """The mixture of the members' Gaussians (one pass each, dropout off)."""
        raw = np.stack([_batched(member, x) for member in self.net_.members], axis=1)
        return self._mixture(raw, obs, horizon, seed)

    def _mc_forecast(self, x: torch.Tensor, obs: Windows, horizon: int, seed: int) -> Forecast:
        """``mc_samples`` passes with dropout on (at ``inference_dropout`` when set): their samples, or the
        mixture of their Gaussians for a Gaussian head."""
        trained_p = self.net_.p
        if self.inference_dropout is not None:
            if not 0.0 <= float(self.inference_dropout) < 1.0:
                raise ConfigError(f"{self.name}: inference_dropout must be in [0, 1), got {self.inference_dropout}")
            self.net_.p = float(self.inference_dropout)
        try:
            raw = mc_passes(self.net_, x, int(self.mc_samples), seed)
        finally:
            self.net_.p = trained_p
        if self.gaussian:
            return self._mixture(raw, obs, horizon, seed)
        return Forecast.from_samples(self.normaliser_.to_world(raw, obs.obs, obs.dt)[:, :, :horizon])

    def _laplace_forecast(self, x: torch.Tensor, obs: Windows, horizon: int) -> Forecast:
        """The GLM predictive of the Laplace variant: mean and joint covariance of the path, in metres."""
        mean, joint = self.laplace_.predict(x)
        # positions are s * target_std * output + shift per step and axis (s: the window's speed scale under
        # speed_norm, else 1): the covariance scales by the stds and by s^2
        std = np.tile(np.asarray(self.normaliser_.target_std, dtype=np.float64), self.pred_len_)
        joint = joint * std[:, None] * std[None, :] * self.normaliser_.scale_squared(obs.obs, obs.dt)[:, None, None]
        return Forecast(mean=self.normaliser_.to_world(mean, obs.obs, obs.dt)[:, :horizon],
                        joint_cov=joint[:, :2 * horizon, :2 * horizon])

    def _gaussian_to_world(self, raw: np.ndarray, obs: Windows) -> tuple[np.ndarray, np.ndarray]:
        """Means ``(n, ..., pred_len, 2)`` and covariances ``(n, ..., pred_len, 2, 2)`` in the world.

        ``raw`` holds Gaussian-head outputs ``(n, ..., pred_len, 5)``.
        """
        mean, chol = gaussian_parameters(torch.from_numpy(np.ascontiguousarray(raw)))
        cov = (chol @ chol.transpose(-1, -2)).double().numpy()
        return (self.normaliser_.to_world(mean.numpy(), obs.obs, obs.dt),
                self.normaliser_.cov_to_world(cov, obs.obs, obs.dt))

    def _mixture(self, raw: np.ndarray, obs: Windows, horizon: int, seed: int) -> Forecast:
        """The mixture forecast of Gaussian components ``raw`` ``(n, n_components, pred_len, 5)``."""
        means, covs = self._gaussian_to_world(raw, obs)
        means, covs = means[:, :, :horizon], covs[:, :, :horizon]
        return Forecast.from_mixture(GaussianMixture(means, covs), MIXTURE_SAMPLES, seed)

    # ----------------------------------------------------------- persistence
    def _save_state(self, directory: Path) -> dict[str, Any]:
        """Write ``weights.pt`` (the ``state_dict``); return the window lengths, statistics and facts of training."""
        if not getattr(self, "fitted_", False):
            return {}
        buf = io.BytesIO()
        torch.save({k: v.detach().cpu() for k, v in self.net_.state_dict().items()}, buf)
        atomic_write_bytes(directory / _WEIGHTS_FILE, buf.getvalue())
        state = {
            "obs_len": self.obs_len_,
            "pred_len": self.pred_len_,
            "normaliser": self.normaliser_.to_dict(),
            "fit_info": self.fit_info_,
        }
        if self.laplace:
            state["laplace"] = self.laplace_.save(directory)
        return state

    def _load_state(self, directory: Path, state: dict[str, Any]) -> None:
        """Rebuild the network from ``weights.pt`` (read with ``weights_only=True``) and the statistics."""
        if "normaliser" not in state:
            return
        weights = torch.load(directory / _WEIGHTS_FILE, map_location="cpu", weights_only=True)
        self.device_ = resolve_device(self.device, f"{self.name}: device")
        net = self._new_network(int(state["obs_len"]), int(state["pred_len"]))
        net.load_state_dict(weights, strict=True)
        net.to(self.device_).eval()
        self.net_ = net
        self.normaliser_ = Normaliser.from_dict(state["normaliser"])
        self.obs_len_, self.pred_len_ = int(state["obs_len"]), int(state["pred_len"])
        self.fit_info_ = dict(state.get("fit_info", {}))
        if self.laplace:
            self.laplace_ = LastLayerLaplace.load(net, directory, state["laplace"], self.name)


def _batched(net: TrajectoryNet, x: torch.Tensor, rows_per_call: int = MC_ROWS_PER_CALL) -> np.ndarray:
    """One pass with dropout off over ``x`` ``(n, obs_len, 4)`` in chunks: ``(n, pred_len, n_outputs)``."""
    with torch.no_grad():
        if len(x) == 0:
            return np.zeros((0, net.pred_len, net.n_outputs), dtype=np.float32)
        return torch.cat([net(x[s:s + rows_per_call]) for s in range(0, len(x), rows_per_call)]).cpu().numpy()


def mc_passes(net: TrajectoryNet, x: torch.Tensor, n_samples: int, seed: int,
              rows_per_call: int = MC_ROWS_PER_CALL) -> np.ndarray:
    """``n_samples`` stochastic passes (dropout on) of ``net`` over ``x``.

    The windows are repeated ``n_samples`` times along the batch axis and
    run in calls of at most ``rows_per_call`` rows; every row draws its own
    dropout masks from one generator seeded with ``seed``, on the device of ``x``
    (the network's).

    Parameters
    ----------
    net : TrajectoryNet
    x : Tensor, shape (n, obs_len, 4)
    n_samples : int
    seed : int
    rows_per_call : int

    Returns
    -------
    ndarray, shape (n, n_samples, pred_len, n_outputs)
        Standardised outputs (``n_outputs``: 2 for a point head, 5 for a Gaussian head).
    """
    if n_samples < 1:
        raise ConfigError(f"mc_samples must be >= 1, got {n_samples}")
    n = x.shape[0]
    out = np.empty((n, n_samples, net.pred_len, net.n_outputs), dtype=np.float32)
    if n == 0:
        return out
    generator = torch.Generator(device=x.device).manual_seed(int(seed))
    windows_per_call = max(1, rows_per_call // n_samples)
    with torch.no_grad():
        for start in range(0, n, windows_per_call):
            chunk = x[start:start + windows_per_call]
            m = chunk.shape[0]
            rep = chunk.unsqueeze(0).expand(n_samples, -1, -1, -1).reshape(n_samples * m, *chunk.shape[1:])
            res = net(rep, generator).view(n_samples, m, net.pred_len, net.n_outputs)
            out[start:start + m] = res.transpose(0, 1).cpu().numpy()
    return out


# ------------------------------------------------------------ architectures
class LSTMPredictor(NetworkPredictor):
    """LSTM encoder-decoder (two encoder layers, one decoder layer).

    Parameters
    ----------
    hidden_size : int
        Units of each LSTM layer (default 64).

    Other Parameters
    ----------------
    dropout, mc, gaussian, ensemble, mdn, modes, mdn_rank, members, mc_samples, inference_dropout, epochs,
    batch_size, lr, patience, lr_patience, lr_factor, relative,
    cv_residual, speed_norm, seed, retrain, cache_dir, device, compile
        See :class:`NetworkPredictor`.
    """

    arch = "lstm"
    model_group = "lstm"
    quick_params = dict(_QUICK)
    tiny_params = {**_TINY_COMMON, "hidden_size": 16}

    def __init__(self, hidden_size: int = 64, **common: Any):
        self.hidden_size = hidden_size
        super().__init__(**common)


class CNNPredictor(NetworkPredictor):
    """1D CNN: three causal convolutions, max-pooling, up-sampling, dense output.

    Parameters
    ----------
    filters : list of 3 ints
        Filters of the convolutions (default 128, 64, 64).
    kernel_size : int
        Kernel size of the convolutions (default 5).
    pool_size : int
        Max-pooling size (default 2).
    head : {"flatten", "time-distributed"}
        Output layer; see :class:`bayes.models.CNN1D` (default ``"flatten"``).

    Other Parameters
    ----------------
    dropout, mc, gaussian, ensemble, mdn, modes, mdn_rank, members, mc_samples, inference_dropout, epochs,
    batch_size, lr, patience, lr_patience, lr_factor, relative,
    cv_residual, speed_norm, seed, retrain, cache_dir, device, compile
        See :class:`NetworkPredictor`.
    """

    arch = "cnn"
    model_group = "cnn"
    quick_params = dict(_QUICK)
    tiny_params = {**_TINY_COMMON, "filters": [16, 8, 8]}

    def __init__(
        self, filters: Sequence[int] = (128, 64, 64), kernel_size: int = 5, pool_size: int = 2,
        head: str = "flatten", **common: Any,
    ):
        self.filters = _stored(filters)
        self.kernel_size = kernel_size
        self.pool_size = pool_size
        self.head = head
        super().__init__(**common)

    def default_mdn_rank(self) -> int:
        """:data:`bayes.mdn.DEFAULT_CNN_RANK` for the flatten head, whose last layer maps 512 features to every
        step's outputs at once (full rank there costs 1.5x the ``-het`` network's training); full for the
        time-distributed head."""
        return DEFAULT_CNN_RANK if self.head == "flatten" else 0


class CNNLSTMPredictor(NetworkPredictor):
    """CNN-LSTM: two causal convolutions, flatten, LSTM decoder, dense per step.

    Parameters
    ----------
    filters : list of 2 ints
        Filters of the convolutions (default 128, 64).
    kernel_size : int
        Kernel size of the convolutions (default 5).
    hidden_size : int
        Units of the LSTM decoder (default 64).

    Other Parameters
    ----------------
    dropout, mc, gaussian, ensemble, mdn, modes, mdn_rank, members, mc_samples, inference_dropout, epochs,
    batch_size, lr, patience, lr_patience, lr_factor, relative,
    cv_residual, speed_norm, seed, retrain, cache_dir, device, compile
        See :class:`NetworkPredictor`.
    """

    arch = "cnn-lstm"
    model_group = "cnn-lstm"
    quick_params = dict(_QUICK)
    tiny_params = {**_TINY_COMMON, "filters": [16, 8], "hidden_size": 16}

    def __init__(
        self, filters: Sequence[int] = (128, 64), kernel_size: int = 5, hidden_size: int = 64, **common: Any,
    ):
        self.filters = _stored(filters)
        self.kernel_size = kernel_size
        self.hidden_size = hidden_size
        super().__init__(**common)


class LSTMCVAEPredictor(NetworkPredictor):
    """Conditional variational autoencoder of whole paths on the LSTM encoder (:mod:`bayes.cvae`).

    Its forecast is ``n_samples`` paths per window drawn from the learned
    prior ``p(z | past)`` and the decoder's Gaussians (a sample forecast).
    The input representation and its options (``relative``,
    ``cv_residual``, ``speed_norm``), the training recipe, the model cache
    and persistence are every network's (:class:`NetworkPredictor`); it
    takes none of the grid's mode parameters (``mc``, ``gaussian``, ...).

    Parameters
    ----------
    hidden_size : int
        Units of every LSTM and hidden layer (default 64, the ``lstm``'s).
    latent_dim : int
        Dimensions of the latent ``z`` (default :data:`bayes.cvae.DEFAULT_LATENT_DIM`, 8).
    kl_weight : float
        Weight of ``KL(q || p)`` (default 1: the ELBO itself).
    variety_k : int
        1 (default): train the ELBO; K >= 2: train the best-of-K variety
        loss instead (the best of K prior samples, not the likelihood; see
        :mod:`bayes.cvae`).
    n_samples : int
        Paths drawn per window at prediction (default
        :data:`bayes.cvae.DEFAULT_CVAE_SAMPLES`, 30, the MC networks'
        ``mc_samples``). Prediction only: not in the model-cache key.

    Other Parameters
    ----------------
    dropout, epochs, batch_size, lr, patience, lr_patience, lr_factor, relative, cv_residual, speed_norm, seed,
    retrain, cache_dir, device, compile
        See :class:`NetworkPredictor`; ``dropout`` defaults to 0 under the
        name ``lstm-cvae`` (the spread is the latent's; dropout noise in
        training would be learned as spread, as the ``-het`` heads do).
    """

    arch = "lstm-cvae"
    model_group = "lstm-cvae"
    probabilistic = True
    variant_params = ()
    quick_params = dict(_QUICK)
    tiny_params = {**_TINY_COMMON, "hidden_size": 16}
    #: Parameters of the grid's modes, which a CVAE neither takes nor reports.
    MODE_PARAMS = ("mc", "gaussian", "ensemble", "laplace", "mdn", "modes", "mdn_rank", "members", "laplace_hessian",
                   *sorted(MC_ONLY_PARAMS))

    def __init__(self, hidden_size: int = 64, latent_dim: int = DEFAULT_LATENT_DIM, kl_weight: float = 1.0,
                 variety_k: int = 1, n_samples: int = DEFAULT_CVAE_SAMPLES, **common: Any):
        self.hidden_size = hidden_size
        self.latent_dim = latent_dim
        self.kl_weight = kl_weight
        self.variety_k = variety_k
        self.n_samples = n_samples
        super().__init__(**common)
        self.probabilistic = True

    @classmethod
    def _unused_params(cls, variant: Mapping[str, Any]) -> Collection[str]:
        return set(cls.MODE_PARAMS)

    def _check_cvae(self) -> None:
        modes = [k for k in ("mc", "gaussian", "ensemble", "laplace", "mdn") if getattr(self, k)]
        if modes:
            raise ConfigError(f"{self.name}: a CVAE is a network of its own, not combined with {', '.join(modes)}")
        check_cvae_params(self.latent_dim, self.kl_weight, self.variety_k, self.name)
        if isinstance(self.n_samples, bool) or not isinstance(self.n_samples, (int, np.integer)) \
                or self.n_samples < MIN_SAMPLES:
            raise ConfigError(f"{self.name}: n_samples must be an integer >= {MIN_SAMPLES} (and 20 for best-of-20), "
                              f"got {self.n_samples!r}")

    def _train_config(self) -> TrainConfig:
        self._check_cvae()
        return TrainConfig(
            epochs=int(self.epochs), batch_size=int(self.batch_size), lr=float(self.lr),
            patience=int(self.patience), lr_patience=int(self.lr_patience), lr_factor=float(self.lr_factor),
            seed=int(self.seed), loss="elbo" if int(self.variety_k) == 1 else "variety", compile=bool(self.compile),
        )

    def _training_params(self) -> dict[str, Any]:
        """Every parameter but the prediction-only ``n_samples`` (and those of the base class's rule)."""
        params = super()._training_params()
        params.pop("n_samples", None)
        return params

    def _new_network(self, obs_len: int, pred_len: int) -> TrajectoryCVAE:
        self._check_cvae()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.seed))
            return TrajectoryCVAE(obs_len, pred_len, dropout=float(self.dropout), hidden_size=int(self.hidden_size),
                                  latent_dim=int(self.latent_dim), kl_weight=float(self.kl_weight),
                                  variety_k=int(self.variety_k))

    def _fit(self, train: Windows, val: Windows | None) -> None:
        super()._fit(train, val)
        self.fit_info_["loss"] = self._train_config().loss

    def _predict(self, obs: Windows, horizon: int, seed: int) -> Forecast:
        """``n_samples`` paths per window from the prior and the decoder (:func:`bayes.cvae.cvae_samples`)."""
        self._check_obs(obs, horizon)
        self._check_cvae()
        x = self.normaliser_.inputs(obs).to(self.device_)
        raw = cvae_samples(self.net_, x, int(self.n_samples), seed, MC_ROWS_PER_CALL)
        return Forecast.from_samples(self.normaliser_.to_world(raw, obs.obs, obs.dt)[:, :, :horizon])
