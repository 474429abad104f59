"""Plugin discovery through the ``pyfu.plugins`` entry-point group, on pluggy.

Every plugin, built-in or third-party, arrives the same way: an installed distribution
declares an entry point naming either a module that implements the ``pyfu_plugins`` hook
(:mod:`pyfu_registry.hookspecs`) and returns plugin classes, or one plugin class itself
(``pkg.module:Class``). A module that fails to import,
a class that breaks the interface or targets another API version is recorded as broken and
the rest still load; two distributions registering one ``(kind, name)`` are a conflict that
a qualified name ``dist:name`` resolves, except that a built-in plugin (of
:data:`PROJECT_DISTRIBUTION`) keeps its bare name and only the other one needs its
qualified name (it is *shadowed*); names listed in ``PYFU_DISABLE_PLUGINS`` (or the
CLI's ``--disable-plugin``) are skipped: a plugin name skips that plugin, an entry-point name
disables every plugin of that entry point and ignores its load failures (so a broken one can
be switched off), and a
name that matches neither is an error with the closest names.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import metadata
from types import ModuleType

import pluggy
from pydantic import ValidationError

from . import hookspecs
from .errors import PluginError
from .interfaces import KIND_BASES, KINDS, PLUGIN_API_VERSION, Plugin, PluginParams
from .kinds import DISABLE_ENV

ENTRY_POINT_GROUP = "pyfu.plugins"
#: The project's own distribution: its plugins keep their bare names when another distribution
#: registers the same ``(kind, name)``, so shipped recipes stay valid whatever else is installed.
PROJECT_DISTRIBUTION = "pyfu-registry"


@dataclass(frozen=True)
class PluginInfo:
    """A loaded plugin with its provenance."""

    kind: str
    name: str
    plugin: Plugin
    distribution: str
    version: str
    module: str

    @property
    def qualified_name(self) -> str:
        return f"{self.distribution}:{self.name}"

    @property
    def summary(self) -> str:
        return self.plugin.summary


@dataclass(frozen=True)
class BrokenPlugin:
    """An entry point or plugin class that could not be used, and why (``plugin``: the plugin's
    name when the class itself is known, so that a recipe naming it is told why)."""

    entry_point: str
    distribution: str
    version: str
    error: str
    plugin: str = ""

    def __str__(self) -> str:
        return f"{self.entry_point} (from {self.distribution} {self.version}): {self.error}"


@dataclass(frozen=True)
class Source:
    """Where a plugin module came from: its distribution and entry point."""

    entry_point: str
    distribution: str
    version: str


def disabled_from_env() -> frozenset[str]:
    """Plugin names (or ``dist:name``) listed in ``PYFU_DISABLE_PLUGINS``, comma-separated."""
    return frozenset(n.strip() for n in os.environ.get(DISABLE_ENV, "").split(",") if n.strip())


@dataclass
class Registry:
    """Loaded plugins by ``(kind, name)``, with the broken, disabled and conflicting ones."""

    disabled_names: frozenset[str] = frozenset()
    plugins: dict[tuple[str, str], list[PluginInfo]] = field(default_factory=dict)
    broken: list[BrokenPlugin] = field(default_factory=list)
    disabled: list[PluginInfo] = field(default_factory=list)
    #: Failures of entry points named in the disabled set (so a broken one can be switched off):
    #: not broken, and every plugin such an entry point registers is disabled.
    disabled_entry_points: list[BrokenPlugin] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._manager = pluggy.PluginManager(hookspecs.PROJECT)
        self._manager.add_hookspecs(hookspecs)
        self._sources: dict[str, Source] = {}
        self._disabling = False  # while loading an entry point named in the disabled set

    # -- loading ---------------------------------------------------------------
    @classmethod
    def discover(cls, disabled: Iterable[str] | None = None) -> Registry:
        """Load every ``pyfu.plugins`` entry point of the installed distributions."""
        registry = cls(frozenset(disabled) if disabled is not None else disabled_from_env())
        for entry_point in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            registry.load_entry_point(entry_point)
        return registry

    def load_entry_point(self, entry_point: metadata.EntryPoint) -> None:
        """Import one entry point's module and register its plugins; failures are recorded."""
        dist = entry_point.dist
        source = Source(
            entry_point=f"{entry_point.name} = {entry_point.value}",
            distribution=dist.metadata["Name"] if dist else "unknown",
            version=dist.version if dist else "unknown",
        )
        disabled = bool({entry_point.name, f"{source.distribution}:{entry_point.name}"} & self.disabled_names)
        broken_before = len(self.broken)
        self._disabling = disabled
        try:
            self._load(entry_point, source)
        finally:
            self._disabling = False
        if disabled:  # a disabled entry point's failures are recorded, but it is not broken
            self.disabled_entry_points += self.broken[broken_before:]
            del self.broken[broken_before:]

    def _load(self, entry_point: metadata.EntryPoint, source: Source) -> None:
        try:
            loaded = entry_point.load()
        except Exception as error:  # noqa: BLE001 - isolation: one broken plugin must not stop the rest
            self.broken.append(BrokenPlugin(source.entry_point, source.distribution, source.version,
                                            f"import failed: {type(error).__name__}: {error}"))
            return
        if isinstance(loaded, type):  # ``name = "pkg.module:Class"``: the plugin class itself
            self.register_class(loaded, source)
        elif isinstance(loaded, ModuleType):
            self.register_module(loaded, source)
        else:
            self.broken.append(BrokenPlugin(source.entry_point, source.distribution, source.version,
                                            f"names {type(loaded).__name__} {loaded!r}, neither a module with the "
                                            "pyfu_plugins hook nor a plugin class"))

    def register_class(self, plugin_class: type, source: Source) -> None:
        """Register one plugin class that an entry point names directly under ``source``."""
        self._sources[f"{source.distribution}:{source.entry_point}"] = source
        self._add_class(plugin_class, source, plugin_class.__module__)

    def register_module(self, module: ModuleType | object, source: Source) -> None:
        """Register a module implementing the ``pyfu_plugins`` hook under ``source``."""
        plugin_name = f"{source.distribution}:{source.entry_point}"
        if self._manager.is_registered(module) or self._manager.has_plugin(plugin_name):
            return
        try:
            self._manager.register(module, name=plugin_name)
        except Exception as error:  # noqa: BLE001 - pluggy validates the hook implementation
            self.broken.append(BrokenPlugin(source.entry_point, source.distribution, source.version,
                                            f"invalid hook implementation: {error}"))
            return
        self._sources[plugin_name] = source
        impls = [i for i in self._manager.hook.pyfu_plugins.get_hookimpls() if i.plugin_name == plugin_name]
        if not impls:
            self.broken.append(BrokenPlugin(source.entry_point, source.distribution, source.version,
                                            "module does not implement the pyfu_plugins hook"))
            return
        for impl in impls:
            try:
                classes = list(impl.function())
            except Exception as error:  # noqa: BLE001
                self.broken.append(BrokenPlugin(source.entry_point, source.distribution, source.version,
                                                f"pyfu_plugins() raised {type(error).__name__}: {error}"))
                continue
            for plugin_class in classes:
                self._add_class(plugin_class, source, getattr(module, "__name__", str(module)))

    def _add_class(self, plugin_class: type, source: Source, module_name: str) -> None:
        problem = interface_problem(plugin_class) or defaults_problem(plugin_class)
        if problem:
            label = f"{source.entry_point} [{getattr(plugin_class, '__name__', plugin_class)}]"
            name = getattr(plugin_class, "name", "")
            self.broken.append(BrokenPlugin(label, source.distribution, source.version, problem,
                                            name if isinstance(name, str) else ""))
            return
        info = PluginInfo(plugin_class.kind, plugin_class.name, plugin_class(), source.distribution,
                          source.version, module_name)
        if self._disabling or {info.name, info.qualified_name} & self.disabled_names:
            self.disabled.append(info)
            return
        self.plugins.setdefault((info.kind, info.name), []).append(info)

    # -- queries ---------------------------------------------------------------
    def get(self, kind: str, name: str) -> PluginInfo:
        """The plugin registered as ``(kind, name)``; ``name`` may be qualified as ``dist:name``."""
        if kind not in KINDS:
            raise PluginError(f"unknown plugin kind {kind!r}; kinds are {', '.join(KINDS)}")
        dist, _, bare = name.rpartition(":")
        candidates = self.plugins.get((kind, bare), [])
        if dist:
            candidates = [c for c in candidates if c.distribution == dist]
        if len(candidates) == 1:
            return candidates[0]
        owner = self.bare_owner(kind, bare) if not dist else None
        if owner is not None:
            return owner
        if len(candidates) > 1:
            both = " and ".join(f"{c.qualified_name} ({c.module})" for c in candidates)
            raise PluginError(f"{kind} {bare!r} is registered by more than one distribution: {both}; "
                              f"pick one with a qualified name, e.g. {candidates[0].qualified_name!r}")
        raise PluginError(self.unknown_message(name, kind))

    def lookup(self, name: str, kind: str | None = None) -> PluginInfo:
        """The one plugin called ``name`` (or ``dist:name``) of any kind, or of ``kind`` when given.

        Raises :class:`PluginError` naming the plugin when none, or more than one, matches.
        """
        if kind:
            return self.get(kind, name)
        found = self.find(name)
        if len(found) == 1:
            return found[0]
        if found:
            kinds = sorted({i.kind for i in found})
            if len(kinds) == 1:
                return self.get(kinds[0], name)  # raises the conflict message naming both
            listed = ", ".join(f"{i.kind} {i.qualified_name}" for i in found)
            raise PluginError(f"{name!r} names more than one plugin ({listed}); pick one with --kind")
        raise PluginError(self.unknown_message(name))

    def unknown_message(self, name: str, kind: str | None = None) -> str:
        """Why ``name`` is not available: disabled, failed to load, or unknown (with close names)."""
        dist, _, bare = name.rpartition(":")
        what = kind or "plugin"
        for info in self.disabled:
            if info.name == bare and (kind is None or info.kind == kind) and (not dist or info.distribution == dist):
                return f"{what} {name!r} ({info.kind} from {info.distribution}) is disabled (by {DISABLE_ENV} or --disable-plugin)"
        for broken in self.broken:
            if bare in (broken.entry_point.split(" ")[0], broken.plugin):
                return f"{what} {name!r} failed to load: {broken}"
        names = self.names(kind)
        message = f"no {what} named {name!r}"
        close = difflib.get_close_matches(bare, names, n=3, cutoff=0.5)
        if close:
            return message + f"; did you mean {' or '.join(repr(c) for c in close)}?"
        if names:
            return message + f"; registered: {', '.join(names)}"
        return message + (f"; no {kind} plugin is installed" if kind else "; no plugins are installed")

    def names(self, kind: str | None = None) -> list[str]:
        """Registered plugin names of ``kind`` (all kinds when None), sorted."""
        return sorted({n for (k, n) in self.plugins if kind is None or k == kind})

    def all(self, kind: str | None = None) -> list[PluginInfo]:
        """Every usable plugin (each conflicting candidate included), sorted by kind and name."""
        found = [i for (k, _), infos in self.plugins.items() if kind is None or k == kind for i in infos]
        return sorted(found, key=lambda i: (KINDS.index(i.kind), i.name, i.distribution))

    def find(self, name: str) -> list[PluginInfo]:
        """Plugins of any kind whose name (or ``dist:name``) is ``name``."""
        dist, _, bare = name.rpartition(":")
        return [i for i in self.all() if i.name == bare and (not dist or i.distribution == dist)]

    def conflicts(self) -> dict[tuple[str, str], list[PluginInfo]]:
        """``(kind, name)`` pairs registered by more than one distribution (shadowed ones included)."""
        return {key: infos for key, infos in self.plugins.items() if len(infos) > 1}

    def bare_owner(self, kind: str, name: str) -> PluginInfo | None:
        """The plugin a bare ``name`` means when several distributions register it: the
        project's own, if it is one of them (None when nobody owns it: a real conflict)."""
        candidates = self.plugins.get((kind, name), [])
        own = [c for c in candidates if c.distribution == PROJECT_DISTRIBUTION]
        return own[0] if len(candidates) > 1 and len(own) == 1 else None

    def unresolved_conflicts(self) -> dict[tuple[str, str], list[PluginInfo]]:
        """Conflicts that no built-in resolves: every recipe must qualify these names."""
        return {key: infos for key, infos in self.conflicts().items() if self.bare_owner(*key) is None}

    def conflict_note(self, info: PluginInfo) -> str:
        """How recipes must name ``info`` when its ``(kind, name)`` is taken twice (empty otherwise)."""
        others = [c.qualified_name for c in self.plugins.get((info.kind, info.name), []) if c is not info]
        if not others:
            return ""
        owner = self.bare_owner(info.kind, info.name)
        if owner is info:
            return f"also registered by {', '.join(others)}; the bare name {info.name!r} means this built-in"
        if owner is not None:
            return (f"shadowed by the built-in {owner.qualified_name}: recipes must name this plugin "
                    f"{info.qualified_name!r}")
        return f"conflicts with {', '.join(others)}: recipes must name it {info.qualified_name!r}"

    def disable_targets(self) -> set[str]:
        """Every name the disabled set may use: plugin and entry-point names, bare and ``dist:name``."""
        targets: set[str] = set()
        for info in [*self.all(), *self.disabled]:
            targets |= {info.name, info.qualified_name}
        for entry_point, distribution in [*((s.entry_point, s.distribution) for s in self.disabled_entry_points),
                                          *((b.entry_point, b.distribution) for b in self.broken),
                                          *((s.entry_point, s.distribution) for s in self._sources.values())]:
            name = entry_point.split(" ")[0]
            targets |= {name, f"{distribution}:{name}"}
        return targets

    def unknown_disabled(self) -> list[str]:
        """Names in the disabled set that match no plugin and no entry point (a typo, usually)."""
        return sorted(self.disabled_names - self.disable_targets())

    def distributions(self) -> dict[str, str]:
        """Distribution name → version for every distribution that provided a usable plugin."""
        return {i.distribution: i.version for i in self.all()}


def interface_problem(plugin_class: object) -> str:
    """Why a class cannot be a plugin (empty when it can): kind, name, params, API version."""
    if not isinstance(plugin_class, type) or not issubclass(plugin_class, Plugin):
        return f"{plugin_class!r} is not a subclass of a pyfu_registry.interfaces kind"
    kind = getattr(plugin_class, "kind", None)
    if kind not in KIND_BASES or not issubclass(plugin_class, KIND_BASES[kind]):
        return f"{plugin_class.__name__} does not derive from one of {', '.join(KINDS)}"
    if not isinstance(getattr(plugin_class, "name", None), str) or not plugin_class.name.isidentifier():
        return f"{plugin_class.__name__}.name must be an identifier, got {getattr(plugin_class, 'name', None)!r}"
    if getattr(plugin_class, "__abstractmethods__", None):
        return f"{plugin_class.__name__} leaves abstract methods unimplemented: {', '.join(sorted(plugin_class.__abstractmethods__))}"
    params = getattr(plugin_class, "Params", None)
    if not (isinstance(params, type) and issubclass(params, PluginParams)):
        return f"{plugin_class.__name__}.Params must subclass pyfu_registry.interfaces.PluginParams"
    if params.model_config.get("extra") != "forbid":
        return f"{plugin_class.__name__}.Params must reject unknown keys (extra='forbid')"
    if plugin_class.api_version != PLUGIN_API_VERSION:
        return (f"targets plugin API version {plugin_class.api_version}, this pyfu-registry implements "
                f"version {PLUGIN_API_VERSION}; update the plugin or install a matching pyfu-registry")
    return ""


def defaults_problem(plugin_class: type) -> str:
    """Why a plugin's default parameters are invalid (empty when they are valid).

    The defaults are validated once, as ``Params()`` would hold them (pydantic itself does not
    check defaults: ``Field(0, ge=1)`` passes ``Params()``); a field without a default (one a
    recipe must give, such as a timm model name) is left out, and so are the model's own
    validators when such a field exists.
    """
    params = plugin_class.Params
    defaults = {name: field.get_default(call_default_factory=True)
                for name, field in params.model_fields.items() if not field.is_required()}
    try:
        params.model_validate(defaults)
    except ValidationError as error:
        errors = [e for e in error.errors() if e["type"] != "missing"]
        if not errors:
            return ""
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or '<model>'}"
                             + (f" = {e['input']!r}" if e["loc"] and e["loc"][0] in defaults else "")
                             + f": {e['msg']}" for e in errors)
        return (f"{plugin_class.__name__}.Params() defaults are invalid: {problems}; give every field a default "
                f"that keeps its own bounds")
    except Exception as error:  # noqa: BLE001 - a validator of the plugin's may raise anything
        return f"{plugin_class.__name__}.Params() raised {type(error).__name__}: {error}"
    return ""


_REGISTRY: dict[frozenset[str], Registry] = {}


def get_registry() -> Registry:
    """The process-wide registry of installed plugins (discovered once per disabled set)."""
    disabled = disabled_from_env()
    if disabled not in _REGISTRY:
        _REGISTRY[disabled] = Registry.discover(disabled)
    registry = _REGISTRY[disabled]
    unknown = registry.unknown_disabled()
    if unknown:
        targets = sorted(registry.disable_targets())
        hints = [f"{n!r} (did you mean {' or '.join(repr(c) for c in difflib.get_close_matches(n, targets, 2, 0.5))}?)"
                 if difflib.get_close_matches(n, targets, 1, 0.5) else repr(n) for n in unknown]
        raise PluginError(f"{DISABLE_ENV} / --disable-plugin names {', '.join(hints)}: no installed plugin or "
                          f"entry point has that name; see `pyfu plugins list`")
    return registry


def reset_registry() -> None:
    """Forget the discovered registry (after installing or uninstalling a plugin)."""
    _REGISTRY.clear()


def plugin_versions() -> dict[str, str]:
    """Qualified plugin name → distribution version, for checkpoint metadata."""
    return {i.qualified_name: i.version for i in get_registry().all()}
