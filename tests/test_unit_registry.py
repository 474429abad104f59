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
    assert [i.module for i in registry.all()] == ["m_one"] and registry.broken == []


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


def _disabled_error(monkeypatch: pytest.MonkeyPatch, value: str) -> str:
    """The error of the process-wide registry when ``PYFU_DISABLE_PLUGINS`` is ``value``."""
    monkeypatch.setenv(reg.DISABLE_ENV, value)
    reg.reset_registry()
    try:
        with pytest.raises(PluginError) as error:
            reg.get_registry()
    finally:
        monkeypatch.delenv(reg.DISABLE_ENV)
        reg.reset_registry()
    return str(error.value)


def test_unknown_disabled_names_are_listed_with_suggestions(monkeypatch: pytest.MonkeyPatch) -> None:
    assert _disabled_error(monkeypatch, "irbb,zzzz_nothing") == (f"{reg.DISABLE_ENV} / --disable-plugin names 'irbb' (did you mean 'irb' or 'brb_bb'?), "
                                "'zzzz_nothing': no installed plugin or entry point has that name; see "
                                "`pyfu plugins list`")


def test_sources_are_kept_per_entry_point() -> None:
    registry = Registry(frozenset())
    src = Source("cls = pkg:Cls", "acme", "1.2")
    registry.register_class(Conv1x1, src)
    [info] = registry.all()
    assert (info.distribution, info.version, info.module) == ("acme", "1.2", Conv1x1.__module__)


# --- interface problems, word for word ----------------------------------------------------------

from abc import abstractmethod  # noqa: E402

from pyfu_registry.interfaces import FusionBlock, Plugin, PluginParams  # noqa: E402
from pyfu_registry.registry import interface_problem  # noqa: E402


class KindLess(Plugin):
    """Derives from Plugin itself, not from a kind: no ``kind`` attribute at all."""
    name = "kindless"


class NameLess(FusionBlock[PluginParams]):
    def build(self, params, input_spec):  # pragma: no cover - never built
        raise NotImplementedError


class TwoAbstract(FusionBlock[PluginParams]):
    name = "two_abstract"

    @abstractmethod
    def extra(self) -> None: ...


class IntParams(Conv1x1):
    name = "int_params"
    Params = int  # type: ignore[assignment]


def test_interface_problems_word_for_word() -> None:
    assert interface_problem(KindLess) == f"KindLess does not derive from one of {', '.join(KINDS)}"
    assert interface_problem(NameLess) == "NameLess.name must be an identifier, got None"
    assert interface_problem(TwoAbstract) == "TwoAbstract leaves abstract methods unimplemented: build, extra"
    assert interface_problem(IntParams) == "IntParams.Params must subclass pyfu_registry.interfaces.PluginParams"
    assert interface_problem(Conv1x1) == ""


def test_a_hook_returning_a_non_class_is_labelled_with_it() -> None:
    registry = registry_with((plugin_module("m_obj", hook=lambda: [42, Conv1x1]), source("objs", "acme", "0.2")))
    [broken] = registry.broken
    assert broken.entry_point == "objs = objs_module [42]" and "42 is not a subclass" in broken.error
    assert registry.names() == ["conv1x1"]


def test_a_module_without_a_name_is_recorded_by_its_text() -> None:
    class Bare:
        pass

    bare = Bare()
    from pyfu_registry.hookspecs import hookimpl

    @hookimpl
    def pyfu_plugins():
        return [Conv1x1]

    bare.pyfu_plugins = pyfu_plugins  # type: ignore[attr-defined]
    registry = registry_with((bare, source("bare")))
    assert [i.module for i in registry.all()] == [str(bare)]


def test_a_module_registered_under_two_sources_is_registered_once() -> None:
    module = plugin_module("m_twice", Conv1x1)
    registry = registry_with((module, source("first")), (module, source("second")))
    assert len(registry.all()) == 1 and registry.broken == []


def test_the_neither_case_keeps_the_distribution() -> None:
    registry = Registry(frozenset())
    registry.load_entry_point(_entry_point("oops", "test_registry:source"))
    assert (registry.broken[-1].distribution, registry.broken[-1].version) == ("test-dist", "1.0")


def test_disabling_keeps_earlier_broken_entries_and_resets_after() -> None:
    registry = Registry(frozenset({"second"}))
    registry.load_entry_point(_entry_point("first", "no_such_module_a"))
    registry.load_entry_point(_entry_point("second", "no_such_module_b"))
    registry.load_entry_point(_entry_point("third", "test_registry:Conv1x1"))
    assert [b.entry_point.split(" ")[0] for b in registry.broken] == ["first"]
    assert [b.entry_point.split(" ")[0] for b in registry.disabled_entry_points] == ["second"]
    assert registry._disabling is False and registry.names() == ["conv1x1"]


def test_disable_targets_collect_every_name() -> None:
    registry = Registry(frozenset())
    registry.load_entry_point(_entry_point("ep_conv", "test_registry:Conv1x1"))
    registry.load_entry_point(_entry_point("ep_irb", "pyfu_plugins.fusion.irb"))
    registry.load_entry_point(_entry_point("ep_broken", "no_such_module_c"))
    targets = registry.disable_targets()
    assert {"conv1x1", "test-dist:conv1x1", "irb", "ep_conv", "test-dist:ep_conv", "ep_irb", "ep_broken",
            "test-dist:ep_broken"} <= targets


def test_discover_takes_the_given_disabled_set_or_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    assert "irb" not in Registry.discover(["irb"]).names("fusion_block")
    monkeypatch.setenv(reg.DISABLE_ENV, "brb_bb")
    from_env = Registry.discover()
    assert "brb_bb" not in from_env.names("fusion_block") and "irb" in from_env.names("fusion_block")
    assert "brb_bb" in Registry.discover([]).names("fusion_block")  # an explicit empty set ignores the environment


def test_bare_owner_only_for_a_shared_name() -> None:
    lone = registry_with((plugin_module("m_lone", Conv1x1), source("conv1x1", "pyfu-registry")))
    assert lone.bare_owner("fusion_block", "conv1x1") is None  # nobody needs to own a name used once
    shared = registry_with((plugin_module("m_own", Conv1x1), source("conv1x1", "pyfu-registry")),
                           (plugin_module("m_other", Conv1x1), source("conv1x1", "x-dist")))
    assert shared.bare_owner("fusion_block", "conv1x1").distribution == "pyfu-registry"
    with pytest.raises(PluginError, match="no fusion_block named 'nope-dist:conv1x1'"):
        shared.get("fusion_block", "nope-dist:conv1x1")  # a qualified name never falls back to the owner


def test_a_disabled_plugin_has_no_conflict_note() -> None:
    registry = registry_with((plugin_module("m_off", Conv1x1), source("conv1x1")), disabled=frozenset({"conv1x1"}))
    [info] = registry.disabled
    assert registry.conflict_note(info) == ""


def test_unknown_messages_word_for_word() -> None:
    registry = registry_with((plugin_module("m_a", Conv1x1), source("conv1x1", "dist-a")),
                             disabled=frozenset())
    assert registry.unknown_message("zzz", "fusion_block") == "no fusion_block named 'zzz'; registered: conv1x1"
    assert Registry(frozenset()).unknown_message("zzz") == "no plugin named 'zzz'; no plugins are installed"
    many = registry_with(*[(plugin_module(f"m_{n}", type(f"C{n}", (Conv1x1,), {"name": n})), source(n))
                           for n in ("conv1x1", "conv1x2", "conv1x3", "conv1x4")])
    assert many.unknown_message("conv1x9", "fusion_block") == ("no fusion_block named 'conv1x9'; did you mean "
                                                               "'conv1x4' or 'conv1x3' or 'conv1x2'?")  # difflib: best 3, ties by name, descending
    assert many.unknown_message("qqqq", "fusion_block") == ("no fusion_block named 'qqqq'; registered: conv1x1, "
                                                            "conv1x2, conv1x3, conv1x4")
    assert many.unknown_message("qqqq", "head") == "no head named 'qqqq'; no head plugin is installed"
    assert many.unknown_message("qqqq") == "no plugin named 'qqqq'; registered: conv1x1, conv1x2, conv1x3, conv1x4"
    # a similarity of 0.53 (below difflib's default cutoff of 0.6) still gets suggestions
    assert "did you mean 'conv1x4'" in many.unknown_message("conv9999", "fusion_block")


def test_disabled_and_broken_names_are_explained() -> None:
    registry = registry_with((plugin_module("m_off", Conv1x1), source("conv1x1", "dist-a")),
                             disabled=frozenset({"conv1x1"}))
    assert registry.unknown_message("conv1x1", "fusion_block") == (
        f"fusion_block 'conv1x1' (fusion_block from dist-a) is disabled (by {reg.DISABLE_ENV} or --disable-plugin)")
    assert registry.unknown_message("conv1x1", "head").startswith("no head named 'conv1x1'")  # another kind
    assert registry.unknown_message("conv1x1") == (
        f"plugin 'conv1x1' (fusion_block from dist-a) is disabled (by {reg.DISABLE_ENV} or --disable-plugin)")
    assert registry.unknown_message("dist-a:conv1x1", "fusion_block").startswith("fusion_block 'dist-a:conv1x1' "
                                                                                 "(fusion_block from dist-a) is disabled")
    assert registry.unknown_message("zzz", "fusion_block").startswith("no fusion_block named 'zzz'")
    assert registry.unknown_message("dist-b:conv1x1", "fusion_block").startswith("no fusion_block named")
    assert registry.unknown_message("other:conv1x1").startswith("no plugin named 'other:conv1x1'")


def test_lookup_across_kinds_lists_them() -> None:
    from pyfu_registry.interfaces import Head

    class SameNameHead(Head[PluginParams]):
        name = "conv1x1"

        def output_spec(self, params, input_spec):  # pragma: no cover - never called
            raise NotImplementedError

        def build(self, params, input_spec):  # pragma: no cover - never built
            raise NotImplementedError

    registry = registry_with((plugin_module("m_both", Conv1x1, SameNameHead), source("both", "acme")))
    with pytest.raises(PluginError) as error:
        registry.lookup("conv1x1")
    assert str(error.value) == ("'conv1x1' names more than one plugin (fusion_block acme:conv1x1, head acme:conv1x1); "
                                "pick one with --kind")


def test_disabled_name_suggestions_use_a_low_cutoff_and_at_most_two(monkeypatch: pytest.MonkeyPatch) -> None:
    for value, expected in (("irbqqqqq", "'irbqqqqq' (did you mean 'irb'?)"),  # similarity 0.55
                            ("small_rvv", "'small_rvv' (did you mean 'small_rv' or 'small_camera'?)")):
        assert f"names {expected}: no installed plugin" in _disabled_error(monkeypatch, value)
