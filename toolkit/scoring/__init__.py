"""Scoring on the worker side: evaluation, strata of windows, one job in this process."""
