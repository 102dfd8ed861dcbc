"""Prediction files computed elsewhere: read, checked, replayed as a predictor.

- :mod:`~toolkit.evaluation.predictions` — prediction files (:func:`predictor_from_overrides`).

Scoring lives in :mod:`toolkit.scoring`, results and leaderboard rows in
:mod:`toolkit.results`, their printed forms in :mod:`toolkit.reporting`.
"""
