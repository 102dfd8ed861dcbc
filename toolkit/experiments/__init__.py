"""Experiments: compare, sweeps, the paper's reproduction, figures and reports."""
