"""Study files: a base recipe, seeds, and named variants (a recipe, ``set`` values, or both).

A study file is safe YAML data, like a recipe; relative recipe paths resolve against the study
file's folder. Loading checks the file's schema *and* every variant's recipe, so a bad key fails
before anything trains, with an error naming the key (``variants.LF.recipe``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ..errors import Problem, PyfuError, RecipeError
from ..recipe.loader import apply_override, load_recipe_data, problems_from_validation, read_yaml
from ..recipe.schema import Recipe

#: Class pairs that look alike to the lidar and differ to the camera (colour, texture): the
#: per-class rows of the table.
CAMERA_CLASSES = ("road", "parking", "sidewalk", "other-ground", "car", "other-vehicle")


class StudyError(PyfuError):
    """A study file that cannot be loaded; carries every problem found, each with its key."""

    def __init__(self, problems: list[Problem], source: str) -> None:
        self.problems = list(problems)
        lines = [f"study {source} is invalid ({len(self.problems)} problem(s)):"]
        lines += [f"- {p}" for p in self.problems]
        super().__init__("\n".join(lines))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VariantSpec(_Strict):
    """One row of the table: a recipe (default: the study's base) and ``set`` values over it."""

    recipe: str | None = None
    set: dict[str, Any] = {}


class StudyFile(_Strict):
    """The schema of a study file."""

    name: str
    description: str = ""
    base: str | None = None
    seeds: list[int] = Field(default=[0], min_length=1)
    set: dict[str, Any] = {}
    variants: dict[str, VariantSpec] = Field(min_length=1)
    classes: list[str] = list(CAMERA_CLASSES)

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds repeat: {seeds}")
        out_of_range = [s for s in seeds if not 0 <= s < 2**32]
        if out_of_range:
            raise ValueError(f"seeds {out_of_range} are outside [0, 2**32) (what train.seed accepts)")
        return seeds


@dataclass(frozen=True)
class Variant:
    """A variant with its recipe file resolved and its overrides in the order they apply."""

    name: str
    recipe_path: Path
    overrides: tuple[str, ...]  # study set, variant set, command-line --set

    def recipe(self, seed: int, out_dir: Path) -> Recipe:
        """The variant's recipe for ``seed``, training into ``out_dir`` without progress bars."""
        from ..recipe.loader import load_recipe

        return load_recipe(self.recipe_path, [*self.overrides, f"train.seed={seed}", f"train.out_dir={out_dir}",
                                              "train.progress=false"])


@dataclass(frozen=True)
class Study:
    """A loaded study: its file, name, seeds, variants (table order) and per-class rows."""

    path: Path
    name: str
    description: str
    seeds: tuple[int, ...]
    variants: tuple[Variant, ...]
    classes: tuple[str, ...]


def assignments(values: dict[str, Any]) -> list[str]:
    """``{key: value}`` as ``key=value`` overrides (JSON is YAML, so values keep their types)."""
    return [f"{key}={json.dumps(value)}" for key, value in values.items()]


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]``; a clear error otherwise."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise PyfuError(f"--seeds {text!r}: give comma-separated integers, e.g. --seeds 0,1,2") from None
    if not seeds or len(set(seeds)) != len(seeds) or not all(0 <= s < 2**32 for s in seeds):
        raise PyfuError(f"--seeds {text!r}: give one or more distinct integers in [0, 2**32)")
    return seeds


def _located(problem: Problem, key: str, layers: list[tuple[str, list[str]]]) -> Problem:
    """A recipe problem named by the study key that set the value, when one did."""
    for layer, values in reversed(layers):
        for assignment in values:
            target = assignment.partition("=")[0].strip()
            if problem.path == target or problem.path.startswith((f"{target}.", f"{target}[")):
                return Problem(f"{layer}[{target}]" if layer != "--set" else f"--set {target}", problem.message,
                               problem.hint)
    return Problem(f"{key} (recipe {problem.path})" if problem.path else key, problem.message, problem.hint)


def _variant(path: Path, spec: StudyFile, name: str, variant: VariantSpec, cli_sets: list[str],
             problems: list[Problem]) -> Variant | None:
    """Resolve one variant and check its recipe (schema and overrides); problems name the key."""
    key = f"variants.{name}"
    if variant.recipe is None and spec.base is None:
        problems.append(Problem(key, "names no recipe and the study has no base",
                                "give the variant a recipe, or the study a base"))
        return None
    relative, where = (variant.recipe, f"{key}.recipe") if variant.recipe else (spec.base, "base")
    recipe_path = (path.parent / relative).resolve()
    if not recipe_path.is_file():
        problems.append(Problem(where, f"recipe {relative!r} not found (looked for {recipe_path})"))
        return None
    layers = [("set", assignments(spec.set)), (f"{key}.set", assignments(variant.set)), ("--set", cli_sets)]
    try:
        data = load_recipe_data(recipe_path)
    except RecipeError as error:
        problems += [Problem(f"{where} ({p.path})" if p.path else where, p.message, p.hint) for p in error.problems]
        return None
    for layer, values in layers:
        for assignment in values:
            try:
                apply_override(data, assignment)
            except RecipeError as error:
                problems += [Problem(f"{layer}.{p.path}" if layer != "--set" else f"--set {p.path}", p.message)
                             for p in error.problems]
                return None
    try:
        recipe = Recipe.model_validate(data)
    except ValidationError as error:
        problems += [_located(p, key, layers) for p in problems_from_validation(error)]
        return None
    try:
        from ..graph import validate_recipe

        validate_recipe(recipe)
    except RecipeError as error:
        problems += [_located(p, key, layers) for p in error.problems]
        return None
    overrides = tuple(a for _, values in layers for a in values)
    return Variant(name, recipe_path, overrides)


def load_study(path: str | Path, *, seeds: list[int] | None = None, sets: list[str] | tuple[str, ...] = ()) -> Study:
    """Load and check a study file; ``seeds`` replaces its seeds, ``sets`` apply to every variant last."""
    path = Path(path)
    try:
        data = read_yaml(path)
    except RecipeError as error:  # the same safe-YAML reader as recipes; say "study", not "recipe"
        raise StudyError(error.problems, str(path)) from None
    try:
        spec = StudyFile.model_validate(data)
    except ValidationError as error:
        problems = [Problem(p.path, p.message.replace("recipe schema", "study file schema"), p.hint)
                    for p in problems_from_validation(error)]
        raise StudyError(problems, str(path)) from None
    problems: list[Problem] = []
    variants = [_variant(path, spec, name, v, list(sets), problems) for name, v in spec.variants.items()]
    if problems:
        raise StudyError(problems, str(path))
    return Study(path=path, name=spec.name, description=spec.description, seeds=tuple(seeds or spec.seeds),
                 variants=tuple(v for v in variants if v is not None), classes=tuple(spec.classes))
