"""Registry messages and records, exactly: what the mutation run of ``registry.py`` found only
checked loosely (broken-plugin records field by field, conflict notes, unknown disabled names)."""

from __future__ import annotations

import types

import pytest

from pyfu_registry import registry as reg
from pyfu_registry.errors import PluginError
from pyfu_registry.interfaces import KINDS
from pyfu_registry.registry import BrokenPlugin, Registry, Source

from test_registry import Conv1x1, _entry_point, plugin_module, registry_with, source


def test_broken_records_keep_entry_point_distribution_and_version() -> None:
    def explode() -> list[type]:
        raise RuntimeError("boom")

    registry = registry_with((plugin_module("m_raise", hook=explode), source("raises", "acme", "0.3")),
                             (types.ModuleType("m_empty"), source("empty", "acme", "0.4")))
    assert registry.broken == [
        BrokenPlugin("raises = raises_module", "acme", "0.3", "pyfu_plugins() raised RuntimeError: boom"),
        BrokenPlugin("empty = empty_module", "acme", "0.4", "module does not implement the pyfu_plugins hook"),
    ]
    assert str(registry.broken[0]) == "raises = raises_module (from acme 0.3): pyfu_plugins() raised RuntimeError: boom"


def test_a_bad_class_is_recorded_under_its_entry_point_and_class_name() -> None:
    class NotAPlugin:
        pass

    registry = registry_with((plugin_module("m_mixed", NotAPlugin, Conv1x1), source("mixed", "acme", "0.1")))
    [broken] = registry.broken
    assert broken.entry_point == "mixed = mixed_module [NotAPlugin]"
    assert (broken.distribution, broken.version) == ("acme", "0.1")


def test_an_invalid_hook_implementation_is_broken_with_its_source() -> None:
    from pyfu_registry.hookspecs import hookimpl

    module = types.ModuleType("m_badhook")

    @hookimpl
    def pyfu_plugins(unexpected_argument):  # not the hook's signature
        return []

    module.pyfu_plugins = pyfu_plugins  # type: ignore[attr-defined]
    registry = registry_with((module, source("badhook", "acme", "2.0")))
    [broken] = registry.broken
    assert (broken.entry_point, broken.distribution, broken.version) == ("badhook = badhook_module", "acme", "2.0")
    assert broken.error.startswith("invalid hook implementation: ")


def test_registering_the_same_name_twice_keeps_the_first() -> None:
    registry = Registry(frozenset())
    registry.register_module(plugin_module("m_one", Conv1x1), source("one"))
    registry.register_module(plugin_module("m_two", Conv1x1), source("one"))  # same dist:entry point name
    assert [i.module for i in registry.all()] == ["m_one"]


def test_entry_points_that_fail_to_import_or_name_neither_are_recorded_exactly() -> None:
    registry = Registry(frozenset())
    registry.load_entry_point(_entry_point("missing", "no_such_module_here"))
    [broken] = registry.broken
    assert broken == BrokenPlugin("missing = no_such_module_here", "test-dist", "1.0",
                                  "import failed: ModuleNotFoundError: No module named 'no_such_module_here'")
    registry.load_entry_point(_entry_point("oops", "test_registry:source"))
    assert registry.broken[-1].error.startswith("names function <function source at ")
    assert registry.broken[-1].error.endswith(", neither a module with the pyfu_plugins hook nor a plugin class")
    assert registry.broken[-1].version == "1.0"


def test_an_entry_point_without_distribution_is_unknown() -> None:
    from importlib import metadata

    registry = Registry(frozenset())
    registry.load_entry_point(metadata.EntryPoint("conv", "test_registry:Conv1x1", "pyfu.plugins"))
    [info] = registry.all()
    assert (info.distribution, info.version) == ("unknown", "unknown")


def test_a_disabled_entry_point_does_not_disable_the_next_one() -> None:
    registry = Registry(frozenset({"first"}))
    registry.load_entry_point(_entry_point("first", "test_registry:Conv1x1"))
    registry.load_entry_point(_entry_point("second", "pyfu_plugins.fusion.irb"))
    assert [i.name for i in registry.disabled] == ["conv1x1"]
    assert "irb" in registry.names("fusion_block")


def test_conflict_notes_word_for_word() -> None:
    registry = registry_with((plugin_module("m_a", Conv1x1), source("conv1x1", "dist-a")),
                             (plugin_module("m_b", Conv1x1), source("conv1x1", "dist-b")),
                             (plugin_module("m_c", Conv1x1), source("conv1x1", "dist-c")))
    a = registry.get("fusion_block", "dist-a:conv1x1")
    assert registry.conflict_note(a) == ("conflicts with dist-b:conv1x1, dist-c:conv1x1: recipes must name it "
                                         "'dist-a:conv1x1'")
    with pytest.raises(PluginError) as error:
        registry.get("fusion_block", "conv1x1")
    assert str(error.value) == ("fusion_block 'conv1x1' is registered by more than one distribution: "
                                "dist-a:conv1x1 (m_a) and dist-b:conv1x1 (m_b) and dist-c:conv1x1 (m_c); pick one with "
                                "a qualified name, e.g. 'dist-a:conv1x1'")
    alone = registry_with((plugin_module("m_alone", Conv1x1), source("conv1x1")))
    assert alone.conflict_note(alone.get("fusion_block", "conv1x1")) == ""


def test_the_built_in_keeps_its_bare_name_word_for_word() -> None:
    registry = registry_with((plugin_module("m_builtin", Conv1x1), source("conv1x1", "pyfu-registry")),
                             (plugin_module("m_x", Conv1x1), source("conv1x1", "x-dist")),
                             (plugin_module("m_y", Conv1x1), source("conv1x1", "y-dist")))
    builtin = registry.get("fusion_block", "conv1x1")
    assert builtin.distribution == "pyfu-registry"
    assert registry.conflict_note(builtin) == ("also registered by x-dist:conv1x1, y-dist:conv1x1; the bare name "
                                               "'conv1x1' means this built-in")
    assert registry.get("fusion_block", "x-dist:conv1x1").distribution == "x-dist"


def test_unknown_kind_lists_the_kinds() -> None:
    with pytest.raises(PluginError) as error:
        Registry(frozenset()).get("backbone", "x")
    assert str(error.value) == f"unknown plugin kind 'backbone'; kinds are {', '.join(KINDS)}"


def test_unknown_disabled_names_are_listed_with_suggestions(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(reg.DISABLE_ENV, "irbb,zzzz_nothing")
    reg.reset_registry()
    try:
        with pytest.raises(PluginError) as error:
            reg.get_registry()
    finally:
        monkeypatch.delenv(reg.DISABLE_ENV)
        reg.reset_registry()
    assert str(error.value) == (f"{reg.DISABLE_ENV} / --disable-plugin names 'irbb' (did you mean 'irb' or 'brb_bb'?), "
                                "'zzzz_nothing': no installed plugin or entry point has that name; see "
                                "`pyfu plugins list`")


def test_sources_are_kept_per_entry_point() -> None:
    registry = Registry(frozenset())
    src = Source("cls = pkg:Cls", "acme", "1.2")
    registry.register_class(Conv1x1, src)
    [info] = registry.all()
    assert (info.distribution, info.version, info.module) == ("acme", "1.2", Conv1x1.__module__)
