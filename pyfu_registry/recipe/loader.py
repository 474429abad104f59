"""Load recipes: safe YAML, ``extends`` (deep merge of base recipes), ``--set`` overrides, schema check.

Recipes are data: ``yaml.safe_load`` only, and plugins are named, never imported by path.
``extends`` paths are relative to the recipe file; bases merge in order, then the recipe
itself; mappings merge key by key, any other value (lists included) replaces.
"""

from __future__ import annotations

import copy
import difflib
from pathlib import Path
from typing import Any, get_args

import yaml
from pydantic import BaseModel, ValidationError

from ..errors import Problem, RecipeError
from .origins import Origins
from .paths import format_path, parse_path
from .schema import Recipe, recipe_label


#: Recipes are small: a larger file is refused before it is read (a 30 MB one took 17 s and 1.2 GB).
MAX_RECIPE_BYTES = 1 << 20
#: Nesting deeper than this is no recipe (the schema's deepest path has six levels).
MAX_RECIPE_DEPTH = 32
#: Values a recipe may hold once its aliases are expanded (a full paper recipe has about 500): a
#: "billion laughs" alias bomb is refused while composing, before anything walks the expanded tree.
MAX_EXPANDED_NODES = 100_000


def _expanded_size(node: yaml.Node, memo: dict[int, int]) -> int:
    """How many values ``node`` stands for with every alias expanded (each distinct node counted once:
    linear in the file, however many times its aliases repeat it)."""
    known = memo.get(id(node))
    if known is not None:
        return known
    memo[id(node)] = 1  # a node reached again while it is being sized (a recursive alias)
    if isinstance(node, yaml.MappingNode):
        size = 1 + sum(_expanded_size(k, memo) + _expanded_size(v, memo) for k, v in node.value)
    elif isinstance(node, yaml.SequenceNode):
        size = 1 + sum(_expanded_size(item, memo) for item in node.value)
    else:
        size = 1
    memo[id(node)] = size
    return size


def _load_budgeted(text: str, path: Path) -> Any:
    """Compose the YAML, refuse it when its aliases expand beyond :data:`MAX_EXPANDED_NODES`, then construct."""
    loader = _UniqueKeyLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        size = _expanded_size(node, {})
        if size > MAX_EXPANDED_NODES:
            raise RecipeError(Problem("", f"{path}: its aliases expand to {size:,} values (at most "
                                          f"{MAX_EXPANDED_NODES:,}); no recipe is that large"), str(path))
        return loader.construct_document(node)
    finally:
        loader.dispose()


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a mapping key given twice, naming both lines."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # ``<<: *base`` keys may be overridden
                continue
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, (str, int, float, bool)):
                continue
            line = key_node.start_mark.line + 1
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (lines {seen[key]} and {line}); give each key once",
                    key_node.start_mark)
            seen[key] = line
        return super().construct_mapping(node, deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _UniqueKeyLoader.construct_mapping)


def _depth(value: Any) -> int:
    """Nesting depth of mappings and lists (iterative: a deep file must not exhaust the stack)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        node, level = stack.pop()
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        for child in children:
            if isinstance(child, (dict, list)):
                deepest = max(deepest, level + 1)
                if deepest > MAX_RECIPE_DEPTH:
                    return deepest
                stack.append((child, level + 1))
    return deepest


def read_yaml(path: Path) -> dict[str, Any]:
    """One YAML mapping from ``path``; errors name the file (and line).

    The file must be UTF-8 text of at most :data:`MAX_RECIPE_BYTES`, nested at most
    :data:`MAX_RECIPE_DEPTH` levels, with every mapping key given once.
    """
    def fail(message: str) -> RecipeError:
        return RecipeError(Problem("", message), str(path))

    try:
        size = path.stat().st_size
        if size > MAX_RECIPE_BYTES:
            raise fail(f"{path} is {size / 2**20:.1f} MiB; a recipe is at most {MAX_RECIPE_BYTES >> 20} MiB of YAML")
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise fail(f"cannot read recipe file {path}: {error.strerror or error}") from None
    except UnicodeDecodeError as error:
        line = path.read_bytes()[:error.start].count(b"\n") + 1
        raise fail(f"{path} is not UTF-8 text (byte {error.start}, line {line}): a recipe is a YAML text file") from None
    try:
        data = _load_budgeted(text, path)  # a SafeLoader subclass, aliases budgeted
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise fail(f"{path} is not valid YAML{where}: {getattr(error, 'problem', None) or error}") from None
    except RecursionError:
        raise fail(f"{path} is nested too deeply to be a recipe") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise fail(f"{path} must hold a mapping at the top level, not {type(data).__name__}")
    if _depth(data) > MAX_RECIPE_DEPTH:
        raise fail(f"{path} nests mappings or lists more than {MAX_RECIPE_DEPTH} levels deep; no recipe does")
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


def resolve_extends(path: Path, _chain: tuple[Path, ...] = (), origins: Origins | None = None) -> dict[str, Any]:
    """The recipe at ``path`` with its ``extends`` bases merged in (cycles are an error); each
    file's own keys are added to ``origins`` in the order they are applied."""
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
        if base_path.is_dir():
            raise RecipeError(Problem("extends", f"base recipe {base!r} is a folder ({base_path}), not a recipe "
                                                 "file"), str(path))
        if not base_path.exists():
            raise RecipeError(Problem("extends", f"base recipe {base!r} not found (looked for {base_path})"), str(path))
        merged = deep_merge(merged, resolve_extends(base_path, (*_chain, path), origins))
    merged = deep_merge(merged, data)
    if origins is not None:
        origins.add(str(path), data)
    merged["name"] = data.get("name", path.stem)  # a recipe's name is its own, never its base's
    return merged


def apply_override(data: dict[str, Any], assignment: str) -> list[str | int]:
    """Apply one ``key.path=value`` override in place (the value is parsed as YAML); returns the path."""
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
                raise RecipeError(Problem(tuple(parts[: depth + 1]), f"no list item {part} to override"))
            node = node[part]
            continue
        if not isinstance(node, dict):
            raise RecipeError(_not_a_mapping(node, parts, depth))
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
        raise RecipeError(_not_a_mapping(node, parts, len(parts) - 1))
    return parts


def _not_a_mapping(node: Any, parts: list[str | int], depth: int) -> Problem:
    """The problem of a ``--set`` path that steps by key into a list or a plain value."""
    where, part = tuple(parts[:depth]), parts[depth]
    if isinstance(node, list) and isinstance(part, str) and part.isdigit():
        fixed = format_path([*parts[:depth], int(part), *parts[depth + 1:]])
        return Problem(where, f"is a list: index it with brackets, --set '{fixed}=...'")
    return Problem(where, f"is {'a list' if isinstance(node, list) else 'not a mapping'}; cannot override "
                          f"{part!r} inside it")


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model an annotation holds (``X``, ``X | None``, ``list[X]``), if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _keys_at(model: type[BaseModel] | None, loc: tuple[str | int, ...]) -> list[str]:
    """The keys the schema allows at ``loc`` below ``model`` (empty where it cannot tell)."""
    for part in loc:
        if model is None:
            return []
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        model = _model_in(field.annotation) if field is not None else None
    return list(model.model_fields) if model is not None else []


def problems_from_validation(error: ValidationError, prefix: tuple[str | int, ...] = (),
                             model: type[BaseModel] | None = Recipe) -> list[Problem]:
    """pydantic errors as recipe problems with dotted paths; an unknown key of ``model`` (the
    model the error's locations start at) gets the closest allowed key as a suggestion."""
    problems = []
    for item in error.errors():
        loc = tuple(p for p in item["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "unknown key (not part of the recipe schema)"
            close = difflib.get_close_matches(str(loc[-1]), _keys_at(model, loc[:-1]), 1, 0.6) if loc else []
            if close:
                message += f"; did you mean {close[0]!r}?"
        elif "input" in item and item["type"] not in ("missing",) and not isinstance(item["input"], (dict, list)):
            message = f"{message} (got {item['input']!r})"
        problems.append(Problem((*prefix, *loc), message))
    return problems


def param_problems(error: ValidationError, params_model: type[BaseModel], prefix: tuple[str | int, ...] = ()
                   ) -> list[Problem]:
    """A plugin's parameter errors in plain words: an unknown key is an "unknown option" with the
    closest option suggested; no pydantic wording or URL."""
    problems = []
    for p in problems_from_validation(error, prefix=prefix, model=params_model):
        message = p.message.replace("unknown key (not part of the recipe schema)", "unknown option")
        problems.append(Problem(p.at, message, p.hint))
    return problems


def load_recipe_data(path: str | Path, overrides: list[str] | tuple[str, ...] = (),
                     origins: Origins | None = None) -> dict[str, Any]:
    """The merged raw recipe (``extends`` resolved, overrides applied), before schema checks;
    ``origins`` records which file or override wrote each key."""
    data = resolve_extends(Path(path), origins=origins)
    for assignment in overrides:
        try:
            parts = apply_override(data, assignment)
        except RecipeError as error:
            raise RecipeError(error.problems, str(path)) from None
        if origins is not None:
            origins.add_override(assignment, parts)
    return data


def load_recipe(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Recipe:
    """Load and schema-check a recipe; raises :class:`RecipeError` naming every bad path (and the
    base recipe or ``--set`` that wrote a bad value, where not the recipe's own file)."""
    origins = Origins()
    data = load_recipe_data(path, overrides, origins)
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as error:
        problems = origins.annotate(problems_from_validation(error), path)
        raise RecipeError(problems, recipe_label(path, data.get("name"))) from None
    recipe._source_path = str(path)
    recipe._origins = origins
    return recipe


def dump_recipe(recipe: Recipe) -> str:
    """The fully resolved recipe as YAML (defaults filled in)."""
    return yaml.safe_dump(recipe.model_dump(mode="json"), sort_keys=False)
