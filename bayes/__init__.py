"""MC-dropout neural forecasters: LSTM encoder-decoder, 1D CNN, CNN-LSTM.

One class per architecture (:class:`LSTMPredictor`, :class:`CNNPredictor`,
:class:`CNNLSTMPredictor`), each offered as two registered variants: ``lstm``,
``cnn`` and ``cnn-lstm`` (dropout off at inference) and ``lstm-mc``,
``cnn-mc`` and ``cnn-lstm-mc`` (MC dropout: N stochastic passes, their mean
and covariance). The variants are declared as entry points of the group
``traj_toolkit.predictors`` in ``pyproject.toml``; importing this package
registers nothing. See :mod:`bayes.models` (architectures),
:mod:`bayes.training` (representation, normalisation, training recipe),
:mod:`bayes.cache` (model cache) and :mod:`bayes.predictors` (the predictors).
"""

from bayes.predictors import (
    CNN,
    CNN_LSTM,
    CNN_LSTM_MC,
    CNN_MC,
    LSTM,
    LSTM_MC,
    CNNLSTMPredictor,
    CNNPredictor,
    LSTMPredictor,
    NetworkPredictor,
)

__all__ = [
    "NetworkPredictor",
    "LSTMPredictor",
    "CNNPredictor",
    "CNNLSTMPredictor",
    "LSTM",
    "LSTM_MC",
    "CNN",
    "CNN_MC",
    "CNN_LSTM",
    "CNN_LSTM_MC",
]
