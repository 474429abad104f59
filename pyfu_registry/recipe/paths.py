"""Recipe paths: ``model.fusion.levels[1].block`` from pydantic locations, and back to keys."""

from __future__ import annotations

import re
from collections.abc import Iterable

_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def format_path(parts: Iterable[str | int]) -> str:
    """``('model', 'levels', 1, 'block')`` -> ``model.levels[1].block``."""
    text = ""
    for part in parts:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else str(part)
    return text


def parse_path(path: str) -> list[str | int]:
    """``model.levels[1].block`` -> ``['model', 'levels', 1, 'block']`` (raises ValueError)."""
    parts: list[str | int] = []
    position = 0
    for match in _PART.finditer(path):
        gap = path[position:match.start()]
        if gap not in ("", "."):
            raise ValueError(f"malformed key path {path!r}")
        parts.append(int(match.group(2)) if match.group(2) is not None else match.group(1))
        position = match.end()
    if not parts or position != len(path):
        raise ValueError(f"malformed key path {path!r}")
    return parts
