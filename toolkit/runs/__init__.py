"""Runs: jobs and their keys, records and the results store, and the local, Dask and inline backends.

- :mod:`~toolkit.runs.jobs` — :class:`JobSpec`, stable job keys, the data fingerprint.
- :mod:`~toolkit.results.result` — the layout of a job record: writing it, named readers, scored jobs.
- :mod:`~toolkit.results.store` — the results store (one JSON and one NPZ file per finished job).
- :mod:`~toolkit.scoring.job` — one job in this process.
- :mod:`~toolkit.runs.local` — worker processes (``python -m toolkit.runs.local``), timeouts, process groups.
- :mod:`~toolkit.runs.dask` — the same jobs on a Dask cluster.
- :mod:`~toolkit.runs.display` — the progress display: :class:`RunProgress` (counts, phases), rendering.
- :mod:`~toolkit.runs.schedule` — the order jobs start in (longest first, by an estimated cost) and worker use.
- :mod:`~toolkit.runs.runner` — a grid of jobs: :class:`RunOptions`, skipping stored jobs, the backends.
"""
