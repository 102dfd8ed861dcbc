"""Scoring, on the worker's side: one predictor on one split, scored by every metric, into a job result.

- :mod:`~toolkit.scoring.evaluate` — fit, predict on hidden futures, score every metric (:class:`EvalResult`).
- :mod:`~toolkit.scoring.strata` — strata of test windows (trajectory categories, difficulty tiers).
- :mod:`~toolkit.scoring.job` — the toolkit's job executor: split, predictor, evaluation, :class:`JobResult`.
"""
