"""Evaluation: scoring one predictor on one split, bootstrap intervals, aggregation and leaderboard rows.

- :mod:`~toolkit.evaluation.evaluate` — fit, predict on hidden futures, score every metric (:class:`EvalResult`).
- :mod:`~toolkit.evaluation.bootstrap` — intervals that resample pedestrians, paired differences.
- :mod:`~toolkit.evaluation.steps` — per-step rows of the step curves, with intervals.
- :mod:`~toolkit.evaluation.leaderboard` — the one row builder, CSV columns and files, printed tables.
- :mod:`~toolkit.evaluation.aggregate` — scored jobs to rows: seeds, means over datasets, baselines.
"""
