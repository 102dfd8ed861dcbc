"""Figures with many predictors: a style per predictor that never repeats, facets, bands only in quiet panels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.reporting import plots
from toolkit.reporting.plots import MAX_BANDS, MAX_RANK_BINS, predictor_family, predictor_styles


def registered_names() -> list[str]:
    """The built-in predictors' names (declared by the packages; not the plug-ins other tests register)."""
    from toolkit.predictors.declared import declared_predictors

    names = list(declared_predictors())
    assert len(names) >= 30, names
    return names


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions would save, kept open for inspection."""
    figures = []

    def keep(fig, path, options=None):
        figures.append(fig)
        return Path(path)

    monkeypatch.setattr(plots, "save_figure", keep)
    yield figures
    import matplotlib.pyplot as plt

    for fig in figures:
        plt.close(fig)


def test_styles_never_repeat_among_the_registered_predictors_and_their_recalibrations() -> None:
    names = registered_names()
    names += [f"{n}+{m}" for n in names[:12] for m in ("conformal", "aci")] + ["mine", "mine-v2", "theirs+aci"]
    styles = predictor_styles(names)
    assert list(styles) == names
    keys = [s.key for s in styles.values()]
    assert len(set(keys)) == len(keys)
    assert len({s.colour for s in styles.values()}) <= 12  # colours by family, not one per name


def test_a_family_shares_one_colour_and_families_differ() -> None:
    styles = predictor_styles(registered_names())
    by_family: dict[str, set[str]] = {}
    for s in styles.values():
        by_family.setdefault(s.family, set()).add(s.colour)
    assert {"cv", "kalman", "gp", "lstm", "cnn", "cnn-lstm"} <= set(by_family)
    assert all(len(c) == 1 for c in by_family.values()), by_family
    colours = [next(iter(c)) for c in by_family.values()]
    assert len(set(colours)) == len(colours)
    assert styles["cnn-lstm-mc"].family == "cnn-lstm" and styles["cnn-mc"].family == "cnn"
    # a variant looks the same in every family: MC dropout dashed with squares
    assert styles["lstm-mc"].linestyle == styles["cnn-mc"].linestyle == "--"
    assert styles["lstm-mc"].marker == styles["cnn-lstm-mc"].marker


def test_a_recalibrated_copy_is_its_predictor_with_open_markers() -> None:
    styles = predictor_styles(["kalman-cv", "kalman-cv+conformal", "lstm-het-mc", "lstm-het-mc+aci"])
    for base in ("kalman-cv", "lstm-het-mc"):
        plain = styles[base]
        recal = next(s for n, s in styles.items() if n.startswith(base + "+"))
        assert (recal.colour, recal.linestyle, recal.marker) == (plain.colour, plain.linestyle, plain.marker)
        assert plain.filled and not recal.filled
    assert predictor_family("cnn-lstm-het-mc+aci") == ("cnn-lstm", "het-mc", "aci")


def step_rows(predictors: list[str]) -> list[dict]:
    rows = []
    for k, p in enumerate(predictors):
        for h in range(1, 13):
            ade = 0.1 * h + 0.01 * k
            cov = None if p in ("cv", "lstm", "cnn") else 95.0 - h
            rows.append({"predictor": p, "time_s": 0.4 * h, "ade": ade, "ade_lo": ade - 0.05, "ade_hi": ade + 0.05,
                         "coverage_95": cov, "coverage_95_lo": None if cov is None else cov - 2,
                         "coverage_95_hi": None if cov is None else cov + 2})
    return rows


def bands_and_lines(ax) -> tuple[int, int]:
    from matplotlib.collections import PolyCollection

    bands = sum(isinstance(c, PolyCollection) and c.get_label() != "miscalibration area" for c in ax.collections)
    lines = sum(1 for line in ax.get_lines() if not str(line.get_label()).startswith(("nominal", "_")))
    return bands, lines


@pytest.mark.slow
def test_crowded_step_curves_are_faceted_by_family_and_drop_their_bands(tmp_path: Path, drawn) -> None:
    predictors = registered_names()
    plots.plot_step_curves(tmp_path / "steps.png", step_rows(predictors), ["ade", "coverage_95"])
    (fig,) = drawn
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) >= 2 * 6  # a row per family
    seen = set()
    for ax in axes:
        bands, lines = bands_and_lines(ax)
        assert lines <= plots.MAX_LINES
        assert bands == (lines if lines <= MAX_BANDS else 0), (ax.get_title(), bands, lines)
        seen |= {line.get_label() for line in ax.get_lines()}
        colours = {line.get_color() for line in ax.get_lines() if not line.get_label().startswith("nominal")}
        assert len(colours) <= 1  # one family per panel
    assert set(predictors) <= seen


def test_few_step_curves_keep_one_panel_per_metric_with_bands(tmp_path: Path, drawn) -> None:
    plots.plot_step_curves(tmp_path / "steps.png", step_rows(["cv", "kalman-cv", "gp-time"]), ["ade"])
    (fig,) = drawn
    (ax,) = fig.axes
    assert bands_and_lines(ax) == (3, 3)


@pytest.mark.slow
def test_crowded_reliability_diagrams_shade_no_area_and_keep_every_curve(tmp_path: Path, drawn) -> None:
    names = [n for n in registered_names() if n not in ("cv", "cv-avoid", "lstm", "cnn", "cnn-lstm", "social-force")]
    levels = np.linspace(0.05, 0.95, 19)
    curves = {n: np.clip(levels + 0.01 * k - 0.1, 0, 1) for k, n in enumerate(names)}
    plots.plot_reliability(tmp_path / "rel.png", levels, curves)
    (fig,) = drawn
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) > 1
    drawn_curves = set()
    for ax in axes:
        bands, lines = bands_and_lines(ax)
        assert bands in (0, lines) and (lines <= MAX_BANDS or bands == 0), (ax.get_title(), bands, lines)
        drawn_curves |= {line.get_label() for line in ax.get_lines()}
    assert set(names) <= drawn_curves


@pytest.mark.slow
def test_rank_histograms_pool_ranks_into_few_bars_on_a_shared_grid(tmp_path: Path, drawn) -> None:
    rng = np.random.default_rng(0)
    counts = {n: rng.integers(0, 30, size=21) for n in registered_names()[:18]}
    plots.plot_rank_histogram(tmp_path / "ranks.png", counts)
    (fig,) = drawn
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 18
    assert len({round(ax.get_position().x0, 3) for ax in axes}) == 6  # six columns, not three
    for ax in axes:
        bars = ax.patches
        assert 1 <= len(bars) <= MAX_RANK_BINS
        # each bar is its ranks' mean share: the shares times the ranks pooled sum to one
        total = sum(b.get_height() * round(b.get_width() / 0.92) for b in bars)
        assert total == pytest.approx(1.0)
    edges, pooled = plots.rank_bins(np.arange(21))
    assert edges[0] == 0 and edges[-1] == 21 and pooled.sum() == np.arange(21).sum() and len(pooled) == 10


def test_bars_per_stratum_never_share_a_colour_and_hatch(tmp_path: Path, drawn) -> None:
    names = registered_names()
    rows = [{"predictor": p, "stratum": s, "n_windows": 10, "ade": 0.5 + 0.01 * k}
            for k, p in enumerate(names) for s in ("static", "linear")]
    plots.plot_strata_bars(tmp_path / "strata.png", rows, ["static", "linear"], ["ade"])
    (fig,) = drawn
    from matplotlib.container import BarContainer

    looks = {c.get_label(): (tuple(c.patches[0].get_facecolor()), c.patches[0].get_hatch())
             for c in fig.axes[0].containers if isinstance(c, BarContainer)}
    assert len(looks) == len(names) and len(set(looks.values())) == len(names)
