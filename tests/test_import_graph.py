"""The import graph of the project's packages: no circles, and the framework never names its plug-ins.

Every import is read from the source (``import``, ``from ... import``,
``importlib.import_module("...")`` with a literal name), at any depth,
including imports inside functions, so a circle hidden behind a
function-level import is found too. ``from package import submodule`` counts
as an import of the submodule. A package's ``__init__`` re-exporting its own
submodules is not a circle by itself; a submodule importing its package's
``__init__`` back is.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("toolkit", "baselines", "bayes")
PLUGIN_PACKAGES = ("baselines", "bayes")


def project_modules() -> dict[str, Path]:
    """Dotted module name to file, for every module of the project's packages."""
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imported_names(module: str, path: Path, known: set[str]) -> set[str]:
    """Project modules imported by one module, at any depth."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                targets.append(sub if sub in known else source)
        elif isinstance(node, ast.Call):
            func = node.func
            name = getattr(func, "attr", None) or getattr(func, "id", None)
            if name == "import_module" and node.args and isinstance(node.args[0], ast.Constant):
                if isinstance(node.args[0].value, str):
                    targets = [node.args[0].value]
        for target in targets:
            # an import of a.b.c also names a.b.c's closest project module
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != module:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    """Module to the project modules it imports."""
    modules = project_modules()
    known = set(modules)
    return {m: imported_names(m, p, known) for m, p in modules.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                group = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    group.append(member)
                    if member == node:
                        break
                if len(group) > 1:
                    out.append(sorted(group))
    return out


def test_the_graph_sees_function_level_imports(tmp_path: Path) -> None:
    """The reader finds imports inside functions and ``importlib.import_module`` calls (a known circle is caught)."""
    source = tmp_path / "mod.py"
    source.write_text(
        "def f():\n    from toolkit.runs import store\n    import importlib\n"
        "    importlib.import_module('toolkit.forecast')\n"
    )
    found = imported_names("toolkit.fake", source, {"toolkit.runs", "toolkit.runs.store", "toolkit.forecast"})
    assert found == {"toolkit.runs.store", "toolkit.forecast"}
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.slow
def test_no_import_circles() -> None:
    graph = import_graph()
    assert len(graph) > 30, "the project's modules were not found"
    found = circles(graph)
    assert not found, "import circles: " + "; ".join(" <-> ".join(c) for c in found)


@pytest.mark.slow
@pytest.mark.parametrize("plugin", PLUGIN_PACKAGES)
def test_toolkit_never_imports_the_builtin_predictor_packages(plugin: str) -> None:
    """Built-in predictors reach the toolkit through entry points, like any plug-in."""
    graph = import_graph()
    offenders = sorted(m for m, deps in graph.items() if m.startswith("toolkit")
                       and any(d == plugin or d.startswith(plugin + ".") for d in deps))
    assert not offenders, f"toolkit modules importing {plugin}: {offenders}"
    from toolkit.choices import PREDICTOR_SETS

    named = []
    for module, path in project_modules().items():
        if not module.startswith("toolkit"):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        # the name of a predictor set (--predictors baselines) is not a module name
        set_keys = {id(k) for node in ast.walk(tree) if isinstance(node, ast.AnnAssign)
                    and getattr(node.target, "id", None) == "PREDICTOR_SETS" and isinstance(node.value, ast.Dict)
                    for k in node.value.keys} if module == "toolkit.choices" else set()
        assert module != "toolkit.choices" or len(set_keys) == len(PREDICTOR_SETS)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and node.value == plugin and id(node) not in set_keys:
                named.append(f"{module}:{node.lineno}")
    assert not named, f"toolkit names the package {plugin!r} as a string (an import by name): {named}"


def _reached(graph: dict[str, set[str]], module: str) -> set[str]:
    """Every project module ``module`` imports, directly or through others."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        for dep in graph[todo.pop()]:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def _under(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


#: What the job runner must never reach: it is handed the function that runs a job and knows specs and results only.
SCORING_AND_ABOVE = ("toolkit.scoring", "toolkit.reporting", "toolkit.experiments",
                     "toolkit.results.aggregate", "toolkit.results.bootstrap", "toolkit.results.leaderboard",
                     "toolkit.results.step_rows")

#: Rooms along the pipeline, and what each must never import (directly or through another module).
ROOMS = {
    # the result type and its store sit just above job specifications
    "toolkit.results.result": SCORING_AND_ABOVE + ("toolkit.metrics", "toolkit.runs.runner", "toolkit.runs.execute"),
    "toolkit.results.store": SCORING_AND_ABOVE + ("toolkit.metrics", "toolkit.runs.runner", "toolkit.runs.execute"),
    # aggregation and leaderboard rows: parent side, never the worker's scoring or the printed forms
    "toolkit.results": ("toolkit.scoring", "toolkit.reporting", "toolkit.experiments", "toolkit.runs.runner"),
    # worker-side scoring never aggregates, reports or runs grids
    "toolkit.scoring": ("toolkit.results.aggregate", "toolkit.results.bootstrap", "toolkit.results.leaderboard",
                        "toolkit.reporting", "toolkit.experiments", "toolkit.runs.runner"),
    # printed forms, figures and reports read saved results (and the names of strata), never score or run
    "toolkit.reporting": ("toolkit.scoring.evaluate", "toolkit.scoring.job", "toolkit.runs.runner",
                          "toolkit.runs.execute", "toolkit.experiments"),
}


def test_the_runner_never_reaches_scoring_aggregation_or_reporting() -> None:
    """``toolkit.runs`` is a pure job runner: no scoring, metrics, aggregation or leaderboard, however indirect."""
    graph = import_graph()
    runner = sorted(m for m in graph if _under(m, ("toolkit.runs",)))
    assert "toolkit.runs.runner" in runner and "toolkit.runs.local" in runner
    reached = {m: sorted(d for d in _reached(graph, m) if _under(d, SCORING_AND_ABOVE)) for m in runner}
    assert not any(reached.values()), {m: d for m, d in reached.items() if d}
    # and it names no metric itself (the predictors floor may use them, e.g. for recalibration)
    direct = {m: sorted(d for d in graph[m] if _under(d, ("toolkit.metrics",))) for m in runner}
    assert not any(direct.values()), {m: d for m, d in direct.items() if d}


@pytest.mark.parametrize("room", sorted(ROOMS))
def test_each_room_imports_only_from_the_floors_below_it(room: str) -> None:
    graph = import_graph()
    members = sorted(m for m in graph if _under(m, (room,)))
    assert members, f"no module {room}"
    bad = {m: sorted(d for d in _reached(graph, m) if _under(d, ROOMS[room]) and not _under(d, (room,)))
           for m in members}
    assert not any(bad.values()), {m: d for m, d in bad.items() if d}
