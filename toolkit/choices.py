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
    "PREDICTOR_SETS", "EVERY_PREDICTOR", "DEFAULT_PREDICTOR_SET",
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
FIGURE_KINDS = ("window", "modes", "covariance", "reliability", "rank", "steps", "sweep", "strata", "rolling", "all")
#: Formats of exported windows (:mod:`toolkit.data.exchange`).
EXPORT_FORMATS = ("npz", "ndjson")
#: What ``--by`` takes: strata of the test windows (:mod:`toolkit.scoring.strata`).
STRATIFICATIONS = ("category", "difficulty", "speed")
#: Formats a figure can be written in (:mod:`toolkit.reporting.plots`).
FIGURE_FORMATS = ("png", "pdf", "svg")

#: Named sets of predictors that ``--predictors`` takes beside (and mixed with) predictor names
#: (:mod:`toolkit.predictors.sets`): name to (what it is for, its members). ``all`` is not listed: it is
#: every registered predictor, plug-ins included (:data:`EVERY_PREDICTOR`).
PREDICTOR_SETS: dict[str, tuple[str, tuple[str, ...]]] = {
    "core": (
        "the smallest set that asks whose confidence can be trusted: constant velocity, a Kalman filter, a GP, "
        "and one MC-dropout, one heteroscedastic and one ensemble network",
        ("cv", "kalman-cv", "gp-time", "lstm-mc", "lstm-het", "lstm-ens"),
    ),
    "paper": (
        "the seed paper's six networks (deterministic and MC dropout) beside constant velocity, a Kalman "
        "filter and a GP",
        ("lstm", "lstm-mc", "cnn", "cnn-mc", "cnn-lstm", "cnn-lstm-mc", "cv", "kalman-cv", "gp-time"),
    ),
    "baselines": (
        "every classical predictor: constant velocity (and its sampled form), Kalman filters, Gaussian "
        "processes, social force",
        ("cv", "cv-avoid", "cv-sampler", "kalman-cv", "kalman-adaptive", "kalman-imm", "gp-time", "gp-regression",
         "social-force", "social-force-gauss"),
    ),
    "networks": (
        "every network: three architectures, each deterministic, MC dropout, heteroscedastic (one pass and MC), "
        "ensemble, Laplace (Gaussian head and not) and mixture density; and the LSTM conditional VAE",
        (*(f"{arch}{variant}" for arch in ("lstm", "cnn", "cnn-lstm")
           for variant in ("", "-mc", "-het", "-het-mc", "-ens", "-la", "-het-la", "-mdn")), "lstm-cvae"),
    ),
    "uncertainty": (
        "one predictor of each family of uncertainty, beside constant velocity: Kalman filter, GP, "
        "social-force spread, MC dropout, heteroscedastic, heteroscedastic MC, ensemble, Laplace, mixture density, "
        "conditional VAE",
        ("cv", "kalman-cv", "gp-time", "social-force-gauss", "lstm-mc", "lstm-het", "lstm-het-mc", "lstm-ens",
         "lstm-la", "lstm-mdn", "lstm-cvae"),
    ),
}
#: The set name meaning every registered predictor (also what an empty ``--predictors`` means).
EVERY_PREDICTOR = "all"
#: The set compare runs when ``--predictors`` is not given.
DEFAULT_PREDICTOR_SET = "core"
