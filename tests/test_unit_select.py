"""Choosing plugins to check, on hand-built registries: distributions matched in PEP 503 form,
broken entry points of the named distributions reported, plugin names and ``dist:name``, the
conflict notes, and the exact messages of a selection that names nothing."""

from __future__ import annotations

import types

import pytest

from pyfu_registry.conformance.select import normalise_distribution, select_plugins
from pyfu_registry.errors import PluginError
from pyfu_registry.registry import PROJECT_DISTRIBUTION

from test_registry import Conv1x1, plugin_module, registry_with, source


class Other(Conv1x1):
    name = "other"


def _registry():
    def explode() -> list[type]:
        raise RuntimeError("boom")

    return registry_with((plugin_module("m_a", Conv1x1, Other), source("a", "Acme_Plugins", "1.0")),
                         (plugin_module("m_b", Conv1x1), source("b", "beta", "2.0")),
                         (plugin_module("m_x", hook=explode), source("x", "gamma", "3.0")))


def test_distribution_names_compare_in_pep_503_form() -> None:
    assert normalise_distribution("Acme_Plugins.Extra--x") == "acme-plugins-extra-x"


def test_a_distribution_selects_its_plugins_in_any_spelling_and_nothing_else() -> None:
    selection = select_plugins(_registry(), "acme-plugins")
    assert sorted((i.distribution, i.name) for i in selection.plugins) == [("Acme_Plugins", "conv1x1"),
                                                                          ("Acme_Plugins", "other")]
    assert selection.broken == ()


def test_a_distribution_with_only_broken_entry_points_reports_each() -> None:
    def explode() -> list[type]:
        raise RuntimeError("boom")

    registry = _registry()
    registry.register_module(plugin_module("m_y", hook=explode), source("y", "gamma", "3.0"))
    selection = select_plugins(registry, "GAMMA")
    assert selection.plugins == () and selection.broken == tuple(registry.broken) and len(selection.broken) == 2
    assert select_plugins(registry, "all").broken == tuple(registry.broken)


def test_all_selects_every_plugin_and_a_plugin_name_every_distribution_of_it() -> None:
    registry = _registry()
    assert len(select_plugins(registry, "all").plugins) == len(registry.all()) == 3
    named = select_plugins(registry, " conv1x1 , ")
    assert sorted(i.distribution for i in named.plugins) == ["Acme_Plugins", "beta"]
    qualified = select_plugins(registry, "beta:conv1x1")
    assert [(i.distribution, i.name) for i in qualified.plugins] == [("beta", "conv1x1")]


def test_conflicts_are_noted_for_other_distributions_only() -> None:
    registry = _registry()
    selection = select_plugins(registry, "conv1x1,other")
    notes = {(i.distribution, i.name): note for i, note in selection.name_conflicts}
    assert set(notes) == {("Acme_Plugins", "conv1x1"), ("beta", "conv1x1")}  # "other" is taken once
    assert notes[("beta", "conv1x1")] == registry.conflict_note(next(i for i in registry.all()
                                                                     if i.distribution == "beta"))
    own = registry_with((plugin_module("m_own", Conv1x1), source("own", PROJECT_DISTRIBUTION, "0.1")),
                        (plugin_module("m_b", Conv1x1), source("b", "beta", "2.0")))
    conflicts = select_plugins(own, "all").name_conflicts
    assert [i.distribution for i, _ in conflicts] == ["beta"]  # the project's own keeps its name


def test_an_empty_selection_and_a_name_that_matches_nothing_are_refused_exactly() -> None:
    registry = _registry()
    for empty in ("", " , "):
        with pytest.raises(PluginError) as refused:
            select_plugins(registry, empty)
        assert str(refused.value) == "empty plugin selection; give 'all', distribution names, plugin names or dist:name"
    with pytest.raises(PluginError) as refused:
        select_plugins(registry, "nosuch")
    assert str(refused.value) == (f"{registry.unknown_message('nosuch')}; nor is 'nosuch' an installed distribution "
                                  "with pyfu plugins (Acme_Plugins, beta, gamma)")
    empty_registry = registry_with((types.ModuleType("m_empty"), source("e", "delta", "1.0")))
    with pytest.raises(PluginError, match=r"pyfu plugins \(delta\)$"):
        select_plugins(empty_registry, "nosuch")
    with pytest.raises(PluginError, match=r"pyfu plugins \(none\)$"):
        select_plugins(registry_with(), "nosuch")
