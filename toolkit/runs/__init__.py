"""Runs: a job runner that knows job specifications and results only, on local, Dask and inline backends.

What one job does is the executor's the runner is handed (by its dotted
name, see :mod:`toolkit.runs.execute`); the runner never imports scoring,
aggregation or the metrics. Results are :class:`toolkit.results.result.JobResult`,
kept by :class:`toolkit.results.store.ResultStore`.

- :mod:`~toolkit.runs.jobs` — :class:`JobSpec`, stable job keys, the data fingerprint.
- :mod:`~toolkit.runs.execute` — jobs in this process by a named executor (:class:`JobContext`).
- :mod:`~toolkit.runs.local` — worker processes (``python -m toolkit.runs.local``), timeouts, process groups.
- :mod:`~toolkit.runs.dask` — the same jobs on a Dask cluster.
- :mod:`~toolkit.runs.display` — the progress display: :class:`RunProgress` (counts, phases), rendering.
- :mod:`~toolkit.runs.schedule` — the order jobs start in (longest first, by an estimated cost) and worker use.
- :mod:`~toolkit.runs.runner` — a grid of jobs: :class:`RunOptions`, skipping stored jobs, the backends.
"""
