"""Reporting: what people read of saved results — printed tables, figures, reports.

- :mod:`~toolkit.reporting.view` — tables (text, Markdown, LaTeX, HTML, CSV), ranks, baseline differences.
- :mod:`~toolkit.reporting.show` — a saved leaderboard printed (``cli.py show``).
- :mod:`~toolkit.reporting.plots` — the drawing functions (matplotlib), :class:`FigureOptions`.
- :mod:`~toolkit.reporting.figures` — figures from a saved run (:func:`load_run`).
- :mod:`~toolkit.reporting.report` — the HTML and Markdown report of a leaderboard.
"""
