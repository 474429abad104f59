"""Registry: the built-ins arrive through entry points; in-test plugin modules exercise
failure isolation, interface checks, API versions, conflicts, qualified names and disabling."""

from __future__ import annotations

import types
from collections.abc import Callable

import pytest
from pydantic import ConfigDict
from torch import nn

from pyfu_registry.errors import PluginError
from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.registry import DISABLE_ENV, Registry, Source, disabled_from_env, get_registry, reset_registry
from pyfu_registry.specs import FusionBlockInput

BUILT_INS = {
    "lidar_backbone": {"small_rv", "efficientps_rv"},
    "camera_backbone": {"small_camera", "efficientps", "pspnet"},
    "fusion_block": {"irb", "brb_bb"},
    "head": {"pyramid_fusion", "lidar_semantic"},
}


class Conv1x1(FusionBlock[PluginParams]):
    name = "conv1x1"
    summary = "a 1x1 convolution"

    def build(self, params: PluginParams, input_spec: FusionBlockInput) -> nn.Module:
        return nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 1)


def plugin_module(name: str, *classes: type, hook: Callable[[], list[type]] | None = None) -> types.ModuleType:
    """A module implementing the ``pyfu_plugins`` hook for ``classes`` (or with ``hook``)."""
    module = types.ModuleType(name)

    @hookimpl
    def pyfu_plugins() -> list[type]:
        return hook() if hook else list(classes)

    module.pyfu_plugins = pyfu_plugins  # type: ignore[attr-defined]
    return module


def source(entry_point: str, dist: str = "test-dist", version: str = "1.0") -> Source:
    return Source(f"{entry_point} = {entry_point}_module", dist, version)


def registry_with(*modules: tuple[types.ModuleType, Source], disabled: frozenset[str] = frozenset()) -> Registry:
    registry = Registry(disabled)
    for module, src in modules:
        registry.register_module(module, src)
    return registry


def test_built_ins_come_through_entry_points_of_pyfu_registry() -> None:
    registry = Registry.discover(disabled=())
    assert registry.broken == [], [str(b) for b in registry.broken]
    for kind, names in BUILT_INS.items():
        assert names <= set(registry.names(kind)), kind
    for info in registry.all():
        if info.distribution == "pyfu-registry":
            assert info.module.startswith("pyfu_plugins.") and info.version == "0.1.0"


def test_get_registry_is_cached_per_disabled_set(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    reset_registry()
    assert get_registry() is get_registry()
    monkeypatch.setenv(DISABLE_ENV, "irb")
    assert "irb" not in get_registry().names("fusion_block")
    monkeypatch.delenv(DISABLE_ENV)
    assert "irb" in get_registry().names("fusion_block")


def test_registered_plugin_carries_its_provenance() -> None:
    registry = registry_with((plugin_module("mod_a", Conv1x1), source("conv1x1", "acme-plugins", "2.3")))
    info = registry.get("fusion_block", "conv1x1")
    assert (info.kind, info.name, info.distribution, info.version, info.module) == (
        "fusion_block", "conv1x1", "acme-plugins", "2.3", "mod_a")
    assert info.qualified_name == "acme-plugins:conv1x1" and info.summary == "a 1x1 convolution"
    assert isinstance(info.plugin, Conv1x1)
    assert registry.get("fusion_block", "acme-plugins:conv1x1") is info


def test_registering_a_module_twice_is_harmless() -> None:
    module = plugin_module("mod_a", Conv1x1)
    registry = registry_with((module, source("conv1x1")), (module, source("conv1x1")))
    assert len(registry.all()) == 1 and registry.broken == []


class NotAPlugin:
    name = "nope"


class AllowsExtra(Conv1x1):
    name = "allows_extra"

    class Params(PluginParams):
        model_config = ConfigDict(extra="allow")


class BadName(Conv1x1):
    name = "bad-name"


class Abstract(FusionBlock[PluginParams]):
    name = "abstract"


class Future(Conv1x1):
    name = "future"
    api_version = 99


@pytest.mark.parametrize(("plugin_class", "message"), [
    (NotAPlugin, "is not a subclass of a pyfu_registry.interfaces kind"),
    (AllowsExtra, "must reject unknown keys (extra='forbid')"),
    (BadName, "name must be an identifier, got 'bad-name'"),
    (Abstract, "leaves abstract methods unimplemented: build"),
    (Future, "targets plugin API version 99, this pyfu-registry implements version 1"),
])
def test_a_bad_class_is_broken_and_the_good_one_next_to_it_loads(plugin_class: type, message: str) -> None:
    registry = registry_with((plugin_module("mod_mixed", plugin_class, Conv1x1), source("mixed", "acme", "0.1")))
    assert registry.names() == ["conv1x1"]
    [broken] = registry.broken
    assert message in broken.error
    assert (broken.distribution, broken.version) == ("acme", "0.1")
    assert plugin_class.__name__ in broken.entry_point


def test_a_raising_hook_and_a_module_without_hook_are_broken() -> None:
    def explode() -> list[type]:
        raise RuntimeError("no GPU here")

    registry = registry_with(
        (plugin_module("mod_raises", hook=explode), source("raises")),
        (types.ModuleType("mod_empty"), source("empty")),
        (plugin_module("mod_ok", Conv1x1), source("ok")),
    )
    errors = {b.entry_point.split(" ")[0]: b.error for b in registry.broken}
    assert errors == {"raises": "pyfu_plugins() raised RuntimeError: no GPU here",
                      "empty": "module does not implement the pyfu_plugins hook"}
    assert registry.names() == ["conv1x1"]
    with pytest.raises(PluginError, match="raises.*failed to load.*no GPU here"):
        registry.get("fusion_block", "raises")


def test_conflict_names_both_and_qualified_names_resolve_it() -> None:
    registry = registry_with((plugin_module("mod_a", Conv1x1), source("conv1x1", "dist-a")),
                             (plugin_module("mod_b", Conv1x1), source("conv1x1", "dist-b")))
    assert list(registry.conflicts()) == [("fusion_block", "conv1x1")]
    with pytest.raises(PluginError) as error:
        registry.get("fusion_block", "conv1x1")
    assert "dist-a:conv1x1 (mod_a)" in str(error.value) and "dist-b:conv1x1 (mod_b)" in str(error.value)
    assert "qualified name" in str(error.value)
    assert registry.get("fusion_block", "dist-b:conv1x1").module == "mod_b"
    assert [i.distribution for i in registry.find("conv1x1")] == ["dist-a", "dist-b"]


@pytest.mark.parametrize("disabled", ["conv1x1", "dist-b:conv1x1"])
def test_disabling_by_name_or_qualified_name(disabled: str) -> None:
    registry = registry_with((plugin_module("mod_b", Conv1x1), source("conv1x1", "dist-b")),
                             disabled=frozenset({disabled}))
    assert registry.names() == []
    assert [i.qualified_name for i in registry.disabled] == ["dist-b:conv1x1"]
    with pytest.raises(PluginError, match="is disabled"):
        registry.get("fusion_block", "conv1x1")


def test_disabling_one_side_of_a_conflict_resolves_it() -> None:
    registry = registry_with((plugin_module("mod_a", Conv1x1), source("conv1x1", "dist-a")),
                             (plugin_module("mod_b", Conv1x1), source("conv1x1", "dist-b")),
                             disabled=frozenset({"dist-a:conv1x1"}))
    assert registry.get("fusion_block", "conv1x1").distribution == "dist-b"


def test_disabled_names_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DISABLE_ENV, " irb , acme:tiny,,")
    assert disabled_from_env() == frozenset({"irb", "acme:tiny"})


def test_unknown_names_and_kinds_get_helpful_errors() -> None:
    registry = registry_with((plugin_module("mod_a", Conv1x1), source("conv1x1")))
    with pytest.raises(PluginError, match=r"no fusion_block named 'conv1x2'; did you mean 'conv1x1'\?"):
        registry.get("fusion_block", "conv1x2")
    with pytest.raises(PluginError, match="unknown plugin kind 'backbone'"):
        registry.get("backbone", "conv1x1")
    with pytest.raises(PluginError, match="no fusion_block named 'other:conv1x1'"):
        registry.get("fusion_block", "other:conv1x1")


# -- entry-point forms ----------------------------------------------------------------
class _FakeDist:
    metadata = {"Name": "test-dist"}
    version = "1.0"


def _entry_point(name: str, value: str) -> object:
    """A ``pyfu.plugins`` entry point of an installed-looking distribution, pointing into this module."""
    from importlib import metadata
    entry_point = metadata.EntryPoint(name, value, "pyfu.plugins")
    try:
        return entry_point._for(_FakeDist())  # type: ignore[attr-defined]
    except AttributeError:  # pragma: no cover - older importlib.metadata
        return entry_point


def test_entry_point_may_name_the_plugin_class_or_a_hook_module() -> None:
    registry = Registry(frozenset())
    registry.load_entry_point(_entry_point("conv1x1", f"{__name__}:Conv1x1"))
    assert registry.broken == [], [str(b) for b in registry.broken]
    info = registry.get("fusion_block", "conv1x1")
    assert info.plugin.__class__ is Conv1x1 and info.module == __name__ and info.distribution == "test-dist"
    registry.load_entry_point(_entry_point("builtin_irb", "pyfu_plugins.fusion.irb"))
    assert registry.broken == [] and "irb" in registry.names("fusion_block")


def test_entry_point_naming_neither_a_class_nor_a_module_is_broken() -> None:
    registry = Registry(frozenset())
    registry.load_entry_point(_entry_point("oops", f"{__name__}:plugin_module"))
    [broken] = registry.broken
    assert broken.entry_point.startswith("oops = ") and "neither a module" in broken.error
    registry.load_entry_point(_entry_point("not_a_plugin", f"{__name__}:_FakeDist"))
    assert "_FakeDist" in str(registry.broken[-1]) and "not a subclass" in registry.broken[-1].error
