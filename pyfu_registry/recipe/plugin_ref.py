"""A recipe's reference to a registered plugin: its name (never an import path) and parameters.

Its own module so that the data and train configs can name plugins (``train.loggers``)
without importing the whole recipe schema.
"""

from __future__ import annotations

from typing import Any

from pydantic import field_validator

from .section import Section


class PluginRef(Section):
    """A registered plugin by name (or ``dist:name``) and its parameters."""

    name: str
    params: dict[str, Any] = {}

    @field_validator("name")
    @classmethod
    def _no_import_paths(cls, value: str) -> str:
        dist, _, bare = value.rpartition(":")
        if not bare.isidentifier() or any(c in dist for c in "/:\\ "):
            raise ValueError(f"{value!r} is not a plugin name (name or dist:name): recipes name registered "
                             "plugins, never import paths")
        return value
