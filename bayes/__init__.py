"""MC-dropout neural forecasters: LSTM encoder-decoder, 1D CNN, CNN-LSTM.

One class per architecture (:class:`LSTMPredictor`, :class:`CNNPredictor`,
:class:`CNNLSTMPredictor`), each offered as two registered variants: ``lstm``,
``cnn`` and ``cnn-lstm`` (dropout off at inference) and ``lstm-mc``,
``cnn-mc`` and ``cnn-lstm-mc`` (MC dropout: N stochastic passes, their mean
and covariance); with a Gaussian head, ``lstm-het`` etc. (one pass) and
``lstm-het-mc`` etc. (the mixture of MC-dropout passes); and ``lstm-ens``
etc., deep ensembles of Gaussian-head networks (:mod:`bayes.ensemble`,
mixtures in :mod:`bayes.mixture`); and ``lstm-la`` etc., last-layer Laplace
approximations (:mod:`bayes.laplace`, the optional ``laplace`` extra).
The variants are declared as entry points of the group
``traj_toolkit.predictors`` in ``pyproject.toml``; importing this package
registers nothing. See :mod:`bayes.models` (architectures),
:mod:`bayes.training` (representation, normalisation, training recipe),
:mod:`bayes.cache` (model cache) and :mod:`bayes.predictors` (the predictors).
"""

from bayes.predictors import *  # noqa: F401,F403 - the classes and registered variants
from bayes.predictors import __all__  # noqa: F401
