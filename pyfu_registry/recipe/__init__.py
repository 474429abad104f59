"""Recipes: the schema, loading with ``extends`` and ``--set`` overrides, and errors with paths.

The public names load on first use, so that :mod:`.section` (the base of every recipe
section, imported by the data and train configs) can be imported without the loader.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {"dump_recipe": "loader", "load_recipe": "loader", "load_recipe_data": "loader", "Recipe": "schema"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value
