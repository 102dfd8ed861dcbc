"""Figures (matplotlib, headless PNG): windows, covariances, reliability diagrams, sweeps.

Every function takes plain arrays or leaderboard rows and writes one PNG
atomically; nothing here trains or evaluates.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from toolkit._io import atomic_write_bytes

__all__ = [
    "plot_window",
    "plot_covariance_components",
    "plot_reliability",
    "plot_rank_histogram",
    "plot_metric_against",
    "save_figure",
]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Write a figure as PNG atomically and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    _plt().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _ellipse_xy(mean: np.ndarray, cov: np.ndarray, n_sigma: float = 2.0, n_points: int = 64) -> np.ndarray:
    """Points of the ``n_sigma`` ellipse of ``N(mean, cov)``, shape ``(n_points, 2)``."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0.0, None)
    t = np.linspace(0, 2 * np.pi, n_points)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    return mean + n_sigma * (circle * np.sqrt(vals)) @ vecs.T


def plot_window(
    path: str | Path,
    obs: np.ndarray,
    truth: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray | None = None,
    samples: np.ndarray | None = None,
    *,
    title: str = "",
    max_samples: int = 30,
) -> Path:
    """One window: observed steps, truth, sample paths, the mean path and 2-sigma ellipses.

    Parameters
    ----------
    obs : ndarray, shape (obs_len, 2)
    truth : ndarray, shape (horizon, 2)
    mean : ndarray, shape (horizon, 2)
    cov : ndarray, shape (horizon, 2, 2), optional
    samples : ndarray, shape (n_samples, horizon, 2), optional
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5))
    if samples is not None:
        for k, s in enumerate(samples[:max_samples]):
            path_xy = np.vstack([obs[-1:], s])
            ax.plot(path_xy[:, 0], path_xy[:, 1], color="tab:orange", alpha=0.25, lw=0.8,
                    label="MC samples" if k == 0 else None)
    if cov is not None:
        for h in range(len(mean)):
            e = _ellipse_xy(mean[h], cov[h])
            ax.plot(e[:, 0], e[:, 1], color="tab:red", alpha=0.5, lw=0.8, label="2σ region" if h == 0 else None)
    ax.plot(obs[:, 0], obs[:, 1], "o-", color="tab:blue", ms=3, label="observed")
    t = np.vstack([obs[-1:], truth])
    ax.plot(t[:, 0], t[:, 1], "o-", color="tab:green", ms=3, label="ground truth")
    m = np.vstack([obs[-1:], mean])
    ax.plot(m[:, 0], m[:, 1], "s--", color="black", ms=3, label="mean forecast")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_covariance_components(
    path: str | Path, curves: dict[str, np.ndarray], *, dt: float = 0.4, title: str = ""
) -> Path:
    """Sigma_xx, Sigma_yy and Sigma_xy per horizon step, one line per predictor (or window).

    Parameters
    ----------
    curves : dict
        Label to covariances per step, shape ``(horizon, 2, 2)`` (m^2).
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharex=True)
    for label, cov in curves.items():
        t = dt * np.arange(1, cov.shape[0] + 1)
        for ax, (i, j), name in zip(axes, [(0, 0), (1, 1), (0, 1)], ["Σ_xx", "Σ_yy", "Σ_xy"]):
            ax.plot(t, cov[:, i, j], marker=".", label=label)
            ax.set_title(f"{name} (m²)")
            ax.set_xlabel("prediction time (s)")
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def plot_reliability(
    path: str | Path, levels: np.ndarray, curves: dict[str, np.ndarray], *, title: str = "Reliability diagram"
) -> Path:
    """Observed coverage against nominal level, one curve per predictor; the diagonal is calibrated.

    Parameters
    ----------
    levels : ndarray, shape (n_levels,)
    curves : dict
        Label to observed coverage (fractions), shape ``(n_levels,)``.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], color="grey", lw=1, ls=":", label="calibrated")
    for label, c in curves.items():
        ax.plot(levels, c, marker=".", label=label)
    ax.set_xlabel("nominal coverage")
    ax.set_ylabel("observed coverage")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.text(0.03, 0.93, "under-confident ↑", fontsize=7, color="grey")
    ax.text(0.6, 0.05, "over-confident ↓", fontsize=7, color="grey")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_rank_histogram(
    path: str | Path, counts: dict[str, np.ndarray], *, title: str = "Multivariate rank histogram"
) -> Path:
    """Relative frequency of the truth's multivariate rank among sample paths, one panel per predictor.

    Parameters
    ----------
    counts : dict
        Label to rank counts ``(m + 1,)``, as returned by
        :func:`toolkit.metrics.trajectory.multivariate_rank_histogram`; the
        dashed line is the flat histogram of a calibrated forecast.
    """
    plt = _plt()
    n = max(len(counts), 1)
    cols = min(n, 3)
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    for ax, (label, c) in zip(axes.flat, counts.items()):
        c = np.asarray(c, dtype=np.float64)
        freq = c / max(c.sum(), 1.0)
        ranks = np.arange(1, c.size + 1)
        ax.bar(ranks, freq, width=0.9, color="tab:blue", alpha=0.8)
        ax.axhline(1.0 / c.size, color="grey", ls="--", lw=1)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("rank of the truth", fontsize=8)
        ax.set_ylabel("frequency", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(counts):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_metric_against(
    path: str | Path,
    rows: Sequence[dict[str, Any]],
    x: str,
    metrics: Sequence[str],
    *,
    x_label: str | None = None,
    title: str = "",
    pair_suffix: str = "-mc",
) -> Path:
    """Metrics against a swept parameter, one panel per (metric, dataset), a line per predictor.

    Deterministic and MC variants of a network (``name`` and ``name-mc``)
    share a colour: solid for deterministic, dashed for MC.

    Parameters
    ----------
    rows : list of dict
        Leaderboard rows with column ``x``.
    x : str
        The swept column (e.g. ``sweep_value``).
    metrics : list of str
        Metric columns (e.g. ``["ade", "fde"]``).
    """
    plt = _plt()
    datasets = list(dict.fromkeys(str(r["dataset"]) for r in rows))
    fig, axes = plt.subplots(len(metrics), len(datasets), figsize=(3.6 * len(datasets), 2.9 * len(metrics)),
                             squeeze=False)
    predictors = list(dict.fromkeys(str(r["predictor"]) for r in rows))
    bases = list(dict.fromkeys(p[: -len(pair_suffix)] if p.endswith(pair_suffix) else p for p in predictors))
    colours = {b: f"C{i % 10}" for i, b in enumerate(bases)}
    for i, metric in enumerate(metrics):
        for j, d in enumerate(datasets):
            ax = axes[i][j]
            for p in predictors:
                pts = sorted(
                    (float(r[x]), float(r[metric]))
                    for r in rows
                    if str(r["dataset"]) == d and str(r["predictor"]) == p and _finite(r.get(metric))
                )
                if not pts:
                    continue
                base = p[: -len(pair_suffix)] if p.endswith(pair_suffix) else p
                style = "--" if p.endswith(pair_suffix) else "-"
                xs, ys = zip(*pts)
                ax.plot(xs, ys, style, marker="o", ms=3, color=colours[base], label=p)
            ax.set_title(f"{metric.upper()} — {d}", fontsize=9)
            ax.set_xlabel(x_label or x)
            ax.grid(alpha=0.3)
            if i == 0 and j == len(datasets) - 1:
                ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def _finite(v: Any) -> bool:
    try:
        return v is not None and v != "" and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False
