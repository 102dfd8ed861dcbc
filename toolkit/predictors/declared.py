"""What the declared predictors are, read from their source without importing it.

Listing the predictors must not import torch (seconds) nor scikit-learn: the
names come from the entry-point metadata of the installed packages, and each
one's kind (probabilistic or not) and one-line description are read from the
syntax tree of the module it points at. This reads what the registry would
read after the import (the ``description=`` of a ``@register_predictor``
decorator, else a class's ``description`` or docstring, and its
``probabilistic`` attribute, following base classes of the same module; a
variant's ``description=`` and ``probabilistic=`` keywords, and its
``requires=``: a mapping, written out or a module-level name, also one
imported from another module); what cannot be read statically is left
unknown (``None`` / ``""``). Whether a required module is installed is
looked up (found, not imported), so a listing says what is missing.
"""

from __future__ import annotations

import ast
import importlib.machinery
import sys
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

from toolkit.predictors.base import missing_requirement
from toolkit.predictors.registry import ENTRY_POINT_GROUP, loaded_predictors

__all__ = ["DeclaredPredictor", "declared_predictors", "predictor_listing", "module_source_path"]


@dataclass(frozen=True)
class DeclaredPredictor:
    """An entry point of the predictor group, as read without importing it.

    Attributes
    ----------
    name : str
    target : str
        ``module:attribute`` of the entry point.
    probabilistic : bool or None
        ``None`` when it cannot be read from the source.
    description : str
    needs : str or None
        What it requires that is not installed (``"laplace-torch: pip install ..."``), else None.
    """

    name: str
    target: str
    probabilistic: bool | None
    description: str
    needs: str | None = None


def module_source_path(module: str) -> Path | None:
    """The source file of a module, found without executing it or its packages (``None`` when not found)."""
    parts = module.split(".")
    spec = None
    for finder in sys.meta_path:
        find = getattr(finder, "find_spec", None)
        if find is None:
            continue
        try:
            spec = find(parts[0], None)
        except (ImportError, ValueError, AttributeError):
            spec = None
        if spec is not None:
            break
    for part in parts[1:]:
        if spec is None or not spec.submodule_search_locations:
            return None
        spec = importlib.machinery.PathFinder.find_spec(f"{spec.name}.{part}", list(spec.submodule_search_locations))
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


def _constant(node: ast.AST | None):
    return node.value if isinstance(node, ast.Constant) else None


def _class_facts(tree: ast.Module, name: str, seen: frozenset[str] = frozenset()) -> tuple[bool | None, str]:
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    cls = classes.get(name)
    if cls is None or name in seen:
        return None, ""
    probabilistic, description = None, ""
    for deco in cls.decorator_list:  # @register_predictor("name", description=..., probabilistic=...)
        if isinstance(deco, ast.Call):
            keywords = {k.arg: _constant(k.value) for k in deco.keywords if k.arg}
            if isinstance(keywords.get("description"), str):
                description = keywords["description"].strip()
            if isinstance(keywords.get("probabilistic"), bool):
                probabilistic = keywords["probabilistic"]
    for stmt in cls.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name):
            if stmt.targets[0].id == "probabilistic" and isinstance(_constant(stmt.value), bool):
                probabilistic = _constant(stmt.value) if probabilistic is None else probabilistic
            if stmt.targets[0].id == "description" and isinstance(_constant(stmt.value), str):
                description = description or _constant(stmt.value).strip()
    if not description:
        doc = (ast.get_docstring(cls) or "").strip().splitlines()
        description = doc[0] if doc else ""
    if probabilistic is None:
        for base in cls.bases:
            if isinstance(base, ast.Name):
                probabilistic, _ = _class_facts(tree, base.id, seen | {name})
                if probabilistic is not None:
                    break
    return probabilistic, description


def _parse(module: str) -> ast.Module | None:
    path = module_source_path(module)
    try:
        return ast.parse(path.read_text(encoding="utf-8")) if path else None
    except (OSError, SyntaxError, UnicodeDecodeError):
        return None


def _mapping(tree: ast.Module, node: ast.AST | None, depth: int = 0) -> dict[str, str]:
    """A ``{str: str}`` written out, or a module-level name bound to one (here or imported from a module)."""
    if isinstance(node, ast.Dict):
        try:
            value = ast.literal_eval(node)
        except ValueError:
            return {}
        return {k: v for k, v in value.items() if isinstance(k, str) and isinstance(v, str)}
    if not isinstance(node, ast.Name) or depth > 2:
        return {}
    for stmt in tree.body:
        if (isinstance(stmt, ast.Assign) and any(isinstance(t, ast.Name) and t.id == node.id for t in stmt.targets)):
            return _mapping(tree, stmt.value, depth + 1)
        if isinstance(stmt, ast.ImportFrom) and stmt.module and stmt.level == 0:
            for alias in stmt.names:
                if (alias.asname or alias.name) == node.id:
                    other = _parse(stmt.module)
                    return _mapping(other, ast.Name(id=alias.name), depth + 1) if other is not None else {}
    return {}


def _class_requires(tree: ast.Module, name: str) -> dict[str, str]:
    for stmt in tree.body:
        if isinstance(stmt, ast.ClassDef) and stmt.name == name:
            for item in stmt.body:
                if (isinstance(item, ast.Assign) and len(item.targets) == 1 and isinstance(item.targets[0], ast.Name)
                        and item.targets[0].id == "requires"):
                    return _mapping(tree, item.value)
    return {}


def _requires(tree: ast.Module, attribute: str) -> dict[str, str]:
    """The ``requires`` of a class or of a variant (its ``requires=`` keyword, else its class's)."""
    for stmt in tree.body:
        if isinstance(stmt, ast.ClassDef) and stmt.name == attribute:
            return _class_requires(tree, attribute)
        if (isinstance(stmt, ast.Assign) and any(isinstance(t, ast.Name) and t.id == attribute for t in stmt.targets)
                and isinstance(stmt.value, ast.Call)):
            for k in stmt.value.keywords:
                if k.arg == "requires":
                    return _mapping(tree, k.value)
            args = stmt.value.args
            return _class_requires(tree, args[0].id) if args and isinstance(args[0], ast.Name) else {}
    return {}


def _facts(tree: ast.Module, attribute: str) -> tuple[bool | None, str]:
    for stmt in tree.body:
        if isinstance(stmt, ast.ClassDef) and stmt.name == attribute:
            return _class_facts(tree, attribute)
        if (isinstance(stmt, ast.Assign) and any(isinstance(t, ast.Name) and t.id == attribute for t in stmt.targets)
                and isinstance(stmt.value, ast.Call)):
            call = stmt.value
            keywords = {k.arg: _constant(k.value) for k in call.keywords if k.arg}
            probabilistic = keywords.get("probabilistic")
            description = keywords.get("description") or ""
            if call.args and isinstance(call.args[0], ast.Name):
                base_prob, base_text = _class_facts(tree, call.args[0].id)
                probabilistic = probabilistic if isinstance(probabilistic, bool) else base_prob
                description = description or base_text
            return (probabilistic if isinstance(probabilistic, bool) else None,
                    description.strip() if isinstance(description, str) else "")
    return None, ""


def declared_predictors(group: str = ENTRY_POINT_GROUP) -> dict[str, DeclaredPredictor]:
    """The entry points of ``group``, sorted by name, with what their source says (nothing is imported).

    Parameters
    ----------
    group : str
        The entry-point group (default :data:`toolkit.predictors.registry.ENTRY_POINT_GROUP`).
    """
    trees: dict[str, ast.Module | None] = {}
    out: dict[str, DeclaredPredictor] = {}
    for ep in entry_points(group=group):
        module, _, attribute = ep.value.partition(":")
        if module not in trees:
            trees[module] = _parse(module)
        tree = trees[module]
        probabilistic, description = _facts(tree, attribute.strip()) if tree is not None and attribute else (None, "")
        needs = missing_requirement(_requires(tree, attribute.strip())) if tree is not None and attribute else None
        out.setdefault(ep.name, DeclaredPredictor(ep.name, ep.value, probabilistic, description, needs))
    return dict(sorted(out.items()))


def predictor_listing() -> dict[str, DeclaredPredictor]:
    """Every predictor name with its kind and description, without importing any entry point.

    Predictors already registered in this process (plug-ins, entry points
    loaded earlier) are described by the registry; the other declared ones by
    their source (:func:`declared_predictors`). Recalibrated names
    (``<name>+scale``) are built on demand and not listed.
    """
    out = dict(declared_predictors())
    for name, info in loaded_predictors().items():
        out[name] = DeclaredPredictor(name, info.source, info.probabilistic, info.description, info.missing())
    return dict(sorted(out.items()))
