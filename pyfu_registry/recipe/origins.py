"""Where a merged recipe's values came from: the file (the recipe or one of its ``extends`` bases)
or the ``--set`` override that wrote each path last, so a bad value names the file that holds it."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import Problem, RecipePath


def _mentions(data: Any, path: RecipePath) -> bool:
    """Whether ``data`` (one layer's own mapping) writes ``path`` or a value that contains it."""
    node = data
    for part in path:
        if isinstance(node, dict):
            if part not in node:
                return False
            node = node[part]
        elif isinstance(node, list):
            if not isinstance(part, int) or part >= len(node):
                return False
            node = node[part]
        else:
            return True  # the layer wrote a plain value above the path
    return True


@dataclass
class Origins:
    """The layers of a merged recipe in the order they were applied (bases first, post-order;
    then the recipe's own file; then each ``--set``), each with the keys it wrote itself."""

    layers: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    def add(self, source: str, data: dict[str, Any]) -> None:
        self.layers.append((source, data))

    def add_override(self, assignment: str, parts: list[str | int]) -> None:
        """A ``--set`` that wrote ``parts``, as a layer of its own."""
        nested: Any = True
        for part in reversed(parts):
            nested = {part: nested}
        self.add(f"--set {assignment}", nested)

    def of(self, path: RecipePath) -> str | None:
        """The source that wrote ``path`` last (None where no layer wrote it: a default)."""
        for source, data in reversed(self.layers):
            if _mentions(data, path):
                return source
        return None

    def annotate(self, problems: list[Problem], top: str | Path) -> list[Problem]:
        """Each problem whose value was written by a base recipe or a ``--set`` says so."""
        top_source = str(Path(top).resolve()) if str(top) else ""
        annotated = []
        for problem in problems:
            source = self.of(problem.at) if isinstance(problem.at, tuple) and problem.at else None
            if source and source != top_source:
                where = source if source.startswith("--set") else f"base recipe {_shown(source)}"
                problem = replace(problem, message=f"{problem.message} (set in {where})")
            annotated.append(problem)
        return annotated


def _shown(source: str) -> str:
    """A file path relative to the working directory where it is below it."""
    try:
        return str(Path(source).relative_to(Path.cwd()))
    except ValueError:
        return source
