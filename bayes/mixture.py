"""Mixtures of Gaussian forecasts (heteroscedastic MC dropout, ensembles, mixture-density heads).

Their moments, samples and density live with the forecast type, in
:mod:`toolkit.mixture` (one home for every family); the names are importable
here as they always were.
"""

from __future__ import annotations

from toolkit.mixture import GaussianMixture, mixture_moments, sample_mixture

__all__ = ["GaussianMixture", "mixture_moments", "sample_mixture"]
