"""Runs: jobs and their keys, records and the results store, and the local, Dask and inline backends."""
