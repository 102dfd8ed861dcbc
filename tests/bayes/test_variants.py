"""The grid of network predictors declared once as data (bayes.variants), and every declaration the registry reads."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import pytest

import toolkit.predictors.installed as installed_module
from bayes.variants import ARCHITECTURES, GRID, LAPLACE_PACKAGE, MODES, SINGLES, VARIANTS
from toolkit.errors import RegistryError
from toolkit.predictors.base import PredictorDeclaration, class_path
from toolkit.predictors.declared import predictor_listing
from toolkit.predictors.registry import (
    TABLE_GROUP,
    create_predictor,
    declarations,
    get_predictor,
    register_predictor,
    unregister_predictor,
)

ROOT = Path(__file__).resolve().parents[2]

#: The 24 names the grid must generate, written out.
GRID_NAMES = {
    "lstm", "lstm-mc", "lstm-het", "lstm-het-mc", "lstm-ens", "lstm-la", "lstm-het-la", "lstm-mdn",
    "cnn", "cnn-mc", "cnn-het", "cnn-het-mc", "cnn-ens", "cnn-la", "cnn-het-la", "cnn-mdn",
    "cnn-lstm", "cnn-lstm-mc", "cnn-lstm-het", "cnn-lstm-het-mc", "cnn-lstm-ens", "cnn-lstm-la", "cnn-lstm-het-la",
    "cnn-lstm-mdn",
}
#: Every network: the grid's and those declared beside it.
NETWORK_NAMES = GRID_NAMES | {"lstm-cvae"}
BASELINE_NAMES = {"cv", "cv-avoid", "cv-sampler", "gp-regression", "gp-time", "kalman-adaptive", "kalman-cv",
                  "kalman-imm", "social-force", "social-force-gauss"}


def test_the_grid_generates_exactly_the_24_network_names_and_the_singles_join_them():
    names = [d.name for d in GRID]
    assert len(ARCHITECTURES) * len(MODES) == len(names) == len(set(names)) == 24
    assert set(names) == GRID_NAMES
    assert [d.name for d in VARIANTS] == names + [d.name for d in SINGLES] and set(VARIANTS) - set(GRID) == set(SINGLES)
    assert {d.name for d in VARIANTS} == NETWORK_NAMES


def test_the_registry_declares_the_networks_and_the_baselines_and_nothing_twice():
    declared = declarations()
    assert NETWORK_NAMES | BASELINE_NAMES <= set(declared)
    assert {n for n, d in declared.items() if d.module.startswith("bayes.")} == NETWORK_NAMES
    assert {n for n, d in declared.items() if d.module.startswith("baselines.")} == BASELINE_NAMES


def test_model_groups_share_one_network_per_training():
    """Point, MC and Laplace share the point network; het, het-mc and het-la the Gaussian head; ens and mdn
    their own."""
    group = {d.name: d.model_group for d in VARIANTS}
    assert group["lstm-cvae"] == "lstm-cvae"
    for arch in ("lstm", "cnn", "cnn-lstm"):
        assert group[arch] == group[f"{arch}-mc"] == group[f"{arch}-la"] == arch
        assert group[f"{arch}-het"] == group[f"{arch}-het-mc"] == group[f"{arch}-het-la"] == f"{arch}-het"
        assert group[f"{arch}-ens"] == f"{arch}-ens"
        assert group[f"{arch}-mdn"] == f"{arch}-mdn"
    assert len(set(group.values())) == 13


def test_only_the_laplace_variants_need_laplace_torch_and_only_the_point_ones_are_deterministic():
    for d in VARIANTS:
        assert dict(d.requires) == (LAPLACE_PACKAGE if d.name.endswith("-la") else {}), d.name
        assert d.probabilistic is (d.name not in {"lstm", "cnn", "cnn-lstm"}), d.name
    assert {d.name: dict(d.defaults) for d in SINGLES} == {"lstm-cvae": {"dropout": 0.0}}


@pytest.mark.parametrize("name", sorted(NETWORK_NAMES | BASELINE_NAMES))
def test_each_declared_name_creates_a_predictor_of_its_class_and_parameters(name, tmp_path):
    declaration = declarations()[name]
    info = get_predictor(name)
    predictor = create_predictor(name, tiny=True, overrides={"cache_dir": str(tmp_path)})
    assert class_path(type(predictor)) == declaration.target
    assert predictor.name == name
    for key, value in declaration.defaults.items():
        assert getattr(predictor, key) == value, key
    settings = predictor.variant_settings()
    assert {k: v for k, v in settings.items() if v} == {k: v for k, v in declaration.defaults.items()
                                                          if k in settings and v}
    # what the listing says is what is created
    assert predictor.probabilistic is declaration.probabilistic is info.probabilistic
    assert info.description == declaration.description and info.source == declaration.module
    assert info.model_group == declaration.model_group == info.capabilities.model_group


def test_the_listing_knows_every_name_without_torch_sklearn_scipy_or_a_predictor_module():
    code = textwrap.dedent("""
        import sys
        from toolkit.predictors.declared import predictor_listing
        from toolkit.predictors.registry import get_predictor
        listing = predictor_listing()
        infos = {name: get_predictor(name) for name in listing}
        print(len(listing), sum(i.probabilistic for i in infos.values()), len({i.model_group for i in infos.values()}))
        heavy = ('torch', 'sklearn', 'scipy', 'filterpy', 'laplace', 'bayes.predictors', 'baselines.gp',
                 'baselines.kalman')
        print(sorted(m for m in heavy if m in sys.modules))
    """)
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    counts, heavy = res.stdout.splitlines()[-2:]
    assert heavy == "[]"
    assert counts.split() == ["35", "29", "14"]  # 13 network model groups and None


def test_the_listing_shows_the_declarations():
    listing = predictor_listing()
    for d in VARIANTS:
        assert (listing[d.name].probabilistic, listing[d.name].description) == (d.probabilistic, d.description)


# --------------------------------------------------------------- duplicates
def _install_table(root: Path, names: list[str]) -> str:
    """A light module with a table declaring ``names`` (as the constant velocity), and its distribution."""
    module = f"fake_table_{uuid.uuid4().hex[:8]}"
    rows = ", ".join(
        f"PredictorDeclaration({n!r}, 'baselines.constant_velocity:ConstantVelocity', 'declared twice', False)"
        for n in names
    )
    (root / f"{module}.py").write_text(
        f"from toolkit.predictors.base import PredictorDeclaration\nTABLE = ({rows},)\n")
    dist = root / f"{module}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{TABLE_GROUP}]\nfamily = {module}:TABLE\n")
    return module


@pytest.fixture
def fresh_tables(monkeypatch, tmp_path):
    """Tables of ``tmp_path`` on the path, the installed metadata read again; forgotten afterwards."""
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(installed_module, "_DECLARED", None)
    yield tmp_path
    monkeypatch.setattr(installed_module, "_DECLARED", None)


def test_a_table_redeclaring_a_builtin_name_is_refused(fresh_tables):
    unregister_predictor("lstm-mc")
    module = _install_table(fresh_tables, ["lstm-mc"])
    with pytest.raises(RegistryError, match=rf"'lstm-mc' is declared by several entry points: .*{module}:TABLE"):
        get_predictor("lstm-mc")


def test_a_table_declaring_a_new_name_registers_it_lazily(fresh_tables):
    name = f"tabled-{uuid.uuid4().hex[:6]}"
    _install_table(fresh_tables, [name])
    try:
        info = get_predictor(name)
        assert (info.description, info.probabilistic, info.source) == ("declared twice", False,
                                                                        "baselines.constant_velocity")
        assert type(create_predictor(name)).__name__ == "ConstantVelocity"
    finally:
        unregister_predictor(name)


def test_the_decorator_refuses_a_declared_name():
    unregister_predictor("cnn-het-la")
    with pytest.raises(RegistryError, match="'cnn-het-la' is already registered"):
        register_predictor("cnn-het-la")(PredictorDeclaration)


def test_a_bad_declaration_names_itself():
    with pytest.raises(RegistryError, match="'broken': target must be 'module:QualName'"):
        PredictorDeclaration("broken", "no.colon", "a description", False)
    with pytest.raises(RegistryError, match="'vague': probabilistic must be True or False"):
        PredictorDeclaration("vague", "m:C", "a description", None)
