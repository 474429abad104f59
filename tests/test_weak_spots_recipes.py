"""Recipe and registry edge cases the mutation experiment found untested: ``extends`` with two
bases, ``--set`` refusals and the nodes it creates, and plugin lookup when a name is claimed twice."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pyfu_registry.errors import PluginError, RecipeError
from pyfu_registry.interfaces import Head, PluginParams
from pyfu_registry.recipe import load_recipe
from pyfu_registry.recipe.loader import apply_override, load_recipe_data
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


# -- --set overrides: every refusal names its path -----------------------------------------------

def _data() -> dict:
    return {"train": {"stages": [{"name": "lidar"}, {"name": "camera"}], "seed": 0}, "model": {"head": None}}


@pytest.mark.parametrize("assignment, path, message", [
    ("train.stages[2].name=x", "train.stages[2]", "no list item 2 to override"),
    ("train.stages[2]=x", "train.stages[2]", "no list item 2 to override"),
    ("train.seed[0]=1", "train.seed[0]", "no list item 0 to override"),
    ("train.seed.value=1", "train.seed", "not a mapping"),
    ("train.seed.deeper.value=1", "train.seed", "not a mapping"),
    ("train.stages.name=x", "train.stages", "a list"),
    ("no_equals_sign", "--set", "is not of the form key.path=value"),
    ("=3", "--set", "is not of the form key.path=value"),
])
def test_override_refusals_name_the_path(assignment, path, message):
    with pytest.raises(RecipeError) as error:
        apply_override(_data(), assignment)
    problem = error.value.problems[0]
    assert problem.path == path and message in problem.message


def test_overrides_set_list_items_and_create_missing_nodes():
    data = _data()
    apply_override(data, "train.stages[1].name=fusion")
    apply_override(data, "train.stages[0]={name: lidar, iterations: 3}")
    apply_override(data, "model.head.params.channels=8")  # a null node becomes a mapping
    apply_override(data, "data.extra.list_of_things=[1, 2]")
    apply_override(data, "train.seed=")  # an empty value is null
    assert data["train"]["stages"] == [{"name": "lidar", "iterations": 3}, {"name": "fusion"}]
    assert data["model"]["head"] == {"params": {"channels": 8}}
    assert data["data"] == {"extra": {"list_of_things": [1, 2]}}
    assert data["train"]["seed"] is None
    with pytest.raises(RecipeError) as error:  # a missing node followed by an index is a new, empty list
        apply_override(data, "data.fresh[0]=1")
    assert error.value.problems[0].path == "data.fresh[0]" and data["data"]["fresh"] == []


def test_a_bad_override_names_the_recipe_file(tmp_path):
    path = _write(tmp_path / "r.yaml", {"extends": str(RECIPES / "demo_cpu.yaml")})
    with pytest.raises(RecipeError) as error:
        load_recipe(path, ["train.seed.value=1"])
    assert str(path) in str(error.value) and error.value.problems[0].path == "train.seed"
