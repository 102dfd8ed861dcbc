"""Neural forecasters: LSTM encoder-decoder, 1D CNN, CNN-LSTM, each with eight uncertainty modes.

One class per architecture (:class:`~bayes.predictors.LSTMPredictor`,
:class:`~bayes.predictors.CNNPredictor`, :class:`~bayes.predictors.CNNLSTMPredictor`);
24 of the registered names are the grid of :mod:`bayes.variants`, architecture x
mode, declared there once as data: ``lstm``, ``cnn`` and ``cnn-lstm`` (dropout
off at inference), ``-mc`` (MC dropout: N stochastic passes, their mean and
covariance), ``-het`` (a Gaussian head, one pass), ``-het-mc`` (the mixture of
MC-dropout passes of the Gaussian head), ``-ens`` (deep ensembles of
Gaussian-head networks, :mod:`bayes.ensemble`, mixtures in :mod:`bayes.mixture`),
``-la`` and ``-het-la`` (last-layer Laplace approximations, :mod:`bayes.laplace`,
the optional ``laplace`` extra) and ``-mdn`` (mixture-density heads of K
whole-path Gaussian modes, :mod:`bayes.mdn`); beside the grid, ``lstm-cvae``
(:class:`~bayes.predictors.LSTMCVAEPredictor`, a conditional variational
autoencoder, :mod:`bayes.cvae`). See :mod:`bayes.models` (architectures),
:mod:`bayes.training` (representation, normalisation, training recipe),
:mod:`bayes.cache` (model cache) and :mod:`bayes.predictors` (the predictors).

Importing this package registers nothing and imports no torch: the names of
:mod:`bayes.predictors` (``bayes.LSTMPredictor``, ...) are imported when first
asked for.
"""

import importlib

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


def __getattr__(name: str):
    """A name of :mod:`bayes.predictors`, imported on first use (see the module docstring)."""
    if name in __all__:
        return getattr(importlib.import_module("bayes.predictors"), name)
    raise AttributeError(f"module 'bayes' has no attribute {name!r}")
