"""The one split builder: settings, the memo, neighbours, and one build per split in a comparison."""

from __future__ import annotations

import collections
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import toolkit.data.splits as splits_module
from toolkit.data.protocols import make_split
from toolkit.data.splits import SplitSettings, build_split, clear_split_memo
from toolkit.data.synthetic import write_synthetic_data
from toolkit.experiments.compare import CompareConfig, build_jobs, run_compare
from toolkit.experiments.dataset_choices import choice_settings, dataset_choices
from toolkit.experiments.prediction_jobs import export_config_windows
from toolkit.results.aggregate import AggregateOptions
from toolkit.runs.jobs import JobSpec, PredictionFileRef, job_key
from toolkit.runs.runner import RunOptions
from toolkit.scoring.job import job_split_settings


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory) -> Path:
    return write_synthetic_data(tmp_path_factory.mktemp("synthetic"))


@pytest.fixture()
def counted(monkeypatch) -> collections.Counter:
    """Every split built from now on (an empty memo first), by its settings."""
    clear_split_memo()
    built: collections.Counter = collections.Counter()
    inner = splits_module._make

    def counting(settings: SplitSettings):
        built[settings] += 1
        return inner(settings)

    monkeypatch.setattr(splits_module, "_make", counting)
    yield built
    clear_split_memo()


def _walkers_csv(path: Path, *, seed: int = 0, n_agents: int = 5, steps: int = 120) -> Path:
    """Walkers at 2.5 Hz crossing one plaza (so that they are each other's neighbours)."""
    rng = np.random.default_rng(seed)
    lines = ["frame,agent_id,x,y"]
    for a in range(1, n_agents + 1):
        p, v = rng.uniform(-3, 3, 2), rng.uniform(-1.0, 1.0, 2)
        for f in range(steps):
            x, y = (p + v * f * 0.4).tolist()
            lines.append(f"{f},{a},{x!r},{y!r}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(("protocol", "data"), [("within", "data_dir"), ("loo", "synthetic_dir"),
                                              ("random", "synthetic_dir")])
def test_neighbours_change_no_window(request, protocol, data):
    """With neighbours, the train, validation and test windows are those without (same order, same values)."""
    root = request.getfixturevalue(data)  # the real eth under within (synthetic scenes have no validation there)
    plain = make_split("eth", protocol, data_dir=root, seed=3)
    rich = build_split(SplitSettings("eth", protocol, seed=3, data_dir=str(root), neighbours=True))
    for part in ("train", "val", "test"):
        a, b = getattr(plain, part), getattr(rich, part)
        assert a.neighbours is None and b.neighbours is not None and len(b) > 0
        assert a.differences(replace(b, neighbours=None)) == [], part


def test_neighbours_change_no_window_of_a_dataset_of_ones_own(tmp_path):
    path = _walkers_csv(tmp_path / "plaza.csv")
    plain = make_split(str(path), "within", fps=2.5)
    rich = build_split(SplitSettings(str(path), "within", fps=2.5, neighbours=True))
    assert rich.test.neighbours is not None and rich.test.neighbours.max_neighbours > 0
    for part in ("train", "val", "test"):
        assert getattr(plain, part).differences(replace(getattr(rich, part), neighbours=None)) == [], part


def test_settings_that_give_one_split_are_equal(synthetic_dir):
    base = SplitSettings("eth", "WITHIN", data_dir=str(synthetic_dir))
    assert base == SplitSettings("eth", "within", seed=7, dt=0.4, data_dir=str(synthetic_dir / "."))
    assert hash(base) == hash(SplitSettings("eth", "within", dt=0.4, data_dir=str(synthetic_dir)))
    assert SplitSettings("eth", "random", seed=1, data_dir=str(synthetic_dir)) != \
        SplitSettings("eth", "random", seed=2, data_dir=str(synthetic_dir))
    assert base != SplitSettings("eth", "within", dt=0.8, data_dir=str(synthetic_dir))
    assert base != base.__class__("eth", "within", data_dir=str(synthetic_dir), neighbours=True)
    source = {"name": "mine", "files": ["/a.csv"], "fps": 10.0}
    assert SplitSettings("mine", source=source) == SplitSettings("mine", source=dict(reversed(source.items())))
    assert SplitSettings("mine", source=source).data_dir == ""
    assert SplitSettings("mine", source=source).source_dict() == source


def test_a_job_asks_for_the_split_its_plan_counted(synthetic_dir, tmp_path):
    """Every job's split settings are those the planning used, with neighbours (datasets of one's own too)."""
    folder = tmp_path / "plazas"
    folder.mkdir()
    for i, name in enumerate(("north", "south")):
        _walkers_csv(folder / f"{name}.csv", seed=i)
    for protocol, datasets in (("within", ["eth", "zara1", str(folder)]), ("loo", ["eth", str(folder)]),
                               ("random", ["hotel"])):
        config = CompareConfig(datasets=datasets, predictors=["cv", "kalman-cv"], protocol=protocol,
                               data_dir=str(synthetic_dir), seeds=[4], dt=0.4, fps=2.5)
        planned = {c.label: choice_settings(c, config, neighbours=True) for c in dataset_choices(config)}
        specs = build_jobs(config)
        assert {s.dataset for s in specs} == set(planned)
        for spec in specs:
            assert job_split_settings(JobSpec.from_dict(spec.to_dict())) == planned[spec.dataset], spec.dataset


def test_the_memo_builds_once_and_notices_edited_files(counted, tmp_path):
    path = _walkers_csv(tmp_path / "plaza.csv")
    settings = SplitSettings(str(path), "within", fps=2.5)
    first = build_split(settings)
    assert build_split(SplitSettings(str(path), "WITHIN", fps=2.5, seed=9)) is first
    assert sum(counted.values()) == 1
    _walkers_csv(path, seed=1, steps=100)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a new modification time, whatever the clock
    again = build_split(settings)
    assert sum(counted.values()) == 2 and len(again.test) != len(first.test)


def test_a_split_without_neighbours_comes_from_the_one_with(counted, synthetic_dir):
    rich = build_split(SplitSettings("eth", "within", data_dir=str(synthetic_dir), neighbours=True))
    plain = build_split(SplitSettings("eth", "within", data_dir=str(synthetic_dir)))
    assert sum(counted.values()) == 1
    assert plain.test.neighbours is None and rich.test.neighbours is not None
    assert plain.train.differences(make_split("eth", "within", data_dir=synthetic_dir).train) == []
    build_split(SplitSettings("zara1", "within", data_dir=str(synthetic_dir)))
    build_split(SplitSettings("zara1", "within", data_dir=str(synthetic_dir), neighbours=True))
    assert sum(counted.values()) == 3  # without first: the one with neighbours is built too


def test_the_memo_keeps_to_its_budget(counted, synthetic_dir, monkeypatch):
    monkeypatch.setattr(splits_module, "MEMO_BYTES", 1)
    first = SplitSettings("eth", "within", data_dir=str(synthetic_dir))
    build_split(first)
    build_split(first)
    build_split(SplitSettings("zara1", "within", data_dir=str(synthetic_dir)))
    build_split(first)  # forgotten to keep the budget: the newest stays alone
    assert counted[first] == 2


@pytest.mark.slow
@pytest.mark.parametrize("by", [(), ("category",)])
def test_a_comparison_builds_each_split_once(counted, synthetic_dir, tmp_path, by):
    """Planning, prediction files, the inline jobs and the strata: one build per (dataset, protocol, settings)."""
    config = CompareConfig(datasets=["eth", "zara1"], predictors=["cv"], data_dir=str(synthetic_dir), seeds=[0, 1])
    windows = tmp_path / "windows.npz"
    export_config_windows(config, windows)
    with np.load(windows) as w:
        mean = w["obs"][:, -1][:, None] + (w["obs"][:, -1] - w["obs"][:, -2])[:, None] * np.arange(1, 13)[None, :, None]
        np.savez(tmp_path / "mine.npz", window_id=w["window_id"], mean=mean, fingerprint=w["fingerprint"])
    counted.clear()
    config.predictions = {"mine": str(tmp_path / "mine.npz")}
    output = run_compare(config, out=tmp_path / "board.csv", run=RunOptions(backend="inline", progress=False),
                         aggregate=AggregateOptions(n_resamples=50, seed=0), by=by)
    assert output.summary.failed == 0 and {r["predictor"] for r in output.rows} == {"cv", "mine"}
    assert sorted(s.dataset for s in counted) == ["eth", "zara1"]
    assert set(counted.values()) == {1}, counted
    assert all(s.neighbours for s in counted)


def test_a_prediction_file_job_says_so(tmp_path):
    scored = PredictionFileRef(path=str(tmp_path / "p.npz"), sha256="ab" * 8, fingerprint="cd" * 8)
    job = JobSpec("eth", "within", "mine", prediction_file=scored)
    assert JobSpec.from_dict(job.to_dict()) == job and job.to_dict()["prediction_file"]["sha256"] == "ab" * 8
    assert job.overrides == {}
    ordinary = JobSpec("eth", "within", "cv")
    assert "prediction_file" not in ordinary.to_dict()
    assert job_key(job) != job_key(replace(job, prediction_file=replace(scored, sha256="ef" * 8)))
    assert job_key(replace(job, prediction_file=None)) == job_key(JobSpec("eth", "within", "mine"))
