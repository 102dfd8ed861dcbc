"""The seed paper's published numbers, kept for the reproduction report.

A. Nayak, A. Eskandarian and Z. Doerzaph, "Uncertainty estimation of
pedestrian future trajectory using Bayesian approximation", IEEE Open Journal
of Intelligent Transportation Systems, 2022. Table 1: ADE / FDE in metres,
8 observed and 12 predicted steps (3.2 s -> 4.8 s), dropout p = 0.2,
N = 30 passes for the MC variants, each scene's windows split 80 / 20 at
random (our ``random`` protocol).
"""

from __future__ import annotations

__all__ = ["PAPER_CITATION", "PAPER_TABLE1", "PAPER_SETTING"]

PAPER_CITATION = (
    "A. Nayak, A. Eskandarian and Z. Doerzaph, \"Uncertainty estimation of pedestrian future trajectory "
    "using Bayesian approximation\", IEEE Open Journal of Intelligent Transportation Systems, 2022, Table 1"
)

#: The setting of Table 1.
PAPER_SETTING = {"obs_len": 8, "pred_len": 12, "dropout": 0.2, "mc_samples": 30, "datasets": ["eth", "zara1", "zara2"]}

#: predictor name -> dataset -> (ADE, FDE) in metres.
PAPER_TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "lstm": {"eth": (0.54, 0.94), "zara1": (0.51, 0.96), "zara2": (0.53, 0.96)},
    "cnn": {"eth": (0.71, 0.90), "zara1": (0.75, 1.02), "zara2": (0.86, 1.16)},
    "cnn-lstm": {"eth": (0.68, 1.11), "zara1": (0.73, 0.99), "zara2": (0.95, 1.27)},
    "lstm-mc": {"eth": (0.55, 0.94), "zara1": (0.51, 0.96), "zara2": (0.54, 0.96)},
    "cnn-mc": {"eth": (0.69, 0.84), "zara1": (0.73, 0.99), "zara2": (0.85, 1.15)},
    "cnn-lstm-mc": {"eth": (0.48, 0.82), "zara1": (0.50, 0.83), "zara2": (0.77, 1.12)},
}
