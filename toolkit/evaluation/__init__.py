"""Evaluation: scoring one predictor on one split, bootstrap intervals, aggregation and leaderboard rows.

- :mod:`~toolkit.scoring.evaluate` — fit, predict on hidden futures, score every metric (:class:`EvalResult`).
- :mod:`~toolkit.results.bootstrap` — intervals that resample pedestrians, paired differences.
- :mod:`~toolkit.results.steps` — per-step rows of the step curves, with intervals.
- :mod:`~toolkit.results.leaderboard` — the one row builder, CSV columns and files, printed tables.
- :mod:`~toolkit.results.aggregate` — scored jobs to rows: seeds, means over datasets, baselines.
- :mod:`~toolkit.evaluation.predictions` — prediction files computed elsewhere: read, checked, replayed as a predictor.
"""
