"""Experiments: compare, sweeps, the paper's reproduction, figures and reports.

- :mod:`~toolkit.experiments.layout` — every path of a run (:class:`RunDirectory`) and of the report.
- :mod:`~toolkit.experiments.compare` — a grid of jobs to the leaderboard files.
- :mod:`~toolkit.experiments.validation`, :mod:`~toolkit.experiments.options` — the checks of options, and the
  command line's option blocks as typed configurations.
- :mod:`~toolkit.experiments.sweep` — one parameter over values, as one grid.
- :mod:`~toolkit.experiments.figures`, :mod:`~toolkit.experiments.plots` — figures from saved results.
- :mod:`~toolkit.experiments.predictions` — a comparison's windows exported, its prediction files as jobs.
- :mod:`~toolkit.experiments.notebook` — :func:`toolkit.compare`, the leaderboard as a DataFrame.
- :mod:`~toolkit.experiments.paper`, :mod:`~toolkit.experiments.reproduce` — the paper's Table 1 and the report.
"""
