"""Choosing plugins to check by name: one plugin (``pyfu check-plugin``) or a selection of
distributions and names (``pytest --pyfu-conformance=...``)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import PluginError
from ..registry import PROJECT_DISTRIBUTION, BrokenPlugin, PluginInfo, Registry

ALL = "all"


def normalise_distribution(name: str) -> str:
    """PEP 503 form, so ``pyfu_example_plugins`` and ``pyfu-example-plugins`` match."""
    return re.sub(r"[-_.]+", "-", name).lower()


@dataclass(frozen=True)
class Selection:
    """The plugins a selection names, and the broken entry points of the distributions it names."""

    plugins: tuple[PluginInfo, ...]
    broken: tuple[BrokenPlugin, ...]
    #: Selected plugins whose (kind, name) another distribution registers too, with how to name them.
    name_conflicts: tuple[tuple[PluginInfo, str], ...] = ()


def select_plugins(registry: Registry, selection: str) -> Selection:
    """Resolve ``all``, or comma-separated distribution names, plugin names and ``dist:name``.

    A distribution selects all of its plugins and reports its broken entry points, so an
    author sees an import error as a failure rather than a plugin that silently is not there.
    Raises :class:`PluginError` for a token that matches nothing.
    """
    tokens = [t.strip() for t in selection.split(",") if t.strip()]
    if not tokens:
        raise PluginError("empty plugin selection; give 'all', distribution names, plugin names or dist:name")
    plugins: dict[tuple[str, str, str], PluginInfo] = {}
    broken: dict[str, BrokenPlugin] = {}
    for token in tokens:
        if token == ALL:
            matched = registry.all()
            broken.update((str(b), b) for b in registry.broken)
        else:
            wanted = normalise_distribution(token)
            matched = [i for i in registry.all() if normalise_distribution(i.distribution) == wanted]
            dist_broken = [b for b in registry.broken if normalise_distribution(b.distribution) == wanted]
            broken.update((str(b), b) for b in dist_broken)
            if not matched:
                matched = registry.find(token)
            if not matched and not dist_broken:
                distributions = sorted({i.distribution for i in registry.all()} | {b.distribution for b in registry.broken})
                raise PluginError(f"{registry.unknown_message(token)}; nor is {token!r} an installed distribution with "
                                  f"pyfu plugins ({', '.join(distributions) or 'none'})")
        plugins.update(((i.kind, i.distribution, i.name), i) for i in matched)
    # the project's own plugins keep their names by policy: a conflict is the other plugin's to fix
    conflicts = tuple((i, note) for i in plugins.values()
                      if i.distribution != PROJECT_DISTRIBUTION and (note := registry.conflict_note(i)))
    return Selection(tuple(plugins.values()), tuple(broken.values()), conflicts)
