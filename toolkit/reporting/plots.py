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
    "ModePanel",
    "plot_mode_paths",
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


#: Colour of each predictor family (the longest matching name prefix wins: ``cnn-lstm`` before ``cnn``).
FAMILY_COLOURS = {
    "cv": "tab:brown",
    "kalman": "tab:blue",
    "gp": "tab:green",
    "social-force": "tab:pink",
    "lstm": "tab:orange",
    "cnn": "tab:red",
    "cnn-lstm": "tab:purple",
}
#: Colours of other families (plug-ins), one per first word of their names in order of appearance (then grey,
#: then hues spread evenly: never exhausted).
_SPARE_COLOURS = ("tab:cyan", "tab:olive", "#1a55a0", "#8c6d31", "#3b7d3b", "#843c39", "#7b4173")
_OTHER_COLOUR = "tab:gray"
_LINESTYLES = ("-", "--", "-.", ":", (0, (4, 1, 1, 1, 1, 1)), (0, (1, 1)), (0, (8, 2)), (0, (3, 1, 1, 1)),
               (0, (10, 2, 2, 2)))
_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "<", ">", "*")
#: Line style and marker of each known variant (the name between its family and any ``+recalibration``), the
#: same in every family: solid with circles for the plain model, dashed with squares for MC dropout, and so
#: on. Unknown variants take the first pair their family has not used yet.
VARIANT_STYLES = {
    "": (_LINESTYLES[0], _MARKERS[0]),
    "mc": (_LINESTYLES[1], _MARKERS[1]),
    "het": (_LINESTYLES[2], _MARKERS[2]),
    "het-mc": (_LINESTYLES[3], _MARKERS[3]),
    "ens": (_LINESTYLES[4], _MARKERS[4]),
    "la": (_LINESTYLES[5], _MARKERS[5]),
    "het-la": (_LINESTYLES[6], _MARKERS[6]),
}
#: Hatches of bars (:func:`plot_strata_bars`), one per line style.
_HATCHES = ("", "//", "..", "xx", "\\\\", "oo", "--", "++", "**")
#: At most this many lines in a panel carry shaded bands; above it the bands would overlap into mud.
MAX_BANDS = 4


@dataclass(frozen=True)
class PredictorStyle:
    """How one predictor is drawn: its family's colour, a line style and marker per variant, and open markers
    when recalibrated (``name+method``)."""

    colour: str
    linestyle: Any
    marker: str
    family: str
    filled: bool = True

    def line(self) -> dict[str, Any]:
        """Keyword arguments of ``Axes.plot``."""
        return {"color": self.colour, "linestyle": self.linestyle, "marker": self.marker, "ms": 4, "lw": 1.3,
                "markerfacecolor": self.colour if self.filled else "white"}

    @property
    def key(self) -> tuple[str, Any, str, bool]:
        """What must differ between two predictors of one figure."""
        return (self.colour, self.linestyle, self.marker, self.filled)

    @property
    def hatch(self) -> str:
        """A bar hatch standing for the line style (bars have no line style)."""
        return _HATCHES[_LINESTYLES.index(self.linestyle) % len(_HATCHES)]


def predictor_family(name: str) -> tuple[str, str, str]:
    """``(family, variant, recalibration)`` of a predictor name: ``"cnn-lstm-het-mc+aci"`` is
    ``("cnn-lstm", "het-mc", "aci")``; an unknown family is the name's first word (``"mine-v2"``: ``"mine"``).
    """
    base, _, recal = str(name).partition("+")
    match = max((f for f in FAMILY_COLOURS if base == f or base.startswith(f + "-")), key=len, default=None)
    if match is None:
        match = re.split(r"[-_ ]", base, maxsplit=1)[0]
    return match, base[len(match):].lstrip("-_ "), recal


def predictor_styles(names: Sequence[str]) -> dict[str, PredictorStyle]:
    """A style per predictor name, no two alike: colour by family, line style and marker by variant.

    Families (:data:`FAMILY_COLOURS`) keep their colour in every figure; the
    variants a network family registers keep their line style and marker
    (:data:`VARIANT_STYLES`: solid with circles for the plain model, dashed
    with squares for ``-mc``, ...), and a recalibrated copy (``name+method``)
    is drawn as its predictor with open markers. Other families (plug-ins)
    get spare colours, one per first word of their names. Where two names
    would still look alike (an unknown variant, two recalibrations of one
    predictor, a family with many members), the later one takes the next free
    (line style, marker) of its colour, so that no two names of one call share
    colour, line style, marker and fill. Give the same ``names`` (e.g. every
    predictor of a run) to every figure of a report to keep each predictor's
    style across its figures.
    """
    names = list(dict.fromkeys(str(n) for n in names))
    parsed = {n: predictor_family(n) for n in names}
    spare = _spare_colours()
    colours = dict(FAMILY_COLOURS)
    for family, _variant, _recal in parsed.values():
        if family not in colours:
            colours[family] = next(spare)
    pairs = list(zip(_LINESTYLES, _MARKERS))
    # a (line style, marker) per (family, variant): the known ones first, then the first pair the family has not used
    wanted: dict[tuple[str, str], tuple[Any, str]] = {}
    for family, variant, _recal in parsed.values():
        if variant in VARIANT_STYLES:
            wanted[(family, variant)] = VARIANT_STYLES[variant]
    for family, variant, _recal in parsed.values():
        if (family, variant) not in wanted:
            taken = [pair for (f, _v), pair in wanted.items() if f == family]
            wanted[(family, variant)] = next((pair for pair in pairs if pair not in taken), pairs[0])
    used: set[tuple[str, Any, str, bool]] = set()
    styles: dict[str, PredictorStyle] = {}
    for n in names:
        family, variant, recal = parsed[n]
        colour, filled = colours[family], not recal
        ls, marker = wanted[(family, variant)]
        # the wanted style first, then its line style with other markers, then any other
        candidates = sorted(((a, m) for a in _LINESTYLES for m in _MARKERS), key=lambda c: (c[0] != ls, c[1] != marker))
        free = next((c for c in candidates if (colour, *c, filled) not in used), None)
        while free is None:  # every style of this colour is taken: a new colour
            colour = next(spare)
            free = next((c for c in candidates if (colour, *c, filled) not in used), None)
        style = PredictorStyle(colour, free[0], free[1], family, filled)
        used.add(style.key)
        styles[n] = style
    return styles


def _spare_colours():
    """The spare colours, then grey, then colours of evenly spread hues: never exhausted."""
    import colorsys

    yield from _SPARE_COLOURS
    yield _OTHER_COLOUR
    k = 0
    while True:
        r, g, b = colorsys.hsv_to_rgb((0.13 + 0.618034 * k) % 1.0, 0.65, 0.6)
        yield f"#{int(255 * r):02x}{int(255 * g):02x}{int(255 * b):02x}"
        k += 1


def _styles_for(labels: Sequence[str], styles: dict[str, PredictorStyle] | None) -> dict[str, PredictorStyle]:
    """The given styles where they cover every label, else styles of ``labels``."""
    if styles is not None and all(lab in styles for lab in labels):
        return styles
    return predictor_styles(labels)


#: A panel with more lines than this is split into one panel (or row of panels) per family.
MAX_LINES = 8


def _facets(labels: Sequence[str], styles: dict[str, PredictorStyle]) -> list[tuple[str, list[str]]]:
    """The labels in one group (``""``) when few, else grouped by family in order of appearance; a family of
    more than :data:`MAX_LINES` is split into near-equal groups named ``"<family> (i/n)"``."""
    labels = list(labels)
    if len(labels) <= MAX_LINES:
        return [("", labels)]
    groups: dict[str, list[str]] = {}
    order = list(FAMILY_COLOURS)
    for lab in sorted(labels, key=lambda lab: order.index(styles[lab].family) if styles[lab].family in order
                      else len(order)):
        groups.setdefault(styles[lab].family, []).append(lab)
    if len(groups) == 1:
        groups = {"": labels}
    facets: list[tuple[str, list[str]]] = []
    for family, members in groups.items():
        parts = -(-len(members) // MAX_LINES)
        if parts == 1:
            facets.append((family, members))
            continue
        for i, chunk in enumerate(np.array_split(np.arange(len(members)), parts), start=1):
            facets.append((f"{family} ({i}/{parts})" if family else f"{i}/{parts}", [members[j] for j in chunk]))
    return facets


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
            data = _palette_png(buf.getvalue(), options.dpi) if fmt == "png" else buf.getvalue()
            written.append(atomic_write_bytes(path.with_suffix(f".{fmt}"), data))
    finally:
        _plt().close(fig)
    return written[0]


def _palette_png(data: bytes, dpi: int) -> bytes:
    """A PNG reduced to 256 colours: a third of the bytes for line art, the same look (reports embed them)."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as img:
        out = io.BytesIO()
        img.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(out, "PNG", optimize=True,
                                                                               dpi=(dpi, dpi))
    return out.getvalue()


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


def _below_title(fig: Any) -> tuple[float, float, float, float]:
    """The ``tight_layout`` rectangle that leaves room for a one-line suptitle."""
    return (0.0, 0.0, 1.0, 1.0 - 0.35 / fig.get_figheight())


def _row_legend(row: Sequence[Any]) -> None:
    """One legend beside the last panel of a row of panels, each label of the row once."""
    handles: dict[str, Any] = {}
    for ax in row:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    if handles:
        row[-1].legend(list(handles.values()), list(handles), loc="upper left", bbox_to_anchor=(1.02, 1.0),
                       borderaxespad=0.0, fontsize=7, frameon=False, handlelength=_HANDLE_LENGTH)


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
    fig.tight_layout(rect=_below_title(fig))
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


@dataclass(frozen=True)
class ModePanel:
    """One window of :func:`plot_mode_paths`: observed steps, truth, sample paths and their modes.

    Attributes
    ----------
    obs : ndarray, shape (obs_len, 2)
    truth : ndarray, shape (horizon, 2)
    samples : ndarray, shape (S, horizon, 2)
    modes : ModeAssignment
        The mode of each path (:func:`toolkit.reporting.modes.assign_modes`).
    title : str
    """

    obs: np.ndarray
    truth: np.ndarray
    samples: np.ndarray
    modes: Any
    title: str = ""


def _mode_label(modes: Any, k: int) -> str:
    weight = float(modes.weights[k]) if k < len(modes.weights) else 0.0
    if modes.rule == "component":
        return f"mode {k + 1} (component), weight {weight:.2f}"
    return f"mode {k + 1} (endpoint cluster), {100 * weight:.0f} % of paths"


def plot_mode_paths(path: str | Path, panels: Sequence[ModePanel], *, title: str = "",
                    options: FigureOptions | None = None) -> Path:
    """Sample paths coloured by mode, a panel per window, each with its modes' weights in its legend.

    Mode ``k`` is colour ``k`` of :data:`toolkit.reporting.modes.MODE_COLOURS`
    in every panel; the observed steps are grey, the truth black. The paths
    are rasterised in vector formats (a PDF of a few hundred paths stays
    small). A mixture's components of weight below 1 % that drew no path are
    left out of the legend.
    """
    from matplotlib.collections import LineCollection

    from toolkit.mixture import MODE_WEIGHT_FLOOR

    plt = _plt()
    panels = list(panels)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.6), squeeze=False, layout="constrained")
    for ax, panel in zip(axes[0], panels):
        modes = panel.modes
        labels = np.asarray(modes.labels, dtype=np.int64)
        start = np.broadcast_to(panel.obs[-1], (len(panel.samples), 1, 2))
        segments = np.concatenate([start, panel.samples], axis=1)
        colours = [modes.colour(k) for k in labels]
        ax.add_collection(LineCollection(segments, colors=colours, linewidths=0.9, alpha=0.55, rasterized=True))
        ax.scatter(panel.samples[:, -1, 0], panel.samples[:, -1, 1], c=colours, s=7, zorder=3, rasterized=True)
        shown = sorted(set(labels.tolist()) | {k for k, w in enumerate(modes.weights)
                                               if modes.rule == "component" and w >= MODE_WEIGHT_FLOOR})
        for k in shown:
            ax.plot([], [], color=modes.colour(k), lw=2, label=_mode_label(modes, k))
        ax.plot(panel.obs[:, 0], panel.obs[:, 1], "o-", color="0.45", ms=3, lw=1.4, label="observed")
        t = np.vstack([panel.obs[-1:], panel.truth])
        ax.plot(t[:, 0], t[:, 1], "o-", color="black", ms=3, lw=1.6, label="ground truth")
        ax.autoscale_view()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(panel.title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2 if len(shown) > 3 else 1, fontsize=7,
                  frameon=False)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, options)


_COV_PANELS = [((0, 0), r"$\Sigma_{xx}$"), ((1, 1), r"$\Sigma_{yy}$"), ((0, 1), r"$\Sigma_{xy}$")]


def plot_covariance_components(
    path: str | Path, curves: dict[str, np.ndarray], *, dt: float = 0.4, title: str = "",
    options: FigureOptions | None = None, styles: dict[str, PredictorStyle] | None = None,
) -> Path:
    """Sigma_xx, Sigma_yy and Sigma_xy per horizon step, one line per predictor (or window).

    Parameters
    ----------
    curves : dict
        Label to covariances per step, shape ``(horizon, 2, 2)`` (m^2).
    dt : float
        Seconds per step.
    styles : dict, optional
        Label to :class:`PredictorStyle` (default: :func:`predictor_styles` of the labels). Above
        :data:`MAX_LINES` curves, a row of panels per family.
    """
    plt = _plt()
    styles = _styles_for(list(curves), styles)
    facets = _facets(list(curves), styles)
    if len(facets) == 1:
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharex=True, squeeze=False)
    else:  # a row per family, sharing each component's axis
        fig, axes = plt.subplots(len(facets), 3, figsize=(12, 2.4 * len(facets)), sharex=True, sharey="col",
                                 squeeze=False)
    for row, (family, labels) in zip(axes, facets):
        for label in labels:
            cov = curves[label]
            t = dt * np.arange(1, cov.shape[0] + 1)
            for ax, ((i, j), _name) in zip(row, _COV_PANELS):
                ax.plot(t, cov[:, i, j], **styles[label].line(), label=label)
        for ax, (_ij, name) in zip(row, _COV_PANELS):
            ax.set_title(f"{name} — {family}" if family else name, fontsize=10)
            ax.set_ylabel(f"{name} (m$^2$)")
            ax.grid(alpha=0.3)
        row[2].axhline(0.0, color="grey", lw=0.8)
    for ax in axes[-1]:
        ax.set_xlabel("prediction time (s)")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=_below_title(fig))
    if len(facets) == 1:
        _legend_outside(fig, axes[0][0], below=True, ncol=min(4, max(1, len(curves))))
    else:
        for row in axes:
            _row_legend(row)
    return save_figure(fig, path, options)


def plot_reliability(
    path: str | Path, levels: np.ndarray, curves: dict[str, np.ndarray], *, title: str = "Reliability diagram",
    options: FigureOptions | None = None, styles: dict[str, PredictorStyle] | None = None,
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
    styles : dict, optional
        Label to :class:`PredictorStyle` (default: :func:`predictor_styles` of the labels).

    Above :data:`MAX_LINES` curves, one panel per family; a panel shades the
    miscalibration areas only when it has at most :data:`MAX_BANDS` curves.
    """
    plt = _plt()
    styles = _styles_for(list(curves), styles)
    facets = _facets(list(curves), styles)
    nominal = 100.0 * np.asarray(levels, dtype=float)
    if len(facets) == 1:
        fig, axes = plt.subplots(figsize=(6.4, 4.8), squeeze=False)
    else:
        cols = min(4, len(facets))
        rows = int(math.ceil(len(facets) / cols))
        fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.7 * rows + 0.6), sharex=True, sharey=True,
                                 squeeze=False)
    if any(len(labels) <= MAX_BANDS for _family, labels in facets):
        axes[0][0].fill_between([], [], [], color="grey", alpha=0.2, label="miscalibration area")
    for ax, (family, labels) in zip(axes.flat, facets):
        ax.plot([0, 100], [0, 100], color="black", lw=1, ls=":", label="nominal (perfect calibration)")
        bands = len(labels) <= MAX_BANDS
        for label in labels:
            observed = 100.0 * np.asarray(curves[label], dtype=float)
            style = styles[label]
            if bands:
                ax.fill_between(nominal, nominal, observed, color=style.colour, alpha=0.12, lw=0)
            ax.plot(nominal, observed, **style.line(), label=label)
        ax.set_xlim(0, 100)
        ax.set_ylim(0, 100)
        ax.set_aspect("equal")
        ax.text(3, 93, "under-confident", fontsize=7, color="grey", va="top")
        ax.text(97, 4, "over-confident", fontsize=7, color="grey", ha="right")
        ax.grid(alpha=0.3)
        if family:
            ax.set_title(family, fontsize=9)
    for ax in list(axes.flat)[len(facets):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("nominal coverage (%)")
    for ax in axes[:, 0]:
        ax.set_ylabel("observed coverage (%)")
    if len(facets) == 1:
        axes[0][0].set_title(title, fontsize=10)
        _legend_outside(fig, axes[0][0])
        return save_figure(fig, path, options)
    return _save_panels(fig, axes, title, path, options, max_columns=4)


def plot_step_curves(
    path: str | Path,
    rows: Sequence[dict[str, Any]],
    metrics: Sequence[str] = ("ade", "coverage_95"),
    *,
    title: str = "",
    options: FigureOptions | None = None,
    styles: dict[str, PredictorStyle] | None = None,
) -> Path:
    """Metrics per horizon step with their 95 % bootstrap bands, one panel per metric, a line per predictor.

    Metrics best at a target (coverage) get a nominal line. Above
    :data:`MAX_LINES` predictors, a row of panels per family (each metric
    sharing its axis down the column, each row its legend); a panel draws the
    bands only when it has at most :data:`MAX_BANDS` lines.

    Parameters
    ----------
    rows : sequence of dict
        Rows of the steps CSV of one dataset and protocol: ``predictor``,
        ``time_s``, and per metric ``<key>``, ``<key>_lo``, ``<key>_hi``.
    metrics : sequence of str
        Metric keys of the metric table that have per-step curves.
    styles : dict, optional
        Predictor to :class:`PredictorStyle` (default: :func:`predictor_styles` of the predictors).
    """
    plt = _plt()
    predictors = list(dict.fromkeys(str(r["predictor"]) for r in rows))
    styles = _styles_for(predictors, styles)
    facets = _facets(predictors, styles)
    if len(facets) == 1:
        fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 3.8), squeeze=False)
    else:
        fig, axes = plt.subplots(len(facets), len(metrics), figsize=(4.6 * len(metrics), 2.3 * len(facets)),
                                 sharex=True, sharey="col", squeeze=False)
    curves: dict[tuple[str, str], tuple[np.ndarray, ...]] = {}
    for key in metrics:
        for p in predictors:
            pts = sorted((float(r["time_s"]), float(r[key]), _float(r.get(f"{key}_lo")), _float(r.get(f"{key}_hi")))
                         for r in rows if str(r["predictor"]) == p and _finite(r.get(key)))
            if pts:
                curves[(key, p)] = tuple(np.array(v) for v in zip(*pts))
    for row, (family, members) in zip(axes, facets):
        for ax, key in zip(row, metrics):
            spec = metric_spec(key)
            drawn = [p for p in members if (key, p) in curves]
            for p in drawn:
                t, y, lo, hi = curves[(key, p)]
                ax.plot(t, y, **styles[p].line(), label=p)
                if len(drawn) <= MAX_BANDS and np.isfinite(lo).all() and np.isfinite(hi).all():
                    ax.fill_between(t, lo, hi, color=styles[p].colour, alpha=0.15, lw=0)
            if not drawn and family:
                ax.text(0.5, 0.5, f"no {spec.key} ({'deterministic' if spec.probabilistic else 'no values'})",
                        transform=ax.transAxes, ha="center", va="center", fontsize=8, color="grey")
            if spec.target is not None:
                _nominal_line(ax, spec)
            ax.set_ylabel(axis_label(spec))
            ax.set_title(f"{spec.key} — {family}" if family else spec.key, fontsize=10)
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("prediction time (s)")
    if len(facets) == 1:
        return _save_panels(fig, axes, title, path, options)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=_below_title(fig))
    for row in axes:
        _row_legend(row)
    return save_figure(fig, path, options)


#: A rank histogram shows at most this many bars (neighbouring ranks pooled).
MAX_RANK_BINS = 10


def rank_bins(counts: np.ndarray, max_bins: int = MAX_RANK_BINS) -> tuple[np.ndarray, np.ndarray]:
    """Pool the counts of ``m + 1`` ranks into at most ``max_bins`` runs of neighbouring ranks, as even as can be.

    Returns
    -------
    edges : ndarray, shape (n_bins + 1,)
        Rank boundaries: bin ``b`` holds ranks ``edges[b] + 1 .. edges[b + 1]``.
    pooled : ndarray, shape (n_bins,)
        Counts per bin.
    """
    counts = np.asarray(counts, dtype=np.float64)
    n_bins = max(1, min(int(max_bins), counts.size))
    edges = np.round(np.linspace(0, counts.size, n_bins + 1)).astype(int)
    return edges, np.add.reduceat(counts, edges[:-1]) if counts.size else counts


def plot_rank_histogram(
    path: str | Path, counts: dict[str, np.ndarray], *, title: str = "Multivariate rank histogram",
    options: FigureOptions | None = None, styles: dict[str, PredictorStyle] | None = None,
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
    styles : dict, optional
        Label to :class:`PredictorStyle`: bars take the family colour.

    Neighbouring ranks are pooled into at most :data:`MAX_RANK_BINS` bars
    (:func:`rank_bins`), each as high as its mean share per rank, so the flat
    line stays at ``1 / (m + 1)``; panels fill rows of up to 3 (up to 6 above
    9 predictors) and share their axes.
    """
    plt = _plt()
    styles = _styles_for(list(counts), styles)
    n = max(len(counts), 1)
    cols = min(n, 3 if n <= 9 else 6)
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols + 0.4, 2.0 * rows + 0.6), sharex=True, sharey=True,
                             squeeze=False)
    for ax, (label, c) in zip(axes.flat, counts.items()):
        c = np.asarray(c, dtype=np.float64)
        edges, pooled = rank_bins(c)
        widths = np.diff(edges)
        share = pooled / max(c.sum(), 1.0) / widths
        ax.bar(edges[:-1] + 0.5, share, width=widths * 0.92, align="edge", color=styles[label].colour, alpha=0.8)
        ax.axhline(1.0 / c.size, color="grey", ls="--", lw=1)
        ax.set_title(f"{label} ({int(c.sum())} windows)", fontsize=8 if cols <= 3 else 7)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(counts):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("rank of the true path", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("share per rank", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=_below_title(fig))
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
    styles: dict[str, PredictorStyle] | None = None,
) -> Path:
    """Metrics against a swept parameter, one panel per (metric, dataset), a line per predictor.

    Variants of a family share its colour (:func:`predictor_styles`): solid
    for the deterministic network, dashed for MC, and so on. The 95 %
    bootstrap interval of each point is a shaded band in panels of at most
    :data:`MAX_BANDS` lines; metrics best at a target (CS, coverage) get a
    nominal line.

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
    pair_suffix : str
        Unused (kept for callers): :func:`predictor_styles` pairs every variant with its family.
    styles : dict, optional
        Predictor to :class:`PredictorStyle` (default: :func:`predictor_styles` of the predictors).
    """
    plt = _plt()
    datasets = list(dict.fromkeys(str(r["dataset"]) for r in rows))
    fig, axes = plt.subplots(len(metrics), len(datasets), figsize=(3.8 * len(datasets), 3.0 * len(metrics)),
                             squeeze=False)
    predictors = list(dict.fromkeys(str(r["predictor"]) for r in rows))
    styles = _styles_for(predictors, styles)
    for i, metric in enumerate(metrics):
        spec = metric_spec(metric)
        for j, d in enumerate(datasets):
            ax = axes[i][j]
            lines = {}
            for p in predictors:
                pts = sorted(
                    (float(r[x]), float(r[metric]), _float(r.get(f"{metric}_lo")), _float(r.get(f"{metric}_hi")))
                    for r in rows
                    if str(r["dataset"]) == d and str(r["predictor"]) == p and _finite(r.get(metric))
                )
                if pts:
                    lines[p] = [np.array(v) for v in zip(*pts)]
            for p, (xs, ys, lo, hi) in lines.items():
                ax.plot(xs, ys, **styles[p].line(), label=p)
                if len(lines) <= MAX_BANDS and np.isfinite(lo).all() and np.isfinite(hi).all():
                    ax.fill_between(xs, lo, hi, color=styles[p].colour, alpha=0.12, lw=0)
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
    styles: dict[str, PredictorStyle] | None = None,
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
    styles : dict, optional
        Predictor to :class:`PredictorStyle`: bars take its colour and a hatch for its line style.
    """
    plt = _plt()
    by_key = {(str(r.get("stratum")), str(r["predictor"])): r for r in rows}
    shown = [s for s in strata if any(k[0] == s for k in by_key)]
    predictors = list(dict.fromkeys(str(r["predictor"]) for r in rows if str(r.get("stratum")) in shown))
    if not shown or not predictors:
        raise ConfigError(f"no rows of the strata {', '.join(strata)} to draw")
    styles = _styles_for(predictors, styles)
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
            ax.bar(pos, np.nan_to_num(vals), width=width * 0.92, color=styles[p].colour, hatch=styles[p].hatch,
                   edgecolor="white", lw=0, label=p)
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
