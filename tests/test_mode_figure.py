"""The figure of sample paths coloured by mode: which mode each path gets, and where the figure appears."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.forecast import Forecast
from toolkit.mixture import GaussianMixture
from toolkit.reporting.modes import MAX_MODES, MODE_COLOURS, assign_modes
from toolkit.windows import Windows

HORIZON = 12


def _windows(n: int) -> Windows:
    obs = np.cumsum(np.full((n, 8, 2), 0.4), axis=1)
    future = obs[:, -1:] + np.cumsum(np.full((n, HORIZON, 2), 0.4), axis=1)
    return Windows(obs=obs, future=future, agent=np.array([f"a:{i}" for i in range(n)]),
                   start_frame=np.zeros(n), source=np.array(["s"] * n))


def _far_mixture(n: int, k: int) -> GaussianMixture:
    """``k`` components per window whose paths end 100 m apart (component j heads for angle j 2 pi / k)."""
    steps = np.arange(1, HORIZON + 1) / HORIZON
    angle = 2 * np.pi * np.arange(k) / k
    ends = 100.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)  # (k, 2)
    means = np.broadcast_to(steps[None, None, :, None] * ends[None, :, None, :], (n, k, HORIZON, 2))
    covs = np.broadcast_to(0.04 * np.eye(2), (n, k, HORIZON, 2, 2))
    weights = np.tile(np.linspace(1.0, 2.0, k) / np.linspace(1.0, 2.0, k).sum(), (n, 1))
    return GaussianMixture(means.copy(), covs.copy(), weights)


def test_showcase_paths_of_a_mixture_take_the_colour_of_the_component_they_were_drawn_from() -> None:
    from toolkit.scoring.job import SHOWCASE_SAMPLES, showcase_arrays

    n, k = 12, 4
    mixture = _far_mixture(n, k)
    forecast = Forecast.from_mixture(mixture, 50, seed=3)
    kept = showcase_arrays(forecast, _windows(n))
    samples, components, weights = kept["p_samples"], kept["p_component"], kept["p_weights"]
    assert samples.shape[:2] == components.shape == (len(kept["p_index"]), SHOWCASE_SAMPLES)
    np.testing.assert_allclose(weights, mixture.weights[kept["p_index"]])
    for i in range(len(samples)):
        # the component a path was drawn from is the one whose mean path it follows (they lie 70 m apart)
        nearest = np.linalg.norm(samples[i][:, None] - mixture.means[0][None], axis=-1).mean(axis=2).argmin(axis=1)
        np.testing.assert_array_equal(components[i], nearest)
        modes = assign_modes(samples[i], components[i], weights[i])
        assert modes.rule == "component"
        np.testing.assert_array_equal(modes.labels, nearest)
        assert [modes.colour(j) for j in modes.labels] == [MODE_COLOURS[j] for j in nearest]
        np.testing.assert_allclose(modes.weights, mixture.weights[0])
    assert len(np.unique(components)) == k  # every component drew paths


def test_drawing_with_components_draws_the_same_paths() -> None:
    mixture = _far_mixture(3, 3)
    paths, picks = mixture.sample(20, seed=5, components=True)
    np.testing.assert_array_equal(paths, mixture.sample(20, seed=5))
    assert picks.shape == (3, 20) and picks.min() >= 0 and picks.max() < 3


def _fork(n_paths: int, seed: int, spread: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Paths that turn left or right (1 m/step ahead, 0.5 m/step sideways after the 4th step), and their branch."""
    rng = np.random.default_rng(seed)
    branch = rng.integers(0, 2, n_paths)
    t = np.arange(1, HORIZON + 1)
    side = np.where(branch[:, None] == 1, 1.0, -1.0) * 0.5 * np.clip(t - 4, 0, None)[None]
    paths = np.stack([np.broadcast_to(t, side.shape), side], axis=-1)
    return paths + spread * rng.standard_normal(paths.shape).cumsum(axis=1), branch


def test_samples_on_a_two_way_fork_get_two_modes_one_per_branch() -> None:
    paths, branch = _fork(30, seed=0)
    modes = assign_modes(paths)
    assert modes.rule == "endpoints" and modes.n_modes == 2
    # one mode per branch (the larger branch is mode 0)
    assert len({(int(b), int(m)) for b, m in zip(branch, modes.labels)}) == 2
    np.testing.assert_allclose(modes.weights, np.bincount(modes.labels) / 30)
    assert modes.weights[0] >= modes.weights[1]
    np.testing.assert_array_equal(assign_modes(paths).labels, modes.labels)  # deterministic


def test_a_gaussian_cloud_of_samples_is_one_mode() -> None:
    rng = np.random.default_rng(1)
    paths = np.cumsum(rng.normal([1.0, 0.0], [0.3, 0.1], size=(30, HORIZON, 2)), axis=1)
    assert assign_modes(paths).n_modes == 1


def test_a_mixture_of_more_components_than_colours_is_coloured_by_endpoint_clusters() -> None:
    k = MAX_MODES + 2
    mixture = _far_mixture(1, k)
    paths, picks = mixture.sample(30, seed=0, components=True)
    modes = assign_modes(paths[0], picks[0], mixture.weights[0])
    assert modes.rule == "endpoints"
    assert modes.labels.max() < len(MODE_COLOURS)


@pytest.fixture(scope="module")
def multimodal_run(tmp_path_factory, data_dir: Path) -> Path:
    """A quick run on zara1: the constant-velocity sampler (samples), an MDN (a mixture), a Kalman filter."""
    from toolkit.experiments.compare import CompareConfig, run_compare
    from toolkit.results.aggregate import AggregateOptions
    from toolkit.runs.runner import RunOptions

    out = tmp_path_factory.mktemp("modes_run") / "leaderboard.csv"
    config = CompareConfig(datasets=["zara1"], predictors=["cv-sampler", "lstm-mdn", "kalman-cv"],
                           protocol="within", data_dir=data_dir, quick=True, overrides={"epochs": 1})
    run_compare(config, out=out, run=RunOptions(backend="inline", progress=False),
                aggregate=AggregateOptions(n_resamples=0))
    return out


@pytest.mark.slow
def test_the_report_shows_sample_paths_by_mode_for_sample_and_mixture_forecasts_only(
        tmp_path: Path, multimodal_run: Path) -> None:
    from toolkit.errors import ConfigError
    from toolkit.reporting.figures import draw_figures, load_run
    from toolkit.reporting.plots import FigureOptions
    from toolkit.reporting.report import figure_context, leaderboard_figures

    options = FigureOptions(("png",), 80)
    # the report's window section, as write_leaderboard_report embeds it (its other sections left out for time)
    sections = figure_context(leaderboard_figures(load_run(multimodal_run), tmp_path / "report.figures", options,
                                                  kinds=("windows",)))
    (windows,) = sections
    alts = [f["alt"] for f in windows["figures"]]
    assert [a for a in alts if "by mode" in a] == ["sample paths by mode of cv-sampler, zara1",
                                                   "sample paths by mode of lstm-mdn, zara1"]
    assert "sample window of kalman-cv, zara1" in alts  # a Gaussian forecast: its window, no mode figure
    captions = {f["alt"]: f["caption"] for f in windows["figures"]}
    assert "the component it was drawn from" in captions["sample paths by mode of lstm-mdn, zara1"]
    assert "endpoints by seeded k-means" in captions["sample paths by mode of cv-sampler, zara1"]
    assert all(f["data_uri"].startswith("data:image/png;base64,") for f in windows["figures"])
    # plot --kind modes: a figure per sample or mixture predictor, none (and no error) for the Gaussian one
    drawn = draw_figures(multimodal_run, "modes", tmp_path / "plot", window="wrong", options=options)
    assert sorted(p.name for p in drawn) == ["modes_zara1_cv-sampler_wrong.png", "modes_zara1_lstm-mdn_wrong.png"]
    assert draw_figures(multimodal_run, "modes", tmp_path / "plot", predictors=["kalman-cv"], require=False,
                        options=options) == []
    with pytest.raises(ConfigError, match="no sample or mixture forecasts"):
        draw_figures(multimodal_run, "modes", tmp_path / "plot", predictors=["kalman-cv"], options=options)
