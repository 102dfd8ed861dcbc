"""The predictor registry: decorator, factories, plug-ins and entry points (toolkit.predictors.registry)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import uuid

import numpy as np
import pytest

import toolkit.predictors.installed as installed_module
import toolkit.predictors.registry as predictor_module
from toolkit.errors import ConfigError, RegistryError
from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor, Capabilities
from toolkit.predictors.registry import (
    ENTRY_POINT_GROUP,
    create_predictor,
    get_predictor,
    load_plugin,
    register_predictor,
    registered_predictors,
    unregister_predictor,
)


@pytest.fixture
def unique_name(request):
    """A fresh predictor name, removed from the registry after the test."""
    names: list[str] = []

    def make(prefix: str = "test") -> str:
        name = f"{prefix}-{uuid.uuid4().hex[:8]}"
        names.append(name)
        return name

    yield make
    for name in names:
        unregister_predictor(name)


@pytest.fixture
def clean_modules(tmp_path):
    """Forget the plug-in modules a test imported from its ``tmp_path``."""
    before = set(sys.modules)
    yield
    for name in set(sys.modules) - before:
        origin = getattr(sys.modules.get(name), "__file__", None) or ""
        if name.startswith("traj_plugin_") or origin.startswith(str(tmp_path)):
            sys.modules.pop(name, None)


class Budgeted(BasePredictor):
    """A predictor with budgets for quick and tiny runs."""

    probabilistic = False
    quick_params = {"epochs": 5, "width": 16}
    tiny_params = {"epochs": 1}

    def __init__(self, epochs: int = 100, width: int = 64, lr: float = 0.01):
        self.epochs = epochs
        self.width = width
        self.lr = lr

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=np.repeat(obs.obs[:, -1:], horizon, axis=1))


def test_decorator_registers_class_and_description(unique_name):
    name = unique_name()
    returned = register_predictor(name)(Budgeted)
    assert returned is Budgeted
    info = get_predictor(name)
    assert info.factory is Budgeted
    assert info.description == "A predictor with budgets for quick and tiny runs."
    assert info.probabilistic is False
    assert info.source == __name__
    assert name in registered_predictors()


def test_explicit_description_and_flag(unique_name):
    name = unique_name()

    @register_predictor(name, description="one line", probabilistic=True)
    def factory(**params):
        return Budgeted(**params)

    info = get_predictor(name)
    assert (info.description, info.probabilistic) == ("one line", True)
    assert isinstance(create_predictor(name), Budgeted)


def test_duplicate_name_raises(unique_name):
    name = unique_name()
    register_predictor(name)(Budgeted)
    with pytest.raises(RegistryError, match=rf"{name}.*already registered"):
        register_predictor(name)(Budgeted)
    assert get_predictor(name).factory is Budgeted


def test_builtin_name_cannot_be_taken():
    assert "cv" in registered_predictors()
    with pytest.raises(RegistryError, match="'cv' is already registered"):
        register_predictor("cv")(Budgeted)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(RegistryError, match=r"unknown predictor 'no-such-model'.*cv"):
        get_predictor("no-such-model")
    with pytest.raises(RegistryError):
        create_predictor("no-such-model")


def test_create_with_quick_tiny_and_overrides(unique_name):
    name = unique_name()
    register_predictor(name)(Budgeted)
    plain = create_predictor(name)
    assert plain.get_params() == {"epochs": 100, "width": 64, "lr": 0.01}
    assert plain.name == name
    assert create_predictor(name, quick=True).get_params() == {"epochs": 5, "width": 16, "lr": 0.01}
    assert create_predictor(name, tiny=True).get_params() == {"epochs": 1, "width": 16, "lr": 0.01}
    tuned = create_predictor(name, tiny=True, overrides={"lr": 0.5, "epochs": 2, "cache_dir": "/x"})
    assert tuned.get_params() == {"epochs": 2, "width": 16, "lr": 0.5}
    with pytest.raises(ConfigError, match="cache_dir"):
        create_predictor(name, overrides={"cache_dir": "/x"}, strict=True)


def test_factory_with_bad_parameters_is_config_error(unique_name):
    name = unique_name()

    @register_predictor(name)
    def factory(width):
        return Budgeted(width=width)

    with pytest.raises(ConfigError, match=name):
        create_predictor(name)


def test_set_params_rejects_unknown_names():
    with pytest.raises(ConfigError, match="depth"):
        Budgeted().set_params(depth=3)
    assert Budgeted().set_params(width=3).width == 3


# ------------------------------------------------------------------ plug-ins
PLUGIN_SOURCE = """
import numpy as np
from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.registry import register_predictor


@register_predictor("{name}")
class Still(BasePredictor):
    \"\"\"Stands still at the last observed position.\"\"\"

    probabilistic = False

    def __init__(self, scale: float = 1.0):
        self.scale = scale

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=np.repeat(obs.obs[:, -1:], horizon, axis=1))
"""


def test_load_plugin_from_a_file(tmp_path, unique_name, clean_modules):
    name = unique_name("plugin-file")
    path = tmp_path / f"still_{uuid.uuid4().hex[:6]}.py"
    path.write_text(PLUGIN_SOURCE.format(name=name))
    assert name not in registered_predictors()
    module_name = load_plugin(str(path))
    assert module_name in sys.modules
    assert get_predictor(name).description == "Stands still at the last observed position."
    # loading the same file again is a no-op, not a duplicate registration
    assert load_plugin(str(path)) == module_name
    assert create_predictor(name, overrides={"scale": 2.0}).scale == 2.0


def test_load_plugin_from_a_module_name(tmp_path, monkeypatch, unique_name, clean_modules):
    name = unique_name("plugin-module")
    module = f"user_still_{uuid.uuid4().hex[:6]}"
    (tmp_path / f"{module}.py").write_text(PLUGIN_SOURCE.format(name=name))
    monkeypatch.syspath_prepend(str(tmp_path))
    assert load_plugin(module) == module
    assert name in registered_predictors()


def test_plugin_raising_at_import_gives_one_line(tmp_path, clean_modules):
    path = tmp_path / "broken_plugin.py"
    path.write_text("import numpy\nraise RuntimeError('boom at import')\n")
    with pytest.raises(RegistryError) as err:
        load_plugin(str(path))
    message = str(err.value)
    assert "\n" not in message
    assert "broken_plugin.py" in message and "RuntimeError" in message and "boom at import" in message
    assert not [m for m in sys.modules if m.startswith("traj_plugin_broken_plugin")]


def test_plugin_with_a_syntax_error(tmp_path, clean_modules):
    path = tmp_path / "typo_plugin.py"
    path.write_text("def oops(:\n")
    with pytest.raises(RegistryError, match=r"typo_plugin\.py.*SyntaxError"):
        load_plugin(str(path))


def test_plugin_missing_module_and_file(tmp_path, clean_modules):
    with pytest.raises(RegistryError, match=r"'no_such_plugin_module'.*no module named"):
        load_plugin("no_such_plugin_module")
    with pytest.raises(RegistryError, match="not found"):
        load_plugin(str(tmp_path / "absent.py"))


def test_plugin_calling_exit(tmp_path, clean_modules):
    path = tmp_path / "exiting_plugin.py"
    path.write_text("import sys\nsys.exit(3)\n")
    with pytest.raises(RegistryError, match=r"exiting_plugin\.py.*exit\(3\)"):
        load_plugin(str(path))


def test_plugin_registering_a_taken_name(tmp_path, clean_modules):
    path = tmp_path / "clash_plugin.py"
    path.write_text(PLUGIN_SOURCE.format(name="cv"))
    with pytest.raises(RegistryError, match="'cv' is already registered"):
        load_plugin(str(path))


# --------------------------------------------------------------- entry points
def _install_fake_distribution(root, module: str, entries: dict[str, str]) -> None:
    """Write ``module.py`` and a ``*.dist-info`` declaring ``entries`` into ``root``."""
    dist = root / f"fake_predictors_{module}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: fake-predictors-{module}\nVersion: 0.1\n")
    lines = [f"[{ENTRY_POINT_GROUP}]"] + [f"{k} = {v}" for k, v in entries.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")


def test_entry_point_is_registered_lazily(tmp_path, monkeypatch, unique_name, clean_modules):
    name = unique_name("entry")
    module = f"fake_ep_{uuid.uuid4().hex[:6]}"
    (tmp_path / f"{module}.py").write_text(
        textwrap.dedent(
            """
            import numpy as np
            from toolkit.forecast import Forecast
            from toolkit.predictors.base import BasePredictor


            class FromEntryPoint(BasePredictor):
                \"\"\"Installed through an entry point.\"\"\"

                probabilistic = False

                def _predict(self, obs, horizon, seed):
                    return Forecast(mean=np.repeat(obs.obs[:, -1:], horizon, axis=1))
            """
        )
    )
    _install_fake_distribution(tmp_path, module, {name: f"{module}:FromEntryPoint"})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(installed_module, "_DECLARED", None)  # read the metadata again
    # nothing is imported until the registry is read
    assert module not in sys.modules
    assert name not in predictor_module._REGISTRY
    infos = registered_predictors()
    assert name in infos and module in sys.modules
    assert infos[name].description == "Installed through an entry point."
    assert type(create_predictor(name)).__name__ == "FromEntryPoint"
    # reading again does not load twice
    registered_predictors()


def test_broken_entry_point_names_itself(tmp_path, monkeypatch, clean_modules):
    module = f"fake_bad_ep_{uuid.uuid4().hex[:6]}"
    (tmp_path / f"{module}.py").write_text("raise ImportError('missing dependency xyz')\n")
    _install_fake_distribution(tmp_path, module, {"broken-ep": f"{module}:Nope"})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(installed_module, "_DECLARED", None)  # read the metadata again
    with pytest.raises(RegistryError) as err:
        registered_predictors()
    message = str(err.value)
    assert "'broken-ep'" in message and module in message and "missing dependency xyz" in message
    assert "\n" not in message
    unregister_predictor("broken-ep")


def test_two_plugin_files_with_the_same_name_both_load(tmp_path, unique_name, clean_modules):
    # plugins/a/model.py and plugins/b/model.py are different plug-ins
    names = {}
    for folder in ("a", "b"):
        names[folder] = unique_name(f"same-stem-{folder}")
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "model.py").write_text(PLUGIN_SOURCE.format(name=names[folder]))
    load_plugin(str(tmp_path / "a" / "model.py"))
    load_plugin(str(tmp_path / "b" / "model.py"))
    registry = registered_predictors()
    assert names["a"] in registry
    assert names["b"] in registry, "the second model.py was taken for the first one and not imported"


# ------------------------------------------------ lazy loading and threads
LAZY_SOURCE = """
import time

import numpy as np
from toolkit.forecast import Forecast
from toolkit.predictors.base import BasePredictor
from toolkit.predictors.registry import register_predictor

time.sleep({delay})


class Still(BasePredictor):
    \"\"\"Stands still ({name}).\"\"\"

    probabilistic = False
    stochastic = False
    model_group = "group-{name}"

    def _predict(self, obs, horizon, seed):
        return Forecast(mean=np.repeat(obs.obs[:, -1:], horizon, axis=1))


if {self_registering}:
    register_predictor("{name}")(Still)
"""


def _lazy_entry_points(tmp_path, monkeypatch, names, *, delay=0.0, self_registering=False):
    """One module per name, each declared as an entry point; returns name -> module name."""
    modules = {}
    for name in names:
        module = f"fake_lazy_{uuid.uuid4().hex[:8]}"
        (tmp_path / f"{module}.py").write_text(
            LAZY_SOURCE.format(delay=delay, name=name, self_registering=self_registering)
        )
        modules[name] = module
    _install_fake_distribution(tmp_path, f"lazy_{uuid.uuid4().hex[:6]}",
                               {name: f"{module}:Still" for name, module in modules.items()})
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(installed_module, "_DECLARED", None)
    return modules


def test_an_entry_point_is_imported_only_when_its_name_is_asked_for(tmp_path, monkeypatch, unique_name,
                                                                    clean_modules):
    first, second = unique_name("lazy"), unique_name("lazy")
    modules = _lazy_entry_points(tmp_path, monkeypatch, [first, second])
    info = get_predictor(first)
    assert modules[first] in sys.modules and modules[second] not in sys.modules
    # the capabilities are read once, at registration
    assert (info.probabilistic, info.stochastic, info.model_group) == (False, False, f"group-{first}")
    assert create_predictor(first).name == first
    assert modules[second] not in sys.modules
    # listing every predictor loads every entry point
    assert second in registered_predictors() and modules[second] in sys.modules


def test_a_module_registering_its_own_entry_point_is_no_duplicate(tmp_path, monkeypatch, unique_name,
                                                                  clean_modules):
    name = unique_name("self-registering")
    _lazy_entry_points(tmp_path, monkeypatch, [name], self_registering=True)
    assert get_predictor(name).description == f"Stands still ({name})."
    assert type(create_predictor(name)).__name__ == "Still"


def test_a_declared_name_is_refused_before_its_entry_point_loads(tmp_path, monkeypatch, unique_name, clean_modules):
    name = unique_name("declared")
    modules = _lazy_entry_points(tmp_path, monkeypatch, [name])
    with pytest.raises(RegistryError, match=rf"'{name}' is already registered \(by the entry point {modules[name]}"):
        register_predictor(name)(Budgeted)
    assert modules[name] not in sys.modules


def test_two_entry_points_declaring_one_name_are_refused(tmp_path, monkeypatch, unique_name, clean_modules):
    name = unique_name("twice")
    _lazy_entry_points(tmp_path, monkeypatch, [name])
    _lazy_entry_points(tmp_path, monkeypatch, [name])
    with pytest.raises(RegistryError, match=rf"'{name}' is declared by several entry points"):
        get_predictor(name)


def test_threads_loading_one_entry_point_all_get_it(tmp_path, monkeypatch, unique_name, clean_modules):
    """Each thread waits for the module another one is importing (no name is missing while it imports)."""
    name = unique_name("slow")
    _lazy_entry_points(tmp_path, monkeypatch, [name], delay=0.5)
    barrier = threading.Barrier(4)
    made, errors = {}, []

    def run(i, task):
        barrier.wait()
        try:
            made[i] = task()
        except Exception as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    tasks = [lambda: create_predictor(name), lambda: create_predictor(name), lambda: get_predictor(name),
             lambda: registered_predictors()[name]]
    threads = [threading.Thread(target=run, args=(i, task)) for i, task in enumerate(tasks)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert not errors, errors
    assert len(made) == 4 and made[2] is made[3] is get_predictor(name)
    assert type(made[0]) is type(made[1]) is made[2].factory


def test_threads_asking_for_one_composite_name_share_it(unique_name):
    name = unique_name("prob")
    register_predictor(name, probabilistic=True)(Budgeted)
    barrier = threading.Barrier(3)
    infos, errors = [], []

    def run():
        barrier.wait()
        try:
            infos.append(get_predictor(f"{name}+scale"))
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=run) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    unregister_predictor(f"{name}+scale")
    assert not errors, errors
    assert len({id(i.factory) for i in infos}) == 1


@pytest.mark.slow
def test_the_builtins_load_by_name_without_the_others(tmp_path):
    """``cv`` comes without the networks (and torch); ``lstm`` brings them (the grid's table is light)."""
    code = (
        "import sys\n"
        "from toolkit import create_predictor\n"
        "create_predictor('cv')\n"
        "print(sorted(m for m in ('torch', 'bayes.predictors') if m in sys.modules))\n"
        "create_predictor('lstm')\n"
        "print(sorted(m for m in ('torch', 'bayes.predictors') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["[]", "['bayes.predictors', 'torch']"]


# ----------------------------------------------------------------- capabilities
def test_a_plain_class_gets_the_documented_defaults(unique_name):
    class Plain:
        """Not derived from BasePredictor, declares no tags."""

        name = "plain"

        def fit(self, train, val=None):
            return self

        def predict(self, obs, horizon, *, seed=0):
            return Forecast(mean=np.repeat(obs.obs[:, -1:], horizon, axis=1))

    name = unique_name("plain")
    register_predictor(name)(Plain)
    info = get_predictor(name)
    assert info.capabilities == Capabilities() == Capabilities(probabilistic=True, stochastic=True, model_group=None)
    other = unique_name("plain")
    register_predictor(other, probabilistic=False, stochastic=False, model_group="g")(Plain)
    assert (get_predictor(other).probabilistic, get_predictor(other).stochastic,
            get_predictor(other).model_group) == (False, False, "g")


def test_a_bad_model_group_names_the_predictor(unique_name):
    class BadGroup(Budgeted):
        model_group = 3

    with pytest.raises(RegistryError, match="BadGroup.*model_group"):
        register_predictor(unique_name())(BadGroup)


def test_builtin_capabilities():
    infos = registered_predictors()
    assert not infos["cv"].stochastic and infos["cv"].model_group is None
    assert infos["kalman-cv"].stochastic and infos["gp-time"].stochastic
    for arch in ("lstm", "cnn", "cnn-lstm"):
        assert infos[arch].model_group == infos[f"{arch}-mc"].model_group == arch
        assert infos[arch].stochastic and infos[f"{arch}-mc"].stochastic
    composite = get_predictor("lstm-mc+conformal")
    assert (composite.probabilistic, composite.stochastic, composite.model_group) == (True, True, "lstm")
    assert get_predictor("kalman-cv+scale").model_group is None


def test_variant_names_take_only_their_parameters():
    det = create_predictor("lstm", overrides={"mc_samples": 5, "mc": True, "hidden_size": 8})
    assert det.mc is False and det.hidden_size == 8 and "mc_samples" not in det.get_params()
    with pytest.raises(ConfigError, match="mc_samples"):
        create_predictor("lstm", overrides={"mc_samples": 5}, strict=True)
    with pytest.raises(ConfigError, match="'mc'"):
        create_predictor("lstm-mc", overrides={"mc": False}, strict=True)
    mc = create_predictor("lstm-mc", overrides={"mc_samples": 5})
    assert mc.mc is True and mc.get_params()["mc_samples"] == 5
    assert type(mc) is type(det)
