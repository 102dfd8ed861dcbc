"""The fixed sets of values that options take: one definition each, importable without numpy, torch or scipy.

Each set belongs to the module that gives its values a meaning and is
re-exported there (``toolkit.data.protocols.PROTOCOLS``,
``toolkit.runs.runner.BACKENDS``, ``toolkit.reporting.view.FORMATS``,
``toolkit.predictors.recalibration.METHODS``, ...); it is defined here, below
every floor, so that the command line can list the choices in ``--help`` and
refuse others while parsing, without importing the modules that use them.
"""

from __future__ import annotations

__all__ = [
    "PROTOCOLS", "CARD_PROTOCOL", "BACKENDS", "FORMATS", "METHODS", "DEVICES", "FIGURE_KINDS", "EXPORT_FORMATS",
    "STRATIFICATIONS", "FIGURE_FORMATS", "WINDOW_RULES", "DEFAULT_WINDOW_RULE",
]

#: Protocols of a split (:mod:`toolkit.data.protocols`).
PROTOCOLS = ("within", "loo", "random")
#: Rules by which ``loo`` cuts the built-in scenes into windows (:mod:`toolkit.data.protocols`): Social-GAN's
#: loader (the default), Trajectron++'s, and the constant-velocity paper's (futures cut short allowed).
WINDOW_RULES = ("sgan", "trajectron", "cvm")
#: The window rule of ``loo`` when none is named.
DEFAULT_WINDOW_RULE = "sgan"
#: The protocol of a dataset card's own ``[split]``.
CARD_PROTOCOL = "card"
#: Where the jobs of a grid run (:mod:`toolkit.runs.runner`).
BACKENDS = ("local", "dask", "inline")
#: Output formats of a printed leaderboard (:func:`toolkit.reporting.view.render_leaderboard`).
FORMATS = ("table", "markdown", "latex", "csv", "json")
#: Recalibration methods, as in ``--recalibrate`` (``none`` leaves a predictor as it is).
METHODS = ("none", "scale", "conformal", "conformal-speed", "aci")
#: Device names a torch predictor accepts (:mod:`toolkit.predictors.devices`).
DEVICES = ("auto", "cpu", "cuda")
#: Figures drawn from saved results (:func:`toolkit.reporting.figures.draw_figures`).
FIGURE_KINDS = ("window", "covariance", "reliability", "rank", "steps", "sweep", "strata", "rolling", "all")
#: Formats of exported windows (:mod:`toolkit.data.exchange`).
EXPORT_FORMATS = ("npz", "ndjson")
#: What ``--by`` takes: strata of the test windows (:mod:`toolkit.scoring.strata`).
STRATIFICATIONS = ("category", "difficulty", "speed")
#: Formats a figure can be written in (:mod:`toolkit.reporting.plots`).
FIGURE_FORMATS = ("png", "pdf", "svg")
