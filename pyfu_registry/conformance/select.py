"""Choosing plugins to check by name: one plugin (``pyfu check-plugin``) or a selection of
distributions and names (``pytest --pyfu-conformance=...``)."""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass

from ..errors import PluginError
from ..registry import DISABLE_ENV, BrokenPlugin, PluginInfo, Registry

ALL = "all"


def normalise_distribution(name: str) -> str:
    """PEP 503 form, so ``pyfu_example_plugins`` and ``pyfu-example-plugins`` match."""
    return re.sub(r"[-_.]+", "-", name).lower()


def find_plugin(registry: Registry, name: str, kind: str | None = None) -> PluginInfo:
    """The one plugin called ``name`` (or ``dist:name``), of ``kind`` when given.

    Raises :class:`PluginError` naming the plugin when none, or more than one, matches.
    """
    if kind:
        return registry.get(kind, name)
    found = registry.find(name)
    if len(found) == 1:
        return found[0]
    if found:
        kinds = sorted({i.kind for i in found})
        if len(kinds) == 1:
            return registry.get(kinds[0], name)  # raises the registry's conflict message
        listed = ", ".join(f"{i.kind} {i.qualified_name}" for i in found)
        raise PluginError(f"{name!r} names more than one plugin ({listed}); pick one with --kind")
    raise PluginError(_unknown(registry, name))


def _unknown(registry: Registry, name: str) -> str:
    dist, _, bare = name.rpartition(":")
    for info in registry.disabled:
        if info.name == bare and (not dist or info.distribution == dist):
            return f"plugin {name!r} ({info.kind} from {info.distribution}) is disabled (by {DISABLE_ENV} or --disable-plugin)"
    for broken in registry.broken:
        if broken.entry_point.split(" ")[0] == bare:
            return f"plugin {name!r} failed to load: {broken}"
    message = f"no plugin named {name!r}"
    names = registry.names()
    close = difflib.get_close_matches(bare, names, n=3, cutoff=0.5)
    if close:
        return message + f"; did you mean {' or '.join(repr(c) for c in close)}?"
    return message + (f"; registered: {', '.join(names)}" if names else "; no plugins are installed")


@dataclass(frozen=True)
class Selection:
    """The plugins a selection names, and the broken entry points of the distributions it names."""

    plugins: tuple[PluginInfo, ...]
    broken: tuple[BrokenPlugin, ...]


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
                raise PluginError(f"{_unknown(registry, token)}; nor is {token!r} an installed distribution with "
                                  f"pyfu plugins ({', '.join(distributions) or 'none'})")
        plugins.update(((i.kind, i.distribution, i.name), i) for i in matched)
    return Selection(tuple(plugins.values()), tuple(broken.values()))
