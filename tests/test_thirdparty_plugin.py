"""A third-party plugin package, installed for real with pip: found, built, run, listed, used
from a recipe; broken, conflicting, disabled and future-API plugins are isolated and reported.
The plugin guide's example code is checked against the installed package's files."""

from __future__ import annotations

import json
import re
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import torch

from pyfu_registry.conformance import run_checks
from pyfu_registry.errors import PluginError
from pyfu_registry.registry import DISABLE_ENV, Registry, get_registry, reset_registry
from pyfu_registry.specs import BackboneInput

if TYPE_CHECKING:
    from thirdparty_packages import InstalledPackage, PyfuCli

pytest_plugins = ["thirdparty_packages"]

ROOT = Path(__file__).parent.parent
GUIDE = ROOT / "docs" / "plugins.md"
EXAMPLE = ROOT / "tests" / "fixtures" / "thirdparty_plugin"


def test_the_install_is_real_and_does_not_leak(example_plugins: InstalledPackage) -> None:
    dist = metadata.distribution("pyfu-example-plugins")
    assert dist.version == "0.1.0"
    assert Path(str(dist.locate_file(""))).resolve() == example_plugins.site.resolve()
    assert sorted((e.name, e.value) for e in dist.entry_points if e.group == "pyfu.plugins") == [
        ("tiny_fusion", "pyfu_example_plugins.tiny_fusion:TinyFusion"),
        ("tiny_head", "pyfu_example_plugins.tiny_head:TinyHead"),
        ("tiny_lidar", "pyfu_example_plugins.tiny_lidar")]


def test_without_the_fixture_the_package_is_not_installed() -> None:
    with pytest.raises(metadata.PackageNotFoundError):
        metadata.distribution("pyfu-example-plugins")
    assert Registry.discover().find("tiny_lidar") == []


def test_discovered_with_its_distribution_next_to_the_built_ins(example_plugins: InstalledPackage) -> None:
    registry = Registry.discover()
    info = registry.get("lidar_backbone", "tiny_lidar")
    assert (info.distribution, info.version, info.module) == ("pyfu-example-plugins", "0.1.0",
                                                              "pyfu_example_plugins.tiny_lidar")
    assert registry.get("lidar_backbone", "pyfu-example-plugins:tiny_lidar") is info
    assert {"small_rv", "irb", "pyramid_fusion"} <= set(registry.names())
    assert registry.broken == [] and registry.conflicts() == {}


def test_built_and_run_as_declared(example_plugins: InstalledPackage) -> None:
    info = get_registry().get("lidar_backbone", "tiny_lidar")
    params = info.plugin.parse_params({"width": 4})
    input_spec = BackboneInput(channels=5, num_classes=3)
    spec = info.plugin.output_spec(params, input_spec)
    out = info.plugin.build(params, input_spec).eval()(torch.randn(2, 5, 31, 101))
    assert [tuple(t.shape[1:]) for t in out.pyramid] == [(s.channels, *s.size((31, 101))) for s in spec.pyramid]
    assert tuple(out.logits.shape) == (2, 3, 31, 101)


def test_used_from_the_guide_recipe(example_plugins: InstalledPackage) -> None:
    from pyfu_registry import build_model, load_recipe, validate_recipe

    recipe = load_recipe(EXAMPLE / "tiny_lidar.yaml")
    assert recipe.model.lidar_backbone.name == "tiny_lidar"
    validate_recipe(recipe)
    model = build_model(recipe).eval()
    height, width = recipe.data.range_image.height, recipe.data.range_image.width
    with torch.no_grad():
        out = model(torch.randn(1, 5, height, width))
    assert tuple(out.lidar_logits.shape) == (1, recipe.model.num_classes, height, width)


@pytest.mark.slow
def test_pyfu_plugins_list_shows_it(example_plugins_site: InstalledPackage, pyfu_cli: PyfuCli) -> None:
    done = pyfu_cli("plugins", "list", "--json", packages=(example_plugins_site,))
    assert done.returncode == 0, done.stderr
    rows = {r["qualified_name"]: r for r in json.loads(done.stdout)["plugins"]}
    assert rows["pyfu-example-plugins:tiny_lidar"]["version"] == "0.1.0"
    assert rows["pyfu-example-plugins:tiny_lidar"]["kind"] == "lidar_backbone"
    assert "pyfu-registry:small_rv" in rows
    text = pyfu_cli("--disable-plugin", "tiny_lidar", "plugins", "list", packages=(example_plugins_site,))
    assert text.returncode == 0 and "small_rv" in text.stdout and "tiny_lidar" not in text.stdout


def test_broken_plugin_is_reported_while_the_others_work(conflicting_plugins: InstalledPackage) -> None:
    registry = Registry.discover()
    broken = {b.entry_point.split(" ")[0]: b for b in registry.broken}
    assert broken["broken"].distribution == "pyfu-conflicting-plugins"
    assert broken["broken"].version == "0.2.0"
    assert "No module named 'pyfu_missing_dependency'" in broken["broken"].error
    assert "broken = pyfu_conflicting_plugins.broken" in str(broken["broken"])
    assert registry.get("lidar_backbone", "tiny_lidar").distribution == "pyfu-example-plugins"
    assert registry.get("lidar_backbone", "small_rv").distribution == "pyfu-registry"
    with pytest.raises(PluginError, match="failed to load.*pyfu_missing_dependency"):
        registry.get("lidar_backbone", "broken")


def test_future_api_version_is_refused_with_a_message(conflicting_plugins: InstalledPackage) -> None:
    registry = Registry.discover()
    refused = [b for b in registry.broken if "FutureLidar" in b.entry_point]
    assert len(refused) == 1
    assert "targets plugin API version 99" in refused[0].error and "implements version 1" in refused[0].error
    assert registry.find("future_lidar") == []


def test_conflict_is_reported_and_resolved_by_qualified_name(conflicting_plugins: InstalledPackage) -> None:
    registry = Registry.discover()
    assert sorted(i.qualified_name for i in registry.conflicts()[("fusion_block", "irb")]) == [
        "pyfu-conflicting-plugins:irb", "pyfu-registry:irb"]
    # the project's own plugin keeps its bare name (shipped recipes stay valid); the other needs its qualified name
    assert registry.get("fusion_block", "irb").qualified_name == "pyfu-registry:irb"
    shadowed = registry.get("fusion_block", "pyfu-conflicting-plugins:irb")
    assert "shadowed by the built-in pyfu-registry:irb" in registry.conflict_note(shadowed)
    assert registry.get("fusion_block", "pyfu-registry:irb").module == "pyfu_plugins.fusion.irb"
    assert registry.get("fusion_block", "pyfu-conflicting-plugins:irb").module == "pyfu_conflicting_plugins.irb"


def test_disabling_by_name_and_by_qualified_name(conflicting_plugins: InstalledPackage,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DISABLE_ENV, "tiny_lidar, pyfu-conflicting-plugins:irb")
    reset_registry()
    registry = get_registry()
    assert {i.qualified_name for i in registry.disabled} == {"pyfu-example-plugins:tiny_lidar",
                                                             "pyfu-conflicting-plugins:irb"}
    assert registry.get("fusion_block", "irb").distribution == "pyfu-registry"  # the conflict is gone
    with pytest.raises(PluginError, match="disabled"):
        registry.get("lidar_backbone", "tiny_lidar")


def test_pyfu_plugins_doctor_reports_every_problem(example_plugins_site: InstalledPackage,
                                                   conflicting_plugins_site: InstalledPackage, pyfu_cli: PyfuCli) -> None:
    done = pyfu_cli("plugins", "doctor", "--json", packages=(example_plugins_site, conflicting_plugins_site))
    assert done.returncode == 1, done.stderr
    report = json.loads(done.stdout)
    errors = {b["entry_point"].split(" ")[0]: b for b in report["broken"]}
    assert errors["broken"]["distribution"] == "pyfu-conflicting-plugins" and errors["broken"]["version"] == "0.2.0"
    assert "pyfu_missing_dependency" in errors["broken"]["error"]
    assert any("API version 99" in b["error"] for b in report["broken"])
    [conflict] = report["conflicts"]
    assert (conflict["kind"], conflict["name"]) == ("fusion_block", "irb")
    assert sorted(conflict["candidates"]) == ["pyfu-conflicting-plugins:irb", "pyfu-registry:irb"]


def test_check_plugin_cli_on_the_installed_package(example_plugins_site: InstalledPackage, pyfu_cli: PyfuCli) -> None:
    # export (tens of seconds for a backbone on a busy CPU) is left out: test_conformance and the
    # scaffold's own test run it
    done = pyfu_cli("check-plugin", "pyfu-example-plugins:tiny_lidar", "--skip", "export",
                    packages=(example_plugins_site,))
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("PASS") == 13 and "FAIL" not in done.stdout


# -- the guide cannot rot -------------------------------------------------------------
def _code_blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", GUIDE.read_text(encoding="utf-8"), flags=re.S)


@pytest.mark.parametrize(("language", "path"), [
    ("python", "pyfu_example_plugins/tiny_lidar.py"),
    ("python", "pyfu_example_plugins/tiny_fusion.py"),
    ("python", "pyfu_example_plugins/tiny_head.py"),
    ("toml", "pyproject.toml"),
    ("yaml", "tiny_lidar.yaml"),
])
def test_guide_shows_the_installed_example_verbatim(language: str, path: str) -> None:
    text = (EXAMPLE / path).read_text(encoding="utf-8")
    assert text in _code_blocks(language), f"docs/plugins.md must show {path} verbatim in a ```{language} block"


def test_guide_fusion_and_head_examples_are_registered_by_class_entry_points(
        example_plugins: InstalledPackage) -> None:
    registry = get_registry()
    assert registry.broken == [], [str(b) for b in registry.broken]
    for kind, name in (("fusion_block", "tiny_fusion"), ("head", "tiny_head")):
        info = registry.get(kind, f"pyfu-example-plugins:{name}")
        assert info.module == f"pyfu_example_plugins.{name}"
        assert run_checks(info.plugin, skip=["export"]).passed
