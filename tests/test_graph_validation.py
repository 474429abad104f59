"""Static validation of the whole graph: specs propagate, problems name recipe paths."""

from pathlib import Path

import pytest
import torch

from pyfu_registry import build_model, load_recipe, validate_recipe
from pyfu_registry.errors import RecipeError
from pyfu_registry.specs import FeatureSpec

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

DEMOS = {"demo_cpu": "pfb_pfh", "demo_lidar_only": "lidar_only", "demo_late_fusion": "late_fusion",
         "demo_pfb": "pfb", "demo_irb": "pfb_pfh"}


def problems(recipe_path, overrides=()):
    with pytest.raises(RecipeError) as error:
        validate_recipe(load_recipe(recipe_path, list(overrides)))
    return {p.path: p for p in error.value.problems}


@pytest.mark.parametrize("name,variant", DEMOS.items())
def test_demo_recipes_validate_to_their_variant(name, variant):
    plan = validate_recipe(load_recipe(RECIPES / f"{name}.yaml"))
    assert plan.variant == variant


def test_plan_propagates_specs():
    plan = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml"))
    assert [m.grid_stride for m in plan.levels] == [(1, 1), (2, 8), (4, 16)]
    level0 = plan.levels[0]
    assert level0.primary == plan.lidar_spec.pyramid[0]
    # the camera tap aligned to the lidar tap's width; the block emits 0.75x the concatenation
    assert level0.block_input.features == FeatureSpec(2 * level0.primary.channels, (1, 1))
    assert [m.channels for m in plan.levels] == [48, 72, 96] and plan.neck_channels == 24
    assert plan.head_spec.features == FeatureSpec(24, (1, 1)) and plan.head_spec.late_fusion
    # lidar final (24) + camera final aligned to 24 -> 36; then + the head's 24 -> 45
    assert [(m.block_input.features.channels, m.channels) for m in plan.late] == [(48, 36), (60, 45)]
    assert plan.classifier_input == FeatureSpec(45, (1, 1))


def test_validation_allocates_no_weights(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("validation must not allocate parameters")

    monkeypatch.setattr(torch.nn.Parameter, "__new__", refuse)
    validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml"))


def test_unknown_plugin_suggests_close_names():
    found = problems(RECIPES / "demo_cpu.yaml", ["model.fusion.levels[1].block.name=brb_b"])
    assert "did you mean 'brb_bb'" in found["model.fusion.levels[1].block.name"].message


def test_plugin_of_the_wrong_kind_gets_a_hint():
    found = problems(RECIPES / "demo_cpu.yaml", ["model.head.name=irb"])
    assert "is a fusion_block, not a head" in found["model.head.name"].hint


def test_plugin_params_are_type_checked_with_paths():
    found = problems(RECIPES / "demo_cpu.yaml", ["model.fusion.levels[2].block.params={repeats: 2}",
                                                 "model.lidar_backbone.params.fpn_channels=wide"])
    assert "unknown option" in found["model.fusion.levels[2].block.params.repeats"].message
    assert "model.lidar_backbone.params.fpn_channels" in found


def test_grid_coarser_than_lidar_tap_is_rejected():
    found = problems(RECIPES / "demo_cpu.yaml", ["model.fusion.levels[0].grid_stride=[4,16]",
                                                 "model.fusion.levels[1].grid_stride=[4,16]",
                                                 "model.fusion.levels[2].grid_stride=[8,32]"])
    message = found["model.fusion.levels[0].grid_stride"].message
    assert "coarser than the lidar tap" in message and "32ch@2x8" in message


def test_grids_must_go_fine_to_coarse_by_integer_factors():
    found = problems(RECIPES / "demo_cpu.yaml", ["model.fusion.levels[2].grid_stride=[3,12]"])
    assert "multiple" in found["model.fusion.levels[2].grid_stride"].message


def test_too_many_levels_for_the_backbone_taps(write_recipe):
    levels = [{"grid_stride": [1, 2]}] + [{"grid_stride": s} for s in ([2, 4], [4, 8], [8, 16])]
    found = problems(write_recipe({"model": {"fusion": {"levels": levels}}}))
    assert "provides only 3 pyramid taps" in found["model.fusion.levels"].message


def test_class_count_must_match_the_dataset():
    found = problems(RECIPES / "demo_cpu.yaml", ["model.num_classes=19"])
    assert "data set 'synthetic'" in found["model.num_classes"].message


def test_structural_problems(write_recipe):
    found = problems(write_recipe({"model": {"camera_backbone": None}}))
    assert "model.camera_backbone" in found
    found = problems(write_recipe({"model": {"head": None}}))
    assert "needs a head" in found["model.head"].message
    found = problems(RECIPES / "demo_pfb.yaml", ["model.late_fusion={}"])
    assert "does not request late fusion" in found["model.late_fusion"].message
    found = problems(RECIPES / "demo_cpu.yaml", ["data.overlap.left=500"])
    assert "does not fit" in found["data.overlap"].message
    found = problems(RECIPES / "demo_lidar_only.yaml", ["train.stages[0].name=fusion"])
    assert "lidar-only" in found["train.stages[0]"].message


@pytest.mark.parametrize("name", DEMOS)
def test_built_model_keeps_the_plan(name):
    recipe = load_recipe(RECIPES / f"{name}.yaml", ["model.fusion.channels=8"] if DEMOS[name].startswith("pfb") else [])
    plan = validate_recipe(recipe)
    model = build_model(recipe).eval()
    h, w = plan.graph_input.range_hw
    out = model(torch.randn(1, 5, h, w), torch.randn(1, 3, *plan.graph_input.camera_hw),
                torch.rand(1, 3, *plan.crop.size) * 2 - 1)
    assert out.lidar_logits.shape == (1, 20, h, w)
    if plan.variant == "lidar_only":
        assert out.logits is None and model.fusion_network is None
    else:
        assert out.logits.shape == (1, 20, *plan.crop.size)
        assert out.camera_logits.shape == (1, 20, *plan.graph_input.camera_hw)
    fallback = model(torch.randn(1, 5, h, w))  # camera missing: the lidar backbone's own logits
    assert fallback.logits is None and fallback.lidar_logits.shape == (1, 20, h, w)


def test_camera_features_reach_the_fused_logits_only_through_the_mapping():
    recipe = load_recipe(RECIPES / "demo_pfb.yaml", ["model.fusion.channels=8"])
    model = build_model(recipe).eval()
    plan = validate_recipe(recipe)
    rng = torch.Generator().manual_seed(0)
    range_image = torch.randn(1, 5, *plan.graph_input.range_hw, generator=rng)
    camera_a = torch.randn(1, 3, *plan.graph_input.camera_hw, generator=rng)
    camera_b = torch.randn(1, 3, *plan.graph_input.camera_hw, generator=rng)
    empty = torch.zeros(1, 3, *plan.crop.size)  # no point lands in the image
    with torch.no_grad():
        same = model(range_image, camera_a, empty).logits, model(range_image, camera_b, empty).logits
        mapping = torch.rand(1, 3, *plan.crop.size) * 2 - 1
        mapping[:, 2] = 1.0
        different = model(range_image, camera_a, mapping).logits, model(range_image, camera_b, mapping).logits
    assert torch.allclose(*same)
    assert not torch.allclose(*different)
