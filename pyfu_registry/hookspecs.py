"""pluggy hook specifications: how a plugin module hands its plugin classes to the registry."""

from __future__ import annotations

import pluggy

PROJECT = "pyfu"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def pyfu_plugins() -> list[type]:
    """Return the plugin classes this module provides (subclasses of an interface kind).

    A module named by a ``pyfu.plugins`` entry point implements this hook, usually for one
    class: ``@hookimpl def pyfu_plugins(): return [MyBackbone]``.
    """
