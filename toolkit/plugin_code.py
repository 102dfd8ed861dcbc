"""The code a plug-in loads, file by file with a digest of each: what a job's key holds of its ``--plugin``.

A plug-in is a ``.py`` file or a module given by name (``--plugin
my_models``). Its code is

- its own file (a package: its ``__init__.py``);
- every *local* module it imports, found in its source and theirs, at any
  depth (``import a.b``, ``from a import b``, relative imports,
  ``importlib.import_module("literal")``, inside functions too);
- every local module that importing it loaded (recorded by
  :func:`toolkit.predictors.registry.load_plugin` through
  :func:`record_loaded`): an import by a computed name is found that way.

A module is local when its file lies outside the standard library and the
``site-packages`` folders and it is no module of the toolkit's own packages:
the code of an installed package is versioned by that package, the
toolkit's by the toolkit's version (both in every job key already).

What stays unseen by the key: a module imported only while a predictor
fits or predicts, by a name computed then, and files a plug-in reads that
are not modules (weights, tables); an edit of those needs ``--fresh``. A
job's record keeps the digests of all the local code it ran, those modules
included (:func:`ran_code`), so that a later run taking it from the store
says when that code changed since (:func:`changed_code`).

Finding a module never runs it: files are looked up on ``sys.path`` (and the
plug-in file's folder) with :class:`importlib.machinery.PathFinder`, or
taken from ``sys.modules`` when imported already.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.machinery
import site
import sys
import sysconfig
import threading
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

__all__ = ["plugin_code", "plugin_files", "record_loaded", "is_local_file", "code_identity", "ran_code",
           "changed_code"]

_LOCK = threading.Lock()
#: Plug-in (its resolved file or module name) -> local module files that importing it loaded.
_LOADED: dict[str, set[str]] = {}
#: Plug-in -> local module files loaded while its jobs ran in this process (kept in records, never in keys).
_RAN: dict[str, set[str]] = {}
#: sha256 of a file's bytes -> the module names its source imports (files are read anew each time, parsed once).
_IMPORTS: dict[str, tuple[str, ...]] = {}


def _plugin_id(spec: str) -> str:
    path = Path(spec)
    return str(path.resolve()) if spec.endswith(".py") or path.is_file() else spec


@lru_cache(maxsize=1)
def _installed_roots() -> tuple[Path, ...]:
    """The standard library's and the site-packages folders (of this environment and its base)."""
    roots: set[str] = set()
    for variables in ({}, {"base": sys.base_prefix, "platbase": sys.base_exec_prefix}):
        paths = sysconfig.get_paths(vars=variables) if variables else sysconfig.get_paths()
        roots.update(paths[k] for k in ("stdlib", "platstdlib", "purelib", "platlib") if k in paths)
    try:
        roots.update(site.getsitepackages())
    except AttributeError:  # some virtual environments' site module lacks it
        pass
    roots.add(site.getusersitepackages())
    return tuple(Path(r).resolve() for r in roots if r)


@lru_cache(maxsize=1)
def _own_packages() -> frozenset[str]:
    """Top-level packages of the toolkit's distribution (the toolkit's own code), ``toolkit`` at least."""
    own = __name__.split(".")[0]
    try:
        from importlib.metadata import packages_distributions

        by_package = packages_distributions()
    except Exception:  # noqa: BLE001 - broken metadata of some other package must not stop a run
        return frozenset({own})
    dists = set(by_package.get(own, ()))
    return frozenset({own} | {p for p, ds in by_package.items() if dists & set(ds)})


def is_local_file(path: str | Path, module: str = "") -> bool:
    """Whether the module file ``path`` (named ``module``) is a plug-in's own code (see the module docstring)."""
    if module and module.split(".")[0] in _own_packages():
        return False
    p = Path(path).resolve()
    if any(part in ("site-packages", "dist-packages") for part in p.parts):
        return False
    return not any(root == p or root in p.parents for root in _installed_roots())


def _local_files(modules: Iterable[str]) -> set[str]:
    files = set()
    for name in modules:
        file = getattr(sys.modules.get(name), "__file__", None)
        if isinstance(file, str) and file.endswith(".py") and is_local_file(file, name):
            files.add(str(Path(file).resolve()))
    return files


def record_loaded(spec: str, modules: Iterable[str]) -> None:
    """Remember the local module files that importing the plug-in ``spec`` loaded (names into ``sys.modules``)."""
    files = _local_files(modules)
    with _LOCK:
        _LOADED.setdefault(_plugin_id(spec), set()).update(files)


def _read(path: Path) -> tuple[str, tuple[str, ...]]:
    """The file's sha256 and the module names its source imports (relative ones as written, with dots)."""
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    with _LOCK:
        known = _IMPORTS.get(digest)
    if known is not None:
        return digest, known
    names: list[str] = []
    try:
        tree = ast.parse(data, filename=str(path))
    except (SyntaxError, ValueError):  # its digest still counts; the import fails with its own message
        tree = None
    for node in ast.walk(tree) if tree is not None else ():
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = "." * node.level + (node.module or "")
            names.append(source)
            names += [f"{source}.{alias.name}" if source.strip(".") else f"{source}{alias.name}"
                      for alias in node.names if alias.name != "*"]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            if (getattr(func, "attr", None) or getattr(func, "id", None)) in ("import_module", "__import__"):
                if isinstance(node.args[0].value, str):
                    names.append(node.args[0].value)
    imports = tuple(dict.fromkeys(names))
    with _LOCK:
        _IMPORTS[digest] = imports
    return digest, imports


def _absolute(name: str, module: str, is_package: bool) -> str:
    """``name`` as imported by ``module`` (a relative ``..x`` resolved against it)."""
    level = len(name) - len(name.lstrip("."))
    if not level:
        return name
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)] if level > 1 else base
    rest = name[level:]
    return ".".join([*base, rest] if rest else base)


def _find(name: str, extra: tuple[str, ...]) -> tuple[Path, bool] | None:
    """The file of module ``name`` (and whether it is a package), without running it; ``None``: not a file."""
    mod = sys.modules.get(name)
    file = getattr(mod, "__file__", None)
    if isinstance(file, str):
        return Path(file), hasattr(mod, "__path__")
    search: list[str] | None = [*sys.path, *extra]
    spec = None
    parts = name.split(".")
    for i in range(len(parts)):
        try:
            spec = importlib.machinery.PathFinder.find_spec(".".join(parts[: i + 1]), search)
        except (ImportError, ValueError, OSError):
            return None
        if spec is None:
            return None
        search = list(spec.submodule_search_locations or []) or None
        if search is None and i < len(parts) - 1:
            return None
    if spec is None or not spec.has_location or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin), spec.submodule_search_locations is not None


def plugin_files(spec: str) -> dict[str, str]:
    """The plug-in's code (see the module docstring): resolved file path -> sha256 of its bytes.

    ``{}`` for a module name that is not found as a local file (an installed
    package's module: versioned by its package).
    """
    path = Path(spec)
    extra: tuple[str, ...] = ()
    todo: list[tuple[Path, str, bool]] = []
    if spec.endswith(".py") or path.is_file():
        if not path.is_file():
            return {}
        extra = (str(path.resolve().parent),)  # its sibling modules, where the working folder finds them
        todo.append((path.resolve(), "", False))
    else:
        found = _find(spec, extra)
        if found is not None and is_local_file(found[0], spec):
            todo.append((found[0].resolve(), spec, found[1]))
    with _LOCK:
        loaded = sorted(_LOADED.get(_plugin_id(spec), ()))
    todo += [(Path(f), "", False) for f in loaded]
    out: dict[str, str] = {}
    while todo:
        file, module, is_package = todo.pop()
        if str(file) in out or not file.is_file():
            continue
        digest, names = _read(file)
        out[str(file)] = digest
        for name in names:
            if name.startswith(".") and not module:
                continue  # a relative import of a file loaded by path: it fails to import by itself
            target = _absolute(name, module, is_package)
            if not target or target.split(".")[0] in _own_packages():
                continue
            found = _find(target, extra)
            if found is not None and is_local_file(found[0], target):
                todo.append((found[0].resolve(), target, found[1]))
    return out


def plugin_code(specs: Iterable[str]) -> dict[str, dict[str, str]]:
    """:func:`plugin_files` of each plug-in: plug-in (as given) -> file -> sha256."""
    return {spec: plugin_files(spec) for spec in specs}


def code_identity(plugins: Iterable[str], code: dict[str, dict[str, str]] | None = None) -> list[str]:
    """What a job key holds of its plug-ins' code: ``<file name>:<digest>``, sorted (moving the files keeps keys).

    Parameters
    ----------
    plugins : iterable of str
    code : dict, optional
        Plug-in -> file -> sha256 as read when the jobs were planned
        (``JobSpec.plugin_code``); a plug-in it does not hold is read now.
    """
    out: set[str] = set()
    for spec in plugins:
        files = code[spec] if code and isinstance(code.get(spec), dict) else plugin_files(spec)
        out.update(f"{Path(f).name}:{str(d)[:16]}" for f, d in files.items())
    return sorted(out)


def ran_code(plugins: Iterable[str], planned: dict[str, dict[str, str]] | None,
             loaded: Iterable[str]) -> dict[str, str]:
    """The local code a job with ``plugins`` ran: file -> sha256.

    Parameters
    ----------
    plugins : iterable of str
    planned : dict, optional
        The digests its key holds (``JobSpec.plugin_code``: plug-in -> file -> sha256).
    loaded : iterable of str
        Names of the modules that entered ``sys.modules`` while it ran: the
        local ones are remembered for the plug-ins (later jobs of this
        process ran them too) and kept.
    """
    plugins = list(plugins)
    files = _local_files(loaded)
    with _LOCK:
        for spec in plugins:
            files |= _RAN.setdefault(_plugin_id(spec), set())
            _RAN[_plugin_id(spec)] |= files
    out: dict[str, str] = {}
    for code in (planned or {}).values():
        out.update(code if isinstance(code, dict) else {})
    for spec in plugins:
        out.update(plugin_files(spec))
    for file in sorted(files - set(out)):
        try:
            out[file] = _read(Path(file))[0]
        except OSError:
            continue
    return out


def changed_code(code: object) -> list[str]:
    """The files of ``code`` (file -> sha256, as :func:`ran_code` gives) whose bytes differ now, or are gone."""
    if not isinstance(code, dict):
        return []
    out = []
    for file, digest in code.items():
        try:
            now = _read(Path(str(file)))[0]
        except OSError:
            now = ""
        if now != digest:
            out.append(str(file))
    return sorted(out)
