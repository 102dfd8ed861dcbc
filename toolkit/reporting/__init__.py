"""Reporting: the printed forms of saved leaderboards.

- :mod:`~toolkit.reporting.view` — tables (text, Markdown, LaTeX, HTML, CSV), ranks, baseline differences.
"""
