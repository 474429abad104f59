"""Load recipes: safe YAML, ``extends`` (deep merge of base recipes), ``--set`` overrides, schema check.

Recipes are data: ``yaml.safe_load`` only, and plugins are named, never imported by path.
``extends`` paths are relative to the recipe file; bases merge in order, then the recipe
itself; mappings merge key by key, any other value (lists included) replaces.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from ..errors import Problem, RecipeError
from .paths import format_path, parse_path
from .schema import Recipe


def read_yaml(path: Path) -> dict[str, Any]:
    """One YAML mapping from ``path``; errors name the file (and line)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise RecipeError(Problem("", f"cannot read recipe file {path}: {error.strerror or error}"), str(path)) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise RecipeError(Problem("", f"{path} is not valid YAML{where}: {getattr(error, 'problem', error)}"), str(path)) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise RecipeError(Problem("", f"{path} must hold a mapping at the top level, not {type(data).__name__}"), str(path))
    return data


def _names_another_plugin(base: Any, update: dict[str, Any]) -> bool:
    """A plugin reference (a mapping with ``name``) switching to another plugin: the base's
    ``params`` belong to the old plugin, so the reference is replaced, not merged."""
    return isinstance(base, dict) and "name" in update and "name" in base and update["name"] != base["name"]


def deep_merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """``update`` merged into a copy of ``base``: mappings recursively, other values replaced,
    and a plugin reference that names a different plugin replaced whole."""
    merged = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and not _names_another_plugin(merged[key], value):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def resolve_extends(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The recipe at ``path`` with its ``extends`` bases merged in (cycles are an error)."""
    path = path.resolve()
    if path in _chain:
        cycle = " -> ".join(str(p) for p in (*_chain, path))
        raise RecipeError(Problem("extends", f"recipes extend each other in a cycle: {cycle}"), str(_chain[0]))
    data = read_yaml(path)
    bases = data.pop("extends", None) or []
    if isinstance(bases, str):
        bases = [bases]
    if not isinstance(bases, list) or not all(isinstance(b, str) for b in bases):
        raise RecipeError(Problem("extends", "must be a recipe path or a list of recipe paths"), str(path))
    merged: dict[str, Any] = {}
    for base in bases:
        base_path = (path.parent / base)
        if not base_path.exists():
            raise RecipeError(Problem("extends", f"base recipe {base!r} not found (looked for {base_path})"), str(path))
        merged = deep_merge(merged, resolve_extends(base_path, (*_chain, path)))
    merged = deep_merge(merged, data)
    merged["name"] = data.get("name", path.stem)  # a recipe's name is its own, never its base's
    return merged


def apply_override(data: dict[str, Any], assignment: str) -> None:
    """Apply one ``key.path=value`` override in place; the value is parsed as YAML."""
    key, sep, raw = assignment.partition("=")
    if not sep or not key.strip():
        raise RecipeError(Problem("--set", f"{assignment!r} is not of the form key.path=value"))
    try:
        parts = parse_path(key.strip())
        value = yaml.safe_load(raw) if raw.strip() else None
    except (ValueError, yaml.YAMLError) as error:
        raise RecipeError(Problem(key, f"bad override {assignment!r}: {error}")) from None
    node: Any = data
    for depth, part in enumerate(parts[:-1]):
        nxt = parts[depth + 1]
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise RecipeError(Problem(format_path(parts[: depth + 1]), f"no list item {part} to override"))
            node = node[part]
            continue
        if not isinstance(node, dict):
            raise RecipeError(Problem(format_path(parts[:depth]), "is not a mapping; cannot override inside it"))
        if node.get(part) is None:
            node[part] = [] if isinstance(nxt, int) else {}
        node = node[part]
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise RecipeError(Problem(key, f"no list item {last} to override"))
        node[last] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise RecipeError(Problem(format_path(parts[:-1]), "is not a mapping; cannot override inside it"))


def problems_from_validation(error: ValidationError, prefix: tuple[str | int, ...] = ()) -> list[Problem]:
    """pydantic errors as recipe problems with dotted paths."""
    problems = []
    for item in error.errors():
        loc = tuple(p for p in item["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "unknown key (not part of the recipe schema)"
        elif "input" in item and item["type"] not in ("missing",) and not isinstance(item["input"], (dict, list)):
            message = f"{message} (got {item['input']!r})"
        problems.append(Problem(format_path((*prefix, *loc)), message))
    return problems


def load_recipe_data(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """The merged raw recipe (``extends`` resolved, overrides applied), before schema checks."""
    data = resolve_extends(Path(path))
    for assignment in overrides:
        try:
            apply_override(data, assignment)
        except RecipeError as error:
            raise RecipeError(error.problems, str(path)) from None
    return data


def load_recipe(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Recipe:
    """Load and schema-check a recipe; raises :class:`RecipeError` naming every bad path."""
    data = load_recipe_data(path, overrides)
    try:
        return Recipe.model_validate(data)
    except ValidationError as error:
        raise RecipeError(problems_from_validation(error), str(path)) from None


def dump_recipe(recipe: Recipe) -> str:
    """The fully resolved recipe as YAML (defaults filled in)."""
    return yaml.safe_dump(recipe.model_dump(mode="json"), sort_keys=False)
