"""The grid of network predictors, declared once as data: architecture x uncertainty mode.

Three architectures (:data:`ARCHITECTURES`: ``lstm``, ``cnn``, ``cnn-lstm``,
one class each in :mod:`bayes.predictors`) times eight uncertainty modes
(:data:`MODES`) give the 24 registered names, ``<arch>`` for the point
(deterministic) mode and ``<arch>-<mode>`` for the others:

=========  ===========================================  ==============  ================
mode       variant parameters                           probabilistic   model group
=========  ===========================================  ==============  ================
(point)    none                                         no              ``<arch>``
``mc``     ``mc=True``                                  yes             ``<arch>``
``het``    ``gaussian=True``                            yes             ``<arch>-het``
``het-mc`` ``gaussian=True, mc=True``                   yes             ``<arch>-het``
``ens``    ``gaussian=True, ensemble=True, dropout=0``  yes             ``<arch>-ens``
``la``     ``laplace=True`` (needs laplace-torch)       yes             ``<arch>``
``het-la`` ``gaussian=True, laplace=True`` (idem)       yes             ``<arch>-het``
``mdn``    ``mdn=True`` (``modes`` K, default 5)        yes             ``<arch>-mdn``
=========  ===========================================  ==============  ================

Variants of one model group share one trained network (a variant changes
prediction, not training; see :mod:`bayes.predictors`). Beside the grid,
:data:`SINGLES` declares the networks of one architecture only:
``lstm-cvae`` (a conditional VAE, :mod:`bayes.cvae`; ``dropout=0``, model
group ``lstm-cvae``). :data:`VARIANTS`, a
tuple of :class:`~toolkit.predictors.base.PredictorDeclaration`, is the
object of the entry point ``bayes`` of the group
``traj_toolkit.predictor_tables`` (``pyproject.toml``): the registry and
``traj predictors`` read it without importing torch; a predictor's class is
imported when one is created.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from toolkit.predictors.declaration import PredictorDeclaration

__all__ = ["Architecture", "Mode", "ARCHITECTURES", "MODES", "GRID", "SINGLES", "VARIANTS", "LAPLACE_PACKAGE",
           "variant_name"]

#: What the Laplace variants need beyond the toolkit's dependencies (module -> install hint).
LAPLACE_PACKAGE = {"laplace": 'laplace-torch: pip install torch==2.13.0 -e ".[laplace]"'}


@dataclass(frozen=True)
class Architecture:
    """A network architecture of the grid.

    Parameters
    ----------
    name : str
        The registered name of its point variant and the prefix of the others (``cnn-lstm``).
    target : str
        Its predictor class, ``"module:QualName"``.
    label, plural : str
        How descriptions name it (``"1D CNN"``, ``"1D CNNs"``).
    point_description : str
        The description of its point (deterministic) variant.
    """

    name: str
    target: str
    label: str
    plural: str
    point_description: str


@dataclass(frozen=True)
class Mode:
    """An uncertainty mode of the grid.

    Parameters
    ----------
    suffix : str
        Appended to the architecture's name (``"het-mc"``); empty for the point mode.
    defaults : mapping
        The variant parameters it sets (the mode flags; an ensemble also ``dropout=0``).
    probabilistic : bool
    group_suffix : str
        Its model group is ``<arch><group_suffix>`` (``""``: the point network's).
    description : str
        A template with ``{label}`` and ``{plural}`` (empty: the architecture's ``point_description``).
    requires : mapping
        Optional modules it needs (module -> install hint).
    """

    suffix: str
    defaults: Mapping[str, Any]
    probabilistic: bool
    group_suffix: str
    description: str
    requires: Mapping[str, str] = field(default_factory=dict)


ARCHITECTURES = (
    Architecture("lstm", "bayes.predictors:LSTMPredictor", "LSTM encoder-decoder", "LSTM encoder-decoders",
                 "LSTM encoder-decoder, dropout off at inference (deterministic)"),
    Architecture("cnn", "bayes.predictors:CNNPredictor", "1D CNN", "1D CNNs",
                 "1D CNN (causal convolutions), dropout off at inference (deterministic)"),
    Architecture("cnn-lstm", "bayes.predictors:CNNLSTMPredictor", "CNN-LSTM", "CNN-LSTMs",
                 "CNN-LSTM (convolutions + LSTM decoder), dropout off at inference"),
)

MODES = (
    Mode("", {}, False, "", ""),
    Mode("mc", {"mc": True}, True, "", "{label} with MC dropout (N stochastic passes)"),
    # heteroscedastic heads (a bivariate Gaussian per step, trained with its NLL): -het and -het-mc share a model
    Mode("het", {"gaussian": True}, True, "-het", "{label} with a Gaussian head, one pass (dropout off)"),
    Mode("het-mc", {"gaussian": True, "mc": True}, True, "-het",
         "{label} with a Gaussian head and MC dropout (mixture)"),
    # deep ensembles of Gaussian-head networks (M members, no dropout), trained as one vectorised model
    Mode("ens", {"gaussian": True, "ensemble": True, "dropout": 0.0}, True, "-ens",
         "Deep ensemble of Gaussian-head {plural} (mixture of members)"),
    # last-layer Laplace approximations, fitted after training on the model of their base variant, whose
    # model group they join: -la on the point network, -het-la on the Gaussian-head one
    Mode("la", {"laplace": True}, True, "", "{label} with a last-layer Laplace approximation (joint Gaussian)",
         LAPLACE_PACKAGE),
    Mode("het-la", {"gaussian": True, "laplace": True}, True, "-het",
         "Gaussian-head {label} with a last-layer Laplace approximation", LAPLACE_PACKAGE),
    # mixture-density heads (bayes.mdn): K whole-path Gaussian modes with weights, trained with the mixture's NLL
    Mode("mdn", {"mdn": True}, True, "-mdn",
         "{label} with a mixture-density head (K whole-path Gaussian modes with weights)"),
)


def variant_name(arch: Architecture, mode: Mode) -> str:
    """``<arch>`` for the point mode, else ``<arch>-<mode>`` (``cnn-lstm-het-mc``)."""
    return f"{arch.name}-{mode.suffix}" if mode.suffix else arch.name


def _declare(arch: Architecture, mode: Mode) -> PredictorDeclaration:
    description = mode.description.format(label=arch.label, plural=arch.plural) or arch.point_description
    return PredictorDeclaration(
        name=variant_name(arch, mode), target=arch.target, description=description,
        probabilistic=mode.probabilistic, defaults=mode.defaults, model_group=arch.name + mode.group_suffix,
        requires=mode.requires,
    )


#: The 24 networks of the grid, mode by mode.
GRID: tuple[PredictorDeclaration, ...] = tuple(_declare(arch, mode) for mode in MODES for arch in ARCHITECTURES)

#: Networks outside the grid: an architecture with a model of its own kind. ``lstm-cvae``
#: (:mod:`bayes.cvae`) trains without dropout (its spread is its latent's).
SINGLES: tuple[PredictorDeclaration, ...] = (
    PredictorDeclaration(
        name="lstm-cvae", target="bayes.predictors:LSTMCVAEPredictor",
        description="Conditional VAE on the LSTM encoder: learned prior p(z | past), ELBO; paths from the prior",
        probabilistic=True, defaults={"dropout": 0.0}, model_group="lstm-cvae",
    ),
)

#: Every network predictor: the grid's 24 and :data:`SINGLES` (the entry point ``bayes`` of
#: ``traj_toolkit.predictor_tables``).
VARIANTS: tuple[PredictorDeclaration, ...] = GRID + SINGLES
