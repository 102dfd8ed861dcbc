"""Datasets from files, folders, dataset cards, Python registration and entry points; their splits."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import numpy as np
import pytest

from toolkit.data import datasets as datasets_module
from toolkit.data.datasets import (
    DATASET_ENTRY_POINT_GROUP,
    Dataset,
    open_dataset,
    register_dataset,
    registered_datasets,
    unregister_dataset,
)
from toolkit.data.protocols import Split, loo_folds, make_split
from toolkit.errors import ConfigError, DataError, RegistryError


def _walk_csv(path, *, seed: int, n_agents: int = 6, seconds: float = 120.0, rate: float = 10.0,
              header: str = "frame,agent_id,x,y", factor: float = 1.0):
    """Constant-velocity walkers at ``rate`` Hz, each present throughout; positions times ``factor``."""
    rng = np.random.default_rng(seed)
    lines = [header]
    for a in range(1, n_agents + 1):
        p, v = rng.uniform(-5, 5, 2), rng.uniform(-1.5, 1.5, 2)
        for f in range(int(seconds * rate)):
            x, y = ((p + v * f / rate) * factor).tolist()
            lines.append(f"{f},{a},{x!r},{y!r}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _windows_equal(a, b) -> bool:
    return (len(a) == len(b) and np.array_equal(a.obs, b.obs) and np.array_equal(a.future, b.future)
            and np.array_equal(a.agent, b.agent) and np.array_equal(a.start_frame, b.start_frame))


def _frames_by_file(w, seq_len: int, step: float) -> dict[str, set[float]]:
    out: dict[str, set[float]] = {}
    for src, start in zip(w.source, w.start_frame):
        out.setdefault(str(src), set()).update(start + step * k for k in range(seq_len))
    return out


# ----------------------------------------------------------------- a file
def test_a_file_is_a_dataset_named_after_its_stem_cut_in_time(tmp_path):
    path = _walk_csv(tmp_path / "plaza.csv", seed=0)
    split = make_split(str(path), "within", fps=10.0)
    assert isinstance(split, Split) and split.dataset == "plaza" and not split.leaky
    assert min(len(split.train), len(split.val), len(split.test)) > 0
    assert split.test.dt == 0.4
    # time order: train before validation before test, no frame shared
    last = lambda w: w.start_frame.max()  # noqa: E731
    first = lambda w: w.start_frame.min()  # noqa: E731
    assert last(split.train) < first(split.val) and last(split.val) < first(split.test)
    tr, te = _frames_by_file(split.train, 20, 4.0), _frames_by_file(split.test, 20, 4.0)
    assert not tr["plaza"] & te["plaza"]
    # fractions are settable: a larger test share gives more test windows
    bigger = make_split(path, "within", fps=10.0, test_fraction=0.4)
    assert len(bigger.test) > len(split.test)
    with pytest.raises(ConfigError, match="test_fraction"):
        make_split(path, "within", fps=10.0, test_fraction=1.2)


def test_a_description_rebuilds_the_same_split_and_is_json(tmp_path):
    path = _walk_csv(tmp_path / "plaza.csv", seed=0)
    ds = open_dataset(path, fps=10.0)
    description = json.loads(json.dumps(ds.to_dict()))
    assert Dataset.from_dict(description) == ds
    a, b = make_split(ds, "within"), make_split(description, "within")
    assert a.dataset == b.dataset == "plaza"
    assert all(_windows_equal(getattr(a, p), getattr(b, p)) for p in ("train", "val", "test"))
    # the fingerprint follows contents and options, not where the files lie
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    (moved / "plaza.csv").write_bytes(path.read_bytes())
    assert open_dataset(moved / "plaza.csv", fps=10.0).fingerprint() == ds.fingerprint()
    assert open_dataset(path, fps=5.0).fingerprint() != ds.fingerprint()


def test_another_process_rebuilds_the_split_from_the_description(tmp_path, monkeypatch):
    path = _walk_csv(tmp_path / "plaza.csv", seed=0)
    monkeypatch.chdir(tmp_path)
    ds = open_dataset("plaza.csv", fps=10.0)  # a relative path gets the same name and absolute files
    assert ds == open_dataset(path, fps=10.0) and ds.name == "plaza"
    here = make_split(ds, "within")
    code = (
        "import json, sys; from toolkit.data import make_split; "
        "s = make_split(json.loads(sys.argv[1]), 'within'); "
        "print(s.dataset, s.train.fingerprint(), s.val.fingerprint(), s.test.fingerprint())"
    )
    out = subprocess.run([sys.executable, "-c", code, json.dumps(ds.to_dict())], capture_output=True, text=True,
                         check=True, cwd="/", timeout=120)
    assert out.stdout.split() == ["plaza", here.train.fingerprint(), here.val.fingerprint(), here.test.fingerprint()]


def test_the_window_step_is_settable(tmp_path):
    path = _walk_csv(tmp_path / "plaza.csv", seed=0)
    split = make_split(path, "within", fps=10.0, dt=0.8, obs_len=4, pred_len=4)
    assert split.train.dt == 0.8 and len(split.train) > 0
    with pytest.raises(DataError, match="whole multiple"):
        make_split(path, "within", fps=10.0, dt=0.25)


# ----------------------------------------------------------------- a folder
def test_a_folder_is_a_dataset_and_loo_holds_out_one_file(tmp_path):
    folder = tmp_path / "campus"
    folder.mkdir()
    for i, stem in enumerate(["north", "east", "south"]):
        _walk_csv(folder / f"{stem}.csv", seed=i, seconds=20.0)
    (folder / "notes.md").write_text("not data\n")
    assert loo_folds(folder) == ["east", "north", "south"]
    with pytest.raises(ConfigError, match="needs fold.*east, north, south"):
        make_split(folder, "loo", fps=10.0)
    split = make_split(folder, "loo", fps=10.0, fold="north")
    assert split.dataset == "campus/north"
    assert set(split.test.source) == {"north"} and set(split.train.source) == {"east", "south"}
    whole = make_split(folder / "north.csv", "within", fps=10.0)
    n_whole = sum(len(getattr(whole, p)) for p in ("train", "val", "test"))
    assert len(split.test) >= n_whole  # the held-out file tests whole
    with pytest.raises(ConfigError, match="no file 'west'"):
        make_split(folder, "loo", fps=10.0, fold="west")


def test_random_is_leaky_and_allowed_by_name(tmp_path):
    split = make_split(_walk_csv(tmp_path / "plaza.csv", seed=0), "random", fps=10.0, seed=3)
    assert split.leaky and split.protocol == "random" and len(split.test) > 0


# ----------------------------------------------------------------- a card
CARD = """
name = "campus-cm"
files = ["walks/*.csv"]
format = "csv"
fps = 10
units = "cm"

[columns]
frame = "frame_id"
agent_id = "track"
x = "px"
y = "py"

[split]
train = ["a.csv", {{ file = "b.csv", end = 20.0 }}]
val = [{{ file = "b.csv", start = 20.0, end = 28.0 }}]
test = [{{ file = "b.csv", start = {test_start} }}]  # the last 12 s of 40
"""


def _card(tmp_path, test_start: float = 28.0):
    walks = tmp_path / "walks"
    walks.mkdir(exist_ok=True)
    for i, stem in enumerate("ab"):
        _walk_csv(walks / f"{stem}.csv", seed=i, seconds=40.0, header="frame_id,track,px,py", factor=100.0)
    card = tmp_path / "campus.toml"
    card.write_text(CARD.format(test_start=test_start))
    return card


def test_a_card_reads_its_files_with_its_options_and_gives_its_split(tmp_path):
    card = _card(tmp_path)
    ds = open_dataset(card)
    assert ds.name == "campus-cm" and [f.rsplit("/", 1)[1] for f in ds.files] == ["a.csv", "b.csv"]
    split = make_split(card, "card")
    assert split.dataset == "campus-cm" and split.protocol == "card" and not split.leaky
    assert set(split.train.source) == {"a", "b"} and set(split.test.source) == {"b"}
    # centimetres became metres: walkers move at most ~2.1 m/s
    speed = np.linalg.norm(np.diff(split.test.obs, axis=1), axis=2) / 0.4
    assert speed.max() < 2.2
    # test windows start at or after 28 s (frame 280 at 10 fps)
    assert split.test.start_frame.min() >= 280
    # the protocols of one's own data work on a card too
    assert make_split(card, "within").dataset == "campus-cm"


def test_the_documented_card_example_works(tmp_path):
    readme = (Path(__file__).resolve().parents[2] / "docs" / "data.md").read_text()
    block = readme.split("```toml\n", 1)[1].split("```", 1)[0]
    _card(tmp_path)
    (tmp_path / "campus.toml").write_text(block)
    split = make_split(tmp_path / "campus.toml", "card")
    assert split.dataset == "campus" and min(len(split.train), len(split.val), len(split.test)) > 0


def test_a_card_whose_test_overlaps_training_is_refused_in_one_line(tmp_path):
    card = _card(tmp_path, test_start=15.0)
    with pytest.raises(ConfigError) as err:
        make_split(card, "card")
    message = str(err.value)
    assert "\n" not in message and "b.csv overlaps its train range" in message and "'random'" in message


@pytest.mark.parametrize(
    "text, match",
    [
        ('name = "x"\nfiles = ["walks/a.csv"\nfps = 10\n', r"campus\.toml:\d+: not valid TOML"),
        ('name = "x"\nfiles = ["walks/a.csv"]\nfsp = 10\n', r"campus\.toml: unknown key\(s\) 'fsp'"),
        ('name = "x"\nfiles = ["walks/nope.csv"]\n', r"campus\.toml: files entry 'walks/nope\.csv' matches no file"),
        ('name = "x"\nfiles = ["walks/a.csv"]\nfps = "fast"\n', r"campus\.toml: fps must be a number"),
        ('files = ["walks/a.csv"]\n[split]\ntrain = ["zz.csv"]\ntest = ["a.csv"]\n', r"split\.train names 'zz\.csv'"),
    ],
)
def test_bad_cards_name_the_card(tmp_path, text, match):
    _card(tmp_path)
    card = tmp_path / "campus.toml"
    card.write_text(text)
    with pytest.raises((ConfigError, DataError)) as err:
        open_dataset(card)
    assert "\n" not in str(err.value)
    assert err.match(match)


def test_card_protocol_needs_a_split(tmp_path):
    path = _walk_csv(tmp_path / "plaza.csv", seed=0)
    with pytest.raises(ConfigError, match="no \\[split\\]"):
        make_split(path, "card", fps=10.0)


def test_a_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(ConfigError, match=f"^file not found: {tmp_path / 'nothing.csv'}$"):
        make_split(str(tmp_path / "nothing.csv"), "within")


# ----------------------------------------------------------------- registration
@pytest.fixture
def clean_registry(monkeypatch):
    monkeypatch.setattr(datasets_module, "_REGISTRY", {})
    monkeypatch.setattr(datasets_module, "_ENTRY_POINTS_LOADED", True)


def test_register_from_python(tmp_path, clean_registry):
    path = _walk_csv(tmp_path / "plaza.csv", seed=0)
    ds = register_dataset("Plaza-10Hz", path, fps=10.0)
    assert ds.name == "Plaza-10Hz" and ds.fps == 10.0
    assert "Plaza-10Hz" in registered_datasets()
    split = make_split("plaza-10hz", "within")
    assert split.dataset == "Plaza-10Hz" and len(split.test) > 0
    with pytest.raises(RegistryError, match="already registered"):
        register_dataset("plaza-10hz", path)
    with pytest.raises(RegistryError, match="built-in scene"):
        register_dataset("ETH", path)
    unregister_dataset("plaza-10hz")
    with pytest.raises(ConfigError, match="unknown dataset"):
        make_split("plaza-10hz", "within")


def _install_fake_distribution(root, module: str, entries: dict[str, str]) -> None:
    dist = root / f"fake_datasets_{module}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: fake-datasets-{module}\nVersion: 0.1\n")
    lines = [f"[{DATASET_ENTRY_POINT_GROUP}]"] + [f"{k} = {v}" for k, v in entries.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")


def test_entry_point_registers_lazily(tmp_path, monkeypatch, clean_registry):
    data = _walk_csv(tmp_path / "mall.csv", seed=1)
    module = f"fake_ds_{uuid.uuid4().hex[:6]}"
    (tmp_path / f"{module}.py").write_text(textwrap.dedent(f"""
        from toolkit.data.datasets import open_dataset


        def mall():
            return open_dataset({str(data)!r}, fps=10.0)
    """))
    _install_fake_distribution(tmp_path, module, {"mall-ep": f"{module}:mall"})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(datasets_module, "_ENTRY_POINTS_LOADED", False)
    assert module not in sys.modules
    split = make_split("mall-ep", "within")
    assert module in sys.modules and split.dataset == "mall-ep" and len(split.test) > 0
    assert registered_datasets()["mall-ep"].fps == 10.0
    sys.modules.pop(module, None)


def test_broken_entry_point_names_itself(tmp_path, monkeypatch, clean_registry):
    module = f"fake_bad_ds_{uuid.uuid4().hex[:6]}"
    (tmp_path / f"{module}.py").write_text("raise ImportError('missing dependency abc')\n")
    _install_fake_distribution(tmp_path, module, {"broken-ds": f"{module}:nope"})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(datasets_module, "_ENTRY_POINTS_LOADED", False)
    with pytest.raises(RegistryError) as err:
        registered_datasets()
    message = str(err.value)
    assert "'broken-ds'" in message and "missing dependency abc" in message and "\n" not in message


def test_a_scene_name_is_not_opened_as_files():
    with pytest.raises(ConfigError, match="built-in scene"):
        open_dataset("zara1")
