"""Recipe and registry edge cases the mutation experiment found untested: ``extends`` with two
bases, and plugin lookup when a name is claimed twice."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pyfu_registry.errors import PluginError
from pyfu_registry.interfaces import Head, PluginParams
from pyfu_registry.recipe import load_recipe
from pyfu_registry.recipe.loader import load_recipe_data
from pyfu_registry.specs import HeadSpec
from test_registry import Conv1x1, plugin_module, registry_with, source

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def _write(path, data: dict):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_extends_with_two_bases_merges_in_order_and_the_later_wins(tmp_path):
    _write(tmp_path / "first.yaml", {"extends": str(RECIPES / "demo_cpu.yaml"),
                                     "train": {"seed": 1, "threads": 1}, "model": {"fusion": {"channels": 24}}})
    _write(tmp_path / "second.yaml", {"train": {"seed": 2}, "data": {"overlap": {"width": 64}}})
    path = _write(tmp_path / "child.yaml", {"extends": ["first.yaml", "second.yaml"], "model": {"fusion": {"channels": 16}}})
    data = load_recipe_data(path)
    assert "extends" not in data and data["name"] == "child"
    assert data["train"]["seed"] == 2          # the later base wins over the earlier one
    assert data["train"]["threads"] == 1       # what only the earlier base says is kept
    assert data["data"]["overlap"]["width"] == 64
    assert data["model"]["fusion"]["channels"] == 16  # the recipe itself wins over both
    recipe = load_recipe(path)
    assert (recipe.train.seed, recipe.train.threads, recipe.model.fusion.channels) == (2, 1, 16)
    assert recipe.data.overlap.width == 64
    # Order matters: the same two bases the other way round.
    flipped = _write(tmp_path / "flipped.yaml", {"extends": ["second.yaml", "first.yaml"]})
    assert load_recipe(flipped).train.seed == 1


class ConvHead(Head[PluginParams]):
    """A head that shares its name with the fusion block ``conv1x1``."""

    name = "conv1x1"
    summary = "name clash across kinds"

    def output_spec(self, params, input_spec) -> HeadSpec:  # pragma: no cover - never built here
        raise NotImplementedError

    def build(self, params, input_spec):  # pragma: no cover
        raise NotImplementedError


def test_lookup_of_a_name_two_distributions_register_raises_naming_both() -> None:
    registry = registry_with((plugin_module("mod_a", Conv1x1), source("conv1x1", "dist-a")),
                             (plugin_module("mod_b", Conv1x1), source("conv1x1", "dist-b")))
    for call in (lambda: registry.lookup("conv1x1"), lambda: registry.lookup("conv1x1", "fusion_block")):
        with pytest.raises(PluginError) as error:
            call()
        assert "dist-a:conv1x1" in str(error.value) and "dist-b:conv1x1" in str(error.value)
    assert registry.lookup("dist-a:conv1x1").module == "mod_a"


def test_lookup_of_a_name_two_kinds_share_raises_until_the_kind_is_given() -> None:
    registry = registry_with((plugin_module("mod_a", Conv1x1), source("conv1x1", "dist-a")),
                             (plugin_module("mod_h", ConvHead), source("convhead", "dist-h")))
    with pytest.raises(PluginError, match="names more than one plugin") as error:
        registry.lookup("conv1x1")
    assert "fusion_block dist-a:conv1x1" in str(error.value) and "head dist-h:conv1x1" in str(error.value)
    assert registry.lookup("conv1x1", "head").distribution == "dist-h"
    assert registry.lookup("conv1x1", "fusion_block").distribution == "dist-a"
    with pytest.raises(PluginError, match="no plugin named 'conv1x3'"):
        registry.lookup("conv1x3")
