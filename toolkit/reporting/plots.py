"""Figures (matplotlib, headless): windows, covariances, reliability diagrams, per-step curves, sweeps.

Every function takes plain arrays or leaderboard rows and writes one figure
atomically, in each format of its :class:`FigureOptions` (by default a
200 dpi PNG and a PDF next to it); nothing here trains or evaluates. Titles
name the dataset and protocol, every axis carries its unit, and legends sit
outside the axes so that they never hide data.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit._io import atomic_write_bytes
from toolkit.choices import FIGURE_FORMATS
from toolkit.errors import ConfigError, did_you_mean
from toolkit.gaussian import symmetrise
from toolkit.metrics.table import metric_spec

__all__ = [
    "FigureOptions",
    "FIGURE_FORMATS",
    "plot_window",
    "plot_covariance_components",
    "plot_reliability",
    "plot_step_curves",
    "plot_rank_histogram",
    "plot_metric_against",
    "plot_strata_bars",
    "plot_rolling_coverage",
    "save_figure",
    "axis_label",
]


#: Long enough for a dashed line to look dashed in a legend.
_HANDLE_LENGTH = 4.0


@dataclass(frozen=True)
class FigureOptions:
    """How figures are written.

    Parameters
    ----------
    formats : sequence of str
        Formats among :data:`FIGURE_FORMATS`; each figure is written once per
        format, with that suffix. The first is the one returned (and the one
        reports embed, so keep a raster format first for them).
    dpi : int
        Resolution of raster formats.
    """

    formats: tuple[str, ...] = ("png", "pdf")
    dpi: int = 200

    def __post_init__(self) -> None:
        formats = tuple(dict.fromkeys(f.strip().lower().lstrip(".") for f in self.formats if f.strip()))
        if not formats:
            raise ConfigError("--figure-format needs at least one format")
        for f in formats:
            if f not in FIGURE_FORMATS:
                raise ConfigError(f"unknown --figure-format {f!r}{did_you_mean(f, FIGURE_FORMATS)}; "
                                  f"known: {', '.join(FIGURE_FORMATS)}")
        if not 50 <= self.dpi <= 1200:
            raise ConfigError(f"--dpi must be between 50 and 1200, got {self.dpi}")
        object.__setattr__(self, "formats", formats)

    @classmethod
    def parse(cls, text: str, dpi: int = 200) -> FigureOptions:
        """From a comma-separated option such as ``"png,pdf"``."""
        return cls(tuple(text.split(",")), dpi)


def axis_label(spec: Any) -> str:
    """A metric's axis label with subscripts as mathtext: ``"CS$_x$ (%)"``, ``"ADE (m)"``."""
    return re.sub(r"_([A-Za-z0-9]+)", r"$_{\1}$", spec.label)


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, options: FigureOptions | None = None) -> Path:
    """Write a figure in every format of ``options`` atomically, close it, and return the first file.

    Parameters
    ----------
    path : str or Path
        Its suffix is replaced by each format's.
    """
    options = options or FigureOptions()
    path = Path(path)
    written = []
    try:
        for fmt in options.formats:
            buf = io.BytesIO()
            fig.savefig(buf, format=fmt, dpi=options.dpi, bbox_inches="tight",
                        metadata={"Software": None} if fmt == "png" else None)
            written.append(atomic_write_bytes(path.with_suffix(f".{fmt}"), buf.getvalue()))
    finally:
        _plt().close(fig)
    return written[0]


def _legend_outside(fig: Any, ax: Any, *, below: bool = False, ncol: int = 1) -> None:
    """A legend beside (or below) the axes, with handles long enough to show dashes."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    if below:
        fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=ncol, fontsize=8,
                   frameon=False, handlelength=_HANDLE_LENGTH)
    else:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8,
                  frameon=False, handlelength=_HANDLE_LENGTH)


def _nominal_line(ax: Any, spec: Any, number_format: str = "g") -> None:
    """The dotted line at the nominal value of a metric best at a target (e.g. coverage), labelled."""
    ax.axhline(spec.target, color="black", ls=":", lw=1, label=f"nominal {spec.target:{number_format}} {spec.unit}")


def _save_panels(fig: Any, axes: np.ndarray, title: str, path: str | Path, options: FigureOptions | None,
                 max_columns: int = 5) -> Path:
    """Title a grid of panels, put one legend below them (each label once, first panel first) and save it.

    ``axes`` is the ``(rows, columns)`` array of ``plt.subplots(..., squeeze=False)``.
    """
    handles: dict[str, Any] = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=min(max_columns, len(handles)), fontsize=8, frameon=False, handlelength=_HANDLE_LENGTH)
    return save_figure(fig, path, options)


def _ellipse_xy(mean: np.ndarray, cov: np.ndarray, n_sigma: float = 2.0, n_points: int = 64) -> np.ndarray:
    """Points of the ``n_sigma`` ellipse of ``N(mean, cov)``, shape ``(n_points, 2)``."""
    vals, vecs = np.linalg.eigh(symmetrise(cov))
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
    options: FigureOptions | None = None,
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
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    if samples is not None:
        for k, s in enumerate(samples[:max_samples]):
            path_xy = np.vstack([obs[-1:], s])
            ax.plot(path_xy[:, 0], path_xy[:, 1], color="tab:orange", alpha=0.25, lw=0.8,
                    label="sample paths" if k == 0 else None)
    if cov is not None:
        for h in range(len(mean)):
            e = _ellipse_xy(mean[h], cov[h])
            ax.plot(e[:, 0], e[:, 1], color="tab:red", alpha=0.5, lw=0.8,
                    label=r"$2\sigma$ region per step" if h == 0 else None)
    ax.plot(obs[:, 0], obs[:, 1], "o-", color="tab:blue", ms=3, label="observed")
    t = np.vstack([obs[-1:], truth])
    ax.plot(t[:, 0], t[:, 1], "o-", color="tab:green", ms=3, label="ground truth")
    m = np.vstack([obs[-1:], mean])
    ax.plot(m[:, 0], m[:, 1], "s--", color="black", ms=3, label="mean forecast")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    _legend_outside(fig, ax)
    return save_figure(fig, path, options)


_COV_PANELS = [((0, 0), r"$\Sigma_{xx}$"), ((1, 1), r"$\Sigma_{yy}$"), ((0, 1), r"$\Sigma_{xy}$")]


def plot_covariance_components(
    path: str | Path, curves: dict[str, np.ndarray], *, dt: float = 0.4, title: str = "",
    options: FigureOptions | None = None,
) -> Path:
    """Sigma_xx, Sigma_yy and Sigma_xy per horizon step, one line per predictor (or window).

    Parameters
    ----------
    curves : dict
        Label to covariances per step, shape ``(horizon, 2, 2)`` (m^2).
    dt : float
        Seconds per step.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharex=True)
    for k, (label, cov) in enumerate(curves.items()):
        t = dt * np.arange(1, cov.shape[0] + 1)
        for ax, ((i, j), _name) in zip(axes, _COV_PANELS):
            ax.plot(t, cov[:, i, j], marker=".", color=f"C{k % 10}", label=label)
    for ax, (_ij, name) in zip(axes, _COV_PANELS):
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("prediction time (s)")
        ax.set_ylabel(f"{name} (m$^2$)")
        ax.grid(alpha=0.3)
    axes[2].axhline(0.0, color="grey", lw=0.8)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    _legend_outside(fig, axes[0], below=True, ncol=min(4, max(1, len(curves))))
    return save_figure(fig, path, options)


def plot_reliability(
    path: str | Path, levels: np.ndarray, curves: dict[str, np.ndarray], *, title: str = "Reliability diagram",
    options: FigureOptions | None = None,
) -> Path:
    """Observed against nominal coverage, one curve per predictor, its miscalibration area shaded.

    The diagonal is perfect calibration; above it a forecaster is
    under-confident (its regions are too wide), below it over-confident.

    Parameters
    ----------
    levels : ndarray, shape (n_levels,)
        Nominal levels (fractions).
    curves : dict
        Label to observed coverage (fractions), shape ``(n_levels,)``.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    nominal = 100.0 * np.asarray(levels, dtype=float)
    ax.plot([0, 100], [0, 100], color="black", lw=1, ls=":", label="nominal (perfect calibration)")
    for k, (label, c) in enumerate(curves.items()):
        observed = 100.0 * np.asarray(c, dtype=float)
        colour = f"C{k % 10}"
        ax.fill_between(nominal, nominal, observed, color=colour, alpha=0.12, lw=0)
        ax.plot(nominal, observed, marker=".", color=colour, label=label)
    ax.fill_between([], [], [], color="grey", alpha=0.2, label="miscalibration area")
    ax.set_xlabel("nominal coverage (%)")
    ax.set_ylabel("observed coverage (%)")
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 100)
    ax.set_aspect("equal")
    ax.text(3, 93, "under-confident", fontsize=8, color="grey", va="top")
    ax.text(97, 4, "over-confident", fontsize=8, color="grey", ha="right")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    _legend_outside(fig, ax)
    return save_figure(fig, path, options)


def plot_step_curves(
    path: str | Path,
    rows: Sequence[dict[str, Any]],
    metrics: Sequence[str] = ("ade", "coverage_95"),
    *,
    title: str = "",
    options: FigureOptions | None = None,
) -> Path:
    """Metrics per horizon step with their 95 % bootstrap bands, one panel per metric, a line per predictor.

    Metrics best at a target (coverage) get a nominal line.

    Parameters
    ----------
    rows : sequence of dict
        Rows of the steps CSV of one dataset and protocol: ``predictor``,
        ``time_s``, and per metric ``<key>``, ``<key>_lo``, ``<key>_hi``.
    metrics : sequence of str
        Metric keys of the metric table that have per-step curves.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 3.8), squeeze=False)
    predictors = list(dict.fromkeys(str(r["predictor"]) for r in rows))
    for ax, key in zip(axes[0], metrics):
        spec = metric_spec(key)
        for k, p in enumerate(predictors):
            pts = sorted((float(r["time_s"]), float(r[key]), _float(r.get(f"{key}_lo")), _float(r.get(f"{key}_hi")))
                         for r in rows if str(r["predictor"]) == p and _finite(r.get(key)))
            if not pts:
                continue
            t, y, lo, hi = (np.array(v) for v in zip(*pts))
            colour = f"C{k % 10}"
            ax.plot(t, y, marker=".", color=colour, label=p)
            if np.isfinite(lo).all() and np.isfinite(hi).all():
                ax.fill_between(t, lo, hi, color=colour, alpha=0.15, lw=0)
        if spec.target is not None:
            _nominal_line(ax, spec)
        ax.set_xlabel("prediction time (s)")
        ax.set_ylabel(axis_label(spec))
        ax.set_title(spec.key, fontsize=10)
        ax.grid(alpha=0.3)
    return _save_panels(fig, axes, title, path, options)


def plot_rank_histogram(
    path: str | Path, counts: dict[str, np.ndarray], *, title: str = "Multivariate rank histogram",
    options: FigureOptions | None = None,
) -> Path:
    """Relative frequency of the truth's multivariate rank among sample paths, one panel per predictor.

    Flat (the dashed line) for a calibrated forecaster; U-shaped when the
    truth falls outside the sample paths too often (under-dispersed, too
    narrow), humped when it sits in their middle too often (over-dispersed).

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
        ax.set_title(f"{label} ({int(c.sum())} windows)", fontsize=9)
        ax.set_xlabel("rank of the true path", fontsize=8)
        ax.set_ylabel("frequency", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(counts):]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, options)


def plot_metric_against(
    path: str | Path,
    rows: Sequence[dict[str, Any]],
    x: str,
    metrics: Sequence[str],
    *,
    x_label: str | None = None,
    title: str = "",
    pair_suffix: str = "-mc",
    options: FigureOptions | None = None,
) -> Path:
    """Metrics against a swept parameter, one panel per (metric, dataset), a line per predictor.

    Deterministic and MC variants of a network (``name`` and ``name-mc``)
    share a colour: solid for deterministic, dashed for MC. The 95 %
    bootstrap interval of each point is a shaded band; metrics best at a
    target (CS, coverage) get a nominal line.

    Parameters
    ----------
    rows : list of dict
        Leaderboard rows with column ``x`` (and ``<metric>_lo``, ``<metric>_hi`` where known).
    x : str
        The swept column (e.g. ``sweep_value``).
    metrics : list of str
        Metric keys (e.g. ``["ade", "fde"]``).
    x_label : str, optional
        The swept parameter with its unit.
    """
    plt = _plt()
    datasets = list(dict.fromkeys(str(r["dataset"]) for r in rows))
    fig, axes = plt.subplots(len(metrics), len(datasets), figsize=(3.8 * len(datasets), 3.0 * len(metrics)),
                             squeeze=False)
    predictors = list(dict.fromkeys(str(r["predictor"]) for r in rows))
    bases = list(dict.fromkeys(p[: -len(pair_suffix)] if p.endswith(pair_suffix) else p for p in predictors))
    colours = {b: f"C{i % 10}" for i, b in enumerate(bases)}
    for i, metric in enumerate(metrics):
        spec = metric_spec(metric)
        for j, d in enumerate(datasets):
            ax = axes[i][j]
            for p in predictors:
                pts = sorted(
                    (float(r[x]), float(r[metric]), _float(r.get(f"{metric}_lo")), _float(r.get(f"{metric}_hi")))
                    for r in rows
                    if str(r["dataset"]) == d and str(r["predictor"]) == p and _finite(r.get(metric))
                )
                if not pts:
                    continue
                base = p[: -len(pair_suffix)] if p.endswith(pair_suffix) else p
                style = "--" if p.endswith(pair_suffix) else "-"
                xs, ys, lo, hi = (np.array(v) for v in zip(*pts))
                ax.plot(xs, ys, style, marker="o", ms=3, color=colours[base], label=p)
                if np.isfinite(lo).all() and np.isfinite(hi).all():
                    ax.fill_between(xs, lo, hi, color=colours[base], alpha=0.12, lw=0)
            if spec.target is not None:
                _nominal_line(ax, spec, ".4g")
            ax.set_title(f"{metric} — {d}", fontsize=9)
            ax.set_xlabel(x_label or x)
            ax.set_ylabel(axis_label(spec))
            ax.grid(alpha=0.3)
    return _save_panels(fig, axes, title, path, options, max_columns=4)


def plot_strata_bars(
    path: str | Path,
    rows: Sequence[dict[str, Any]],
    strata: Sequence[str],
    metrics: Sequence[str] = ("ade", "coverage_95"),
    *,
    separate_after: int | None = None,
    title: str = "",
    options: FigureOptions | None = None,
) -> Path:
    """Metrics per stratum of the test windows, grouped bars (one per predictor) with bootstrap whiskers.

    One panel per metric; metrics best at a target (coverage) get a nominal
    line. Each stratum's label gives its number of test windows.

    Parameters
    ----------
    rows : sequence of dict
        Leaderboard rows of one dataset and protocol: ``predictor``,
        ``stratum``, ``n_windows``, and per metric ``<key>``, ``<key>_lo``,
        ``<key>_hi``. Predictors without a value of a metric (e.g. the
        coverage of a deterministic one) have no bar in its panel.
    strata : sequence of str
        The strata shown, in order; those without rows are left out.
    separate_after : int, optional
        Draw a thin vertical line after this many strata (e.g. between a
        partition and overlapping sub-types).
    """
    plt = _plt()
    by_key = {(str(r.get("stratum")), str(r["predictor"])): r for r in rows}
    shown = [s for s in strata if any(k[0] == s for k in by_key)]
    predictors = list(dict.fromkeys(str(r["predictor"]) for r in rows if str(r.get("stratum")) in shown))
    if not shown or not predictors:
        raise ConfigError(f"no rows of the strata {', '.join(strata)} to draw")
    counts = {}
    for s in shown:
        n = next((by_key[(s, p)].get("n_windows") for p in predictors if (s, p) in by_key), None)
        counts[s] = "" if not _finite(n) else f"\nn = {int(float(n))}"
    width = 0.8 / len(predictors)
    panel = max(4.5, 2.0 + 0.25 * len(shown) * len(predictors))  # inches per panel: room for every bar
    fig, axes = plt.subplots(1, len(metrics), figsize=(panel * len(metrics), 4.2), squeeze=False)
    x = np.arange(len(shown), dtype=np.float64)
    for ax, key in zip(axes[0], metrics):
        spec = metric_spec(key)
        for k, p in enumerate(predictors):
            vals, lo, hi = [], [], []
            for s in shown:
                r = by_key.get((s, p), {})
                vals.append(_float(r.get(key)))
                lo.append(_float(r.get(f"{key}_lo")))
                hi.append(_float(r.get(f"{key}_hi")))
            vals, lo, hi = np.array(vals), np.array(lo), np.array(hi)
            if not np.isfinite(vals).any():
                continue
            pos = x - 0.4 + width * (k + 0.5)
            ax.bar(pos, np.nan_to_num(vals), width=width * 0.92, color=f"C{k % 10}", label=p)
            whisk = np.isfinite(vals) & np.isfinite(lo) & np.isfinite(hi)
            if whisk.any():
                err = np.vstack([np.clip(vals - lo, 0, None), np.clip(hi - vals, 0, None)])[:, whisk]
                ax.errorbar(pos[whisk], vals[whisk], yerr=err, fmt="none", ecolor="black", elinewidth=0.8,
                            capsize=2)
        if spec.target is not None:
            _nominal_line(ax, spec)
        if separate_after is not None and 0 < separate_after < len(shown):
            ax.axvline(separate_after - 0.5, color="grey", lw=0.8)
        ax.set_xticks(x)
        ax.set_xticklabels([s.replace(":", ":\n") + counts[s] for s in shown], fontsize=7, rotation=0)
        ax.set_ylabel(axis_label(spec))
        ax.set_title(spec.key, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    return _save_panels(fig, axes, title, path, options)


def plot_rolling_coverage(
    path: str | Path,
    curves: dict[str, Any],
    *,
    metric: str = "coverage_95",
    title: str = "",
    options: FigureOptions | None = None,
) -> Path:
    """A metric over runs of consecutive test windows in time order, one panel per predictor, side by side.

    The panels share their y axis, so that a predictor and its recalibrated
    copies compare at a glance; each gets the nominal line, thin vertical
    lines where the stream moves on to another source file, and its lowest
    and highest value in its title.

    Parameters
    ----------
    curves : dict
        Label to a :class:`toolkit.results.shift.RollingCurve` (``end``,
        ``values``, ``file_starts``, ``size``), in panel order.
    metric : str
        The metric key of the values (its label, unit and nominal value).
    """
    if not curves:
        raise ConfigError("no rolling curves to draw")
    plt = _plt()
    spec = metric_spec(metric)
    fig, axes = plt.subplots(1, len(curves), figsize=(4.0 * len(curves), 3.6), squeeze=False, sharey=True)
    for k, (ax, (label, curve)) in enumerate(zip(axes[0], curves.items())):
        end, values = np.asarray(curve.end), np.asarray(curve.values, dtype=np.float64)
        ax.plot(end, values, color=f"C{k % 10}", lw=1.2, marker="o" if len(end) == 1 else None)
        for i, start in enumerate(np.asarray(curve.file_starts)):
            ax.axvline(start, color="grey", lw=0.7, ls="--", label="next source file" if i == 0 else None)
        if spec.target is not None:
            _nominal_line(ax, spec)
        ax.set_title(f"{label}\nmin {spec.fmt.format(values.min())} {spec.unit}, "
                     f"max {spec.fmt.format(values.max())} {spec.unit}", fontsize=9)
        ax.set_xlabel(f"test window in time order (the last of each run of {curve.size})", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(axis_label(spec))
    return _save_panels(fig, axes, title, path, options)


def _float(v: Any) -> float:
    return float(v) if _finite(v) else float("nan")


def _finite(v: Any) -> bool:
    try:
        return v is not None and v != "" and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False
