"""Job keys cover the code a plug-in loads: its file or module, and the local modules it imports.

The break: with ``--plugin some_module`` (a module name), or a ``.py``
plug-in importing a helper module, an edit of that module left the job key
as it was, so the next run served the old row from the store.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from toolkit.runs.jobs import JobSpec, job_key

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = '''
import numpy as np
from toolkit import BasePredictor, Forecast, register_predictor
{imports}

@register_predictor("{name}", description="constant velocity shifted by the helper's offset")
class Shifted(BasePredictor):
    def _fit(self, train, val):
        pass

    def _predict(self, obs, horizon, seed):
        v = obs.obs[:, -1] - obs.obs[:, -2]
        mean = obs.obs[:, -1][:, None] + v[:, None] * np.arange(1, horizon + 1)[None, :, None] + {offset}
        return Forecast(mean=mean)
'''


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


def plugin_files(spec: str) -> dict[str, str]:
    from toolkit.plugin_code import plugin_files

    return plugin_files(spec)


def _key(plugin: str) -> str:
    return job_key(JobSpec(dataset="eth", protocol="within", predictor="shifted", plugins=(plugin,)))


def test_a_plugin_files_key_changes_with_the_helper_it_imports(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    plugin = _write(tmp_path / "shift_plugin.py", PLUGIN.format(imports="from shift_helper import OFFSET",
                                                                 name="shifted", offset="OFFSET"))
    helper = _write(tmp_path / "shift_helper.py", "OFFSET = 0.0\n")
    before = _key(str(plugin))
    assert set(plugin_files(str(plugin))) == {str(plugin.resolve()), str(helper.resolve())}
    assert _key(str(plugin)) == before  # stable while nothing changes
    _write(helper, "OFFSET = 3.0\n")
    assert _key(str(plugin)) != before


def test_a_module_given_by_name_is_keyed_by_its_code_and_its_package_imports(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    _write(tmp_path / "shiftpkg" / "__init__.py", "from .models import *\n")
    models = _write(tmp_path / "shiftpkg" / "models.py", "from . import offsets\nimport shiftpkg.util\n")
    offsets = _write(tmp_path / "shiftpkg" / "offsets.py", "OFFSET = 0.0\n")
    util = _write(tmp_path / "shiftpkg" / "util.py", "import numpy\nimport json\n")
    files = set(plugin_files("shiftpkg"))
    assert {str(p.resolve()) for p in (models, offsets, util)} <= files
    assert not any("numpy" in f or f.endswith("json/__init__.py") for f in files)  # installed code: its version
    keys = [_key("shiftpkg")]
    for path, text in ((offsets, "OFFSET = 1.0\n"), (util, "import numpy\n"), (models, "from . import offsets\n")):
        _write(path, text)
        keys.append(_key("shiftpkg"))
    assert len(set(keys)) == len(keys)  # each edit, a new key


def test_a_module_imported_by_a_computed_name_while_loading_enters_the_key(tmp_path, monkeypatch):
    from toolkit.predictors.registry import load_plugin, unregister_predictor

    monkeypatch.syspath_prepend(str(tmp_path))
    hidden = _write(tmp_path / "shift_hidden_helper.py", "OFFSET = 0.0\n")
    plugin = _write(tmp_path / "shift_dynamic.py", PLUGIN.format(
        imports="import importlib\nOFFSET = importlib.import_module('shift_hidden' + '_helper').OFFSET",
        name="shifted-dynamic", offset="OFFSET"))
    load_plugin(str(plugin))
    try:
        assert str(hidden.resolve()) in plugin_files(str(plugin))
        before = _key(str(plugin))
        _write(hidden, "OFFSET = 2.0\n")
        assert _key(str(plugin)) != before
    finally:
        unregister_predictor("shifted-dynamic")


def test_the_toolkit_and_installed_packages_are_not_plugin_code():
    import json

    import toolkit.windows
    from toolkit.plugin_code import is_local_file

    assert not is_local_file(np.__file__, "numpy") and not is_local_file(json.__file__, "json")
    assert not is_local_file(toolkit.windows.__file__, "toolkit.windows")


def test_planned_jobs_carry_the_code_digests_so_every_process_keys_them_alike(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    plugin = _write(tmp_path / "shift_planned.py", PLUGIN.format(imports="from shift_helper2 import OFFSET",
                                                                 name="shifted", offset="OFFSET"))
    helper = _write(tmp_path / "shift_helper2.py", "OFFSET = 0.0\n")
    code = {str(plugin): plugin_files(str(plugin))}
    spec = JobSpec(dataset="eth", protocol="within", predictor="shifted", plugins=(str(plugin),), plugin_code=code)
    planned = job_key(spec)
    assert job_key(JobSpec.from_dict(spec.to_dict())) == planned  # as a worker sees it
    _write(helper, "OFFSET = 1.0\n")  # edited while the run goes on: the planned key holds
    assert job_key(JobSpec.from_dict(spec.to_dict())) == planned != _key(str(plugin))
    other = _write(tmp_path / "elsewhere" / "shift_planned.py", plugin.read_text() + "# edited\n")
    moved = JobSpec.from_dict({**spec.to_dict(), "plugins": [str(other)]})  # a plug-in it holds no code of
    assert job_key(moved) != planned


def _tracks(path: Path) -> Path:
    rng = np.random.default_rng(0)
    lines = ["frame,agent_id,x,y"]
    for a in range(5):
        p, v = rng.uniform(-5, 5, 2), rng.uniform(-1, 1, 2)
        lines += [f"{t * 10},{a + 1},{p[0] + v[0] * 0.4 * t:.3f},{p[1] + v[1] * 0.4 * t:.3f}" for t in range(120)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.slow
@pytest.mark.parametrize("given", ["file", "module"])
def test_editing_a_plugins_helper_recomputes_its_row(given, tmp_path):
    import csv

    work = tmp_path / "work"
    _write(work / "shift_models.py", PLUGIN.format(imports="from shift_offsets import OFFSET", name="shifted",
                                                   offset="OFFSET"))
    helper = _write(work / "shift_offsets.py", "OFFSET = 0.0\n")
    data = _tracks(tmp_path / "tracks.csv")
    out = tmp_path / "lb.csv"
    plugin = "shift_models.py" if given == "file" else "shift_models"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(work)]), "TRAJ_QUIET": "1"}

    def run() -> tuple[float, str]:
        res = subprocess.run([sys.executable, str(ROOT / "cli.py"), "compare", "--plugin", plugin, "--datasets",
                              str(data), "--fps", "25", "--predictors", "shifted", "--out", str(out),
                              "--backend", "inline", "--bootstrap", "0", "--quiet"],
                             cwd=work, capture_output=True, text=True, env=env, timeout=300)
        assert res.returncode == 0, res.stderr + res.stdout
        with open(out, newline="") as fh:
            row = next(r for r in csv.DictReader(fh) if r["dataset"] == "tracks")
        return float(row["ade"]), res.stdout + res.stderr

    ade, said = run()
    assert ade < 0.1 and "1 job(s) computed" in said
    _write(helper, "OFFSET = 5.0\n")
    edited, said = run()
    assert edited > 5.0 and "1 job(s) computed, 0 taken from the results store" in said
    again, said = run()
    assert again == edited and "0 job(s) computed, 1 taken from the results store" in said


LATE = PLUGIN.replace("    def _fit(self, train, val):\n        pass\n", """    def _fit(self, train, val):
        import importlib
        self.offset_ = importlib.import_module("shift_" + "late").OFFSET  # a name no key can see
""")


def test_a_row_from_the_store_under_changed_plugin_code_is_said(tmp_path, monkeypatch):
    from toolkit.predictors.registry import unregister_predictor

    monkeypatch.syspath_prepend(str(tmp_path))
    plugin = _write(tmp_path / "shift_late_plugin.py", LATE.format(imports="", name="shifted-late",
                                                                   offset="self.offset_"))
    helper = _write(tmp_path / "shift_late.py", "OFFSET = 0.0\n")
    monkeypatch.setitem(sys.modules, "shift_late", None)  # popped again at the end
    del sys.modules["shift_late"]
    data = _tracks(tmp_path / "tracks.csv")
    args = ["compare", "--plugin", str(plugin), "--datasets", str(data), "--fps", "25", "--predictors",
            "shifted-late", "--out", str(tmp_path / "lb.csv"), "--backend", "inline", "--bootstrap", "0", "--quiet"]

    from typer.testing import CliRunner

    import cli

    try:
        first = CliRunner().invoke(cli.app, args)
        assert first.exit_code == 0, first.output
        again = CliRunner().invoke(cli.app, args)
        assert "1 taken from the results store" in again.output and "note:" not in again.output  # unchanged
        _write(helper, "OFFSET = 5.0\n")
        stale = CliRunner().invoke(cli.app, args)
        assert stale.exit_code == 0, stale.output
        assert "1 taken from the results store" in stale.output
        note = next(line for line in stale.output.splitlines() if line.startswith("note:"))
        assert "shift_late.py" in note and "changed" in note and "--fresh" in note and "shifted-late" in note
    finally:
        unregister_predictor("shifted-late")
