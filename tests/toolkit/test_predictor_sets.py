"""Named sets of predictors (toolkit.predictors.sets): members registered, mixing with names, closest names."""

from __future__ import annotations

import uuid

import pytest
from typer.testing import CliRunner

import cli
from toolkit.choices import DEFAULT_PREDICTOR_SET, EVERY_PREDICTOR, PREDICTOR_SETS
from toolkit.errors import RegistryError
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.registry import (
    declarations,
    installed_predictors,
    register_predictor,
    registered_predictors,
    unregister_predictor,
)
from toolkit.predictors.sets import expand_sets, resolve_predictors, set_members, set_names

PAPER_NETWORKS = ("lstm", "lstm-mc", "cnn", "cnn-mc", "cnn-lstm", "cnn-lstm-mc")


@pytest.mark.parametrize("name", list(PREDICTOR_SETS))
def test_every_member_of_a_set_is_a_registered_predictor(name):
    members = set_members(name)
    assert members and len(set(members)) == len(members)
    assert set(members) <= set(registered_predictors()), set(members) - set(registered_predictors())
    assert resolve_predictors([name]) == installed_predictors(list(members))


def test_the_paper_set_is_the_six_networks_beside_three_baselines():
    assert set_members("paper") == (*PAPER_NETWORKS, "cv", "kalman-cv", "gp-time")


def test_the_family_sets_split_the_registry():
    baselines, networks = set(set_members("baselines")), set(set_members("networks"))
    assert not baselines & networks
    builtin = set(declarations())  # the packages' own predictors, not plug-ins other tests registered
    assert len(builtin) >= len(baselines | networks) > 0
    assert builtin <= baselines | networks  # a new built-in predictor must join one family


def test_the_default_set_has_one_of_each_trusted_family():
    core = set_members(DEFAULT_PREDICTOR_SET)
    assert {"cv", "kalman-cv", "gp-time"} <= set(core)
    assert [n for n in core if n.endswith("-mc")] and [n for n in core if n.endswith("-het")]
    assert [n for n in core if n.endswith("-ens")]
    assert len(core) < len(set_members("uncertainty")) < len(registered_predictors())


def test_all_and_an_empty_list_are_every_installed_predictor():
    every = installed_predictors(list(registered_predictors()))
    assert resolve_predictors([EVERY_PREDICTOR]) == every
    assert resolve_predictors([]) == every
    assert EVERY_PREDICTOR == set_names()[-1]


def test_sets_mix_with_names_in_order_without_repeats():
    name = f"mine-{uuid.uuid4().hex[:6]}"

    @register_predictor(name, description="a plug-in of one's own")
    class Mine(BasePredictor):
        probabilistic = False

    try:
        resolved = resolve_predictors(["cv", "paper", name, "baselines"])
    finally:
        unregister_predictor(name)
    assert resolved[0] == "cv" and resolved.count("cv") == 1 and resolved.count("kalman-cv") == 1
    assert resolved[1:len(PAPER_NETWORKS) + 1] == list(PAPER_NETWORKS)
    assert name in resolved and resolved.index(name) < resolved.index("social-force")
    assert expand_sets(["paper", "cv+scale"])[-1] == "cv+scale"
    assert expand_sets([EVERY_PREDICTOR]) == [EVERY_PREDICTOR]  # kept without the registry's names


@pytest.mark.parametrize(("typed", "closest"), [("baseline", "baselines"), ("papers", "paper"),
                                                ("uncertainity", "uncertainty"), ("kalman-vc", "kalman-cv")])
def test_an_unknown_set_or_predictor_names_the_closest(typed, closest):
    with pytest.raises(RegistryError, match=f"did you mean '{closest}'") as info:
        resolve_predictors(["cv", typed])
    assert "\n" not in str(info.value) and repr(typed) in str(info.value)


def test_the_command_line_refuses_an_unknown_set_in_one_line(tmp_path):
    res = CliRunner().invoke(cli.app, ["compare", "--predictors", "core,netwroks", "--out", str(tmp_path / "a.csv")],
                             env={"TRAJ_QUIET": "1"})
    assert res.exit_code == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "did you mean 'networks'" in lines[0], res.stderr
    assert not (tmp_path / "a.csv").exists()


def test_the_predictors_command_lists_every_set():
    res = CliRunner().invoke(cli.app, ["predictors"])
    assert res.exit_code == 0, res.output
    listed = res.stdout.split("\nsets ", 1)[1].splitlines()
    for name, (_, members) in PREDICTOR_SETS.items():
        assert any(line.split()[:1] == [name] and ", ".join(members) in line for line in listed), name
    assert any(line.startswith(EVERY_PREDICTOR + " ") for line in listed)


def test_compare_runs_the_default_set_unless_told_otherwise():
    from typer.main import get_command

    compare = get_command(cli.app).commands["compare"]
    option = next(p for p in compare.params if p.name == "predictors")
    assert option.default == DEFAULT_PREDICTOR_SET


def test_the_full_set_command_replaces_the_predictors():
    assert cli._with_every_predictor(["cli.py", "compare", "--predictors", "cv", "--out", "a b.csv"]) == \
        "python cli.py compare --out 'a b.csv' --predictors all"
    assert cli._with_every_predictor(["/x/cli.py", "compare", "--predictors=core"]) == \
        "python cli.py compare --predictors all"
