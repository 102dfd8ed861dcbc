"""Results: one job's result, the results store, and from results to leaderboard rows (parent side).

- :mod:`~toolkit.results.result` — :class:`JobResult` and its declared facts (:data:`FACTS`): the record layout.
- :mod:`~toolkit.results.store` — the results store (one JSON and one NPZ file per finished job).
- :mod:`~toolkit.results.layout` — every path of a run (:class:`RunDirectory`) and of a report.
- :mod:`~toolkit.results.bootstrap` — intervals that resample pedestrians, paired differences.
- :mod:`~toolkit.results.step_rows` — per-step rows of the step curves, with intervals.
- :mod:`~toolkit.results.leaderboard` — the one row builder, its declared columns, CSV files.
- :mod:`~toolkit.results.aggregate` — results to rows: seeds, means over datasets, strata, baselines, kept rows.
- :mod:`~toolkit.results.reference` — the reference bundle: built-in predictors' rows and pedestrian sums.
"""
