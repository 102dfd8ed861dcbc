"""MC-dropout neural forecasters: LSTM encoder-decoder, 1D CNN, CNN-LSTM.

Importing the package registers six predictors: ``lstm``, ``cnn`` and
``cnn-lstm`` (dropout off at inference) and ``lstm-mc``, ``cnn-mc`` and
``cnn-lstm-mc`` (MC dropout: N stochastic passes, their mean and covariance).
See :mod:`bayes.models` (architectures), :mod:`bayes.training`
(representation, normalisation, training recipe), :mod:`bayes.cache` (model
cache) and :mod:`bayes.predictors` (the predictors).
"""

from bayes.predictors import (
    CNNLSTMMCPredictor,
    CNNLSTMPredictor,
    CNNMCPredictor,
    CNNPredictor,
    LSTMMCPredictor,
    LSTMPredictor,
    NetworkPredictor,
)

__all__ = [
    "NetworkPredictor",
    "LSTMPredictor",
    "LSTMMCPredictor",
    "CNNPredictor",
    "CNNMCPredictor",
    "CNNLSTMPredictor",
    "CNNLSTMMCPredictor",
]
