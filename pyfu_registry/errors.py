"""Errors as values: a recipe path, a message and a hint, printed by the CLI and asserted by tests."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

from .recipe.paths import format_path

#: A place in a recipe as its keys and list indices: ``("model", "fusion", "levels", 0, "grid_stride")``.
RecipePath = tuple[Union[str, int], ...]


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a recipe or plugin, located by a recipe path (keys and indices), or by a
    label such as ``--set`` for what is not in the recipe; the path is formatted once, here."""

    at: RecipePath | str
    message: str
    hint: str = ""

    @property
    def path(self) -> str:
        """The location as users write it: ``model.fusion.levels[0].grid_stride``."""
        return self.at if isinstance(self.at, str) else format_path(self.at)

    def __str__(self) -> str:
        text = f"{self.path}: {self.message}" if self.path else self.message
        return f"{text}\n  hint: {self.hint}" if self.hint else text


class PyfuError(Exception):
    """Base of the errors the CLI reports as one clear message with exit status 2."""


class SpecError(PyfuError):
    """Raised by a plugin's static side when it cannot accept the given input spec."""


class RecipeError(PyfuError):
    """A recipe that cannot be loaded or validated; carries every problem found."""

    def __init__(self, problems: list[Problem] | Problem, source: str = "") -> None:
        self.problems = [problems] if isinstance(problems, Problem) else list(problems)
        self.source = source
        head = f"recipe {source}" if source else "recipe"
        lines = [f"{head} is invalid ({len(self.problems)} problem(s)):"]
        lines += [f"- {p}" for p in self.problems]
        super().__init__("\n".join(lines))


class PluginError(PyfuError):
    """A plugin that cannot be found, loaded or used; the message names the plugin."""


class DataError(PyfuError):
    """Bad input data; the message names the file at fault."""
