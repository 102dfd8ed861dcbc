"""Experiments: compare, sweeps and the paper's reproduction.

- :mod:`~toolkit.experiments.compare` — a grid of jobs to the leaderboard files.
- :mod:`~toolkit.experiments.validation`, :mod:`~toolkit.experiments.options` — the checks of options, and the
  command line's option blocks as typed configurations.
- :mod:`~toolkit.experiments.sweep` — one parameter over values, as one grid.
- :mod:`~toolkit.experiments.prediction_jobs` — a comparison's windows exported, its prediction files as jobs.
- :mod:`~toolkit.experiments.notebook` — :func:`toolkit.compare`, the leaderboard as a DataFrame.
- :mod:`~toolkit.experiments.paper`, :mod:`~toolkit.experiments.reproduce` — the paper's Table 1 and the report.

The paths of a run are :mod:`toolkit.results.layout`; figures, reports and
printed tables are :mod:`toolkit.reporting`.
"""
