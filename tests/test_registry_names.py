"""Name conflicts with built-ins: the project's own plugins keep their bare names, so shipped
recipes stay valid when a third party registers ``irb`` too; the other plugin needs its qualified
name, ``plugins list`` marks it, ``doctor`` warns and the conformance kit reports it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pyfu_registry.cli.main import main
from pyfu_registry.conformance import select_plugins
from pyfu_registry.graph import validate_recipe
from pyfu_registry.recipe import load_recipe
from pyfu_registry.registry import DISABLE_ENV, get_registry, reset_registry
from thirdparty_packages import FIXTURES, InstalledPackage, activated, pip_install

DEMO = Path(__file__).resolve().parent.parent / "recipes" / "demo_irb.yaml"  # names `irb`
OTHER = "pyfu-conflicting-plugins"


@pytest.fixture(scope="module")
def conflicting_site(tmp_path_factory: pytest.TempPathFactory) -> InstalledPackage:
    site = pip_install(FIXTURES / "conflicting_plugin", tmp_path_factory.mktemp("pyfu-conflicting-plugins"))
    return InstalledPackage(OTHER, "0.2.0", "pyfu_conflicting_plugins", site)


@pytest.fixture
def installed(conflicting_site: InstalledPackage, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv(DISABLE_ENV, "")
    with activated(conflicting_site):
        yield get_registry()
    reset_registry()


def test_shipped_recipes_keep_the_builtin_and_the_other_needs_its_qualified_name(installed) -> None:
    plan = validate_recipe(load_recipe(DEMO))
    assert {m.block.info.qualified_name for m in plan.levels} == {"pyfu-registry:irb"}
    other = validate_recipe(load_recipe(DEMO, [f"model.fusion.levels[0].block={{name: '{OTHER}:irb'}}"]))
    assert other.levels[0].block.info.distribution == OTHER


def test_list_marks_the_shadowed_row_and_counts_problems(installed, capsys) -> None:
    assert main(["plugins", "list", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    rows = {r["qualified_name"]: r for r in listing["plugins"]}
    assert "shadowed by the built-in pyfu-registry:irb" in rows[f"{OTHER}:irb"]["name_note"]
    assert "means this built-in" in rows["pyfu-registry:irb"]["name_note"]
    assert listing["conflicting"] == 1 and listing["broken"] == 2 and listing["disabled"] == 0
    assert main(["plugins", "list", "--kind", "fusion_block"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if OTHER in line]
    assert lines and all("irb (shadowed)" in line for line in lines)


def test_doctor_warns_about_a_shadowed_name_without_failing(installed, capsys) -> None:
    assert main(["--disable-plugin", "broken", "--disable-plugin", "future_lidar", "plugins", "doctor"]) == 0
    out = capsys.readouterr().out
    assert f"SHADOWED  fusion_block 'irb' of {OTHER}:irb" in out and "warning" in out


def test_the_conformance_kit_reports_the_conflict(installed, capsys) -> None:
    chosen = select_plugins(installed, OTHER)
    assert [(i.qualified_name, "shadowed" in note) for i, note in chosen.name_conflicts] == [(f"{OTHER}:irb", True)]
    assert select_plugins(installed, "pyfu-registry").name_conflicts == ()  # the built-in keeps its name
    main(["check-plugin", f"{OTHER}:irb", "--json"])
    assert "shadowed by the built-in" in json.loads(capsys.readouterr().out)["name_note"]
