"""Recipe loading: safe YAML, extends (deep merge), --set overrides, errors with paths."""

from pathlib import Path

import pytest
import yaml

from pyfu_registry.errors import RecipeError
from pyfu_registry.recipe import dump_recipe, load_recipe
from pyfu_registry.recipe.loader import deep_merge
from pyfu_registry.recipe.paths import format_path, parse_path

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def test_paths_round_trip():
    parts = ["model", "fusion", "levels", 1, "block"]
    assert format_path(parts) == "model.fusion.levels[1].block"
    assert parse_path("model.fusion.levels[1].block") == parts
    with pytest.raises(ValueError):
        parse_path("model..fusion")


def test_deep_merge_merges_mappings_and_replaces_lists():
    base = {"a": {"b": 1, "c": [1, 2]}, "d": 1}
    merged = deep_merge(base, {"a": {"c": [3]}, "e": 2})
    assert merged == {"a": {"b": 1, "c": [3]}, "d": 1, "e": 2}
    assert base["a"]["c"] == [1, 2]  # inputs untouched


def test_switching_plugin_drops_the_old_plugins_params():
    base = {"head": {"name": "pyramid_fusion", "params": {"late_fusion": True, "channels": 8}}}
    assert deep_merge(base, {"head": {"name": "lidar_semantic"}}) == {"head": {"name": "lidar_semantic"}}
    same = deep_merge(base, {"head": {"name": "pyramid_fusion", "params": {"channels": 16}}})
    assert same["head"]["params"] == {"late_fusion": True, "channels": 16}


def test_extends_chain_and_overrides(write_recipe):
    path = write_recipe({"model": {"fusion": {"channels": 16}}})
    recipe = load_recipe(path, ["model.fusion.levels[0].block.name=irb", "train.seed=7", "data.overlap.width=64"])
    assert recipe.name == "recipe"
    assert recipe.model.fusion.channels == 16
    assert recipe.model.fusion.levels[0].block.name == "irb"
    assert recipe.model.fusion.levels[1].block.name == "brb_bb"  # from the base
    assert recipe.train.seed == 7 and recipe.data.overlap.width == 64
    assert yaml.safe_load(dump_recipe(recipe))["model"]["fusion"]["channels"] == 16


def test_unknown_key_is_rejected_with_its_path(write_recipe):
    with pytest.raises(RecipeError) as error:
        load_recipe(write_recipe({"model": {"fusion": {"chanels": 16}}}))
    assert error.value.problems[0].path == "model.fusion.chanels"
    assert "unknown key" in error.value.problems[0].message


def test_override_type_is_checked():
    with pytest.raises(RecipeError) as error:
        load_recipe(RECIPES / "demo_cpu.yaml", ["train.seed=many"])
    assert error.value.problems[0].path == "train.seed"
    with pytest.raises(RecipeError) as error:
        load_recipe(RECIPES / "demo_cpu.yaml", ["model.fusion.levels[9].grid_stride=[2,2]"])
    assert "levels[9]" in str(error.value)
    with pytest.raises(RecipeError, match="key.path=value"):
        load_recipe(RECIPES / "demo_cpu.yaml", ["train.seed"])


def test_yaml_is_data_not_code(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("model: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(RecipeError, match="not valid YAML"):
        load_recipe(path)


def test_import_paths_are_not_plugin_names(write_recipe):
    with pytest.raises(RecipeError) as error:
        load_recipe(write_recipe({"model": {"head": {"name": "os.path.join"}}}))
    assert error.value.problems[0].path == "model.head.name"
    assert "import paths" in str(error.value)


def test_missing_base_and_cycles(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(RecipeError, match="cycle"):
        load_recipe(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("extends: nowhere.yaml\n")
    with pytest.raises(RecipeError, match="nowhere.yaml"):
        load_recipe(tmp_path / "c.yaml")
    with pytest.raises(RecipeError, match="cannot read"):
        load_recipe(tmp_path / "absent.yaml")


def test_checkpoint_urls_are_refused(write_recipe):
    with pytest.raises(RecipeError, match="local file paths"):
        load_recipe(write_recipe({"model": {"lidar_backbone": {"checkpoint": "https://example.org/w.pth"}}}))
