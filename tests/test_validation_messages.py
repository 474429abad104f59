"""Every problem static validation reports, exactly (path, message, hint, where it was set), one
row per check: the crop, the class counts, plugin names of the wrong kind, parameters, missing and
superfluous modules, the pyramid levels' grids and count, the neck's widths, the late fusion's
grid, the stages, loggers and precision. A check that no longer runs, or runs for one level only,
loses its row."""

from __future__ import annotations

from pathlib import Path

import pytest

from pyfu_registry.errors import RecipeError
from pyfu_registry.graph import validate_recipe
from pyfu_registry.recipe.loader import load_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"
LEVELS4 = ("model.fusion.levels=[{grid_stride: [1, 1], block: {name: brb_bb}}, {grid_stride: [2, 8], block: {name: "
           "brb_bb}}, {grid_stride: [4, 16], block: {name: brb_bb}}, {grid_stride: [8, 32], block: {name: brb_bb}}]")
STAGES = "train.stages=[{name: lidar, iterations: 1}, {name: camera, iterations: 1}, {name: fusion, iterations: 1}]"

CASES = [
    ("demo_cpu.yaml", ["data.overlap.top=30"], [
        "data.overlap: overlap crop 20x118 at (30, 197) does not fit the 32x512 range image (data.range_image) "
        "(set in --set data.overlap.top=30)"]),
    ("demo_cpu.yaml", ["model.num_classes=5"], [
        "model.num_classes: 5 classes, but data set 'synthetic' (data.dataset) has 20 (ignore class included) "
        "(set in --set model.num_classes=5)",
        "model.num_classes: the camera backbone would predict 5 classes, but the camera stage trains on the camera "
        "labels of data set 'synthetic', which have 20 (ignore class included) (set in --set model.num_classes=5)\n"
        "  hint: set model.camera_backbone.num_classes: 20"]),
    ("demo_cpu.yaml", ["model.lidar_backbone.name=irb"], [
        "model.lidar_backbone.name: no lidar_backbone named 'irb'; registered: efficientps_rv, small_rv, timm_rv "
        "(set in --set model.lidar_backbone.name=irb)\n  hint: 'irb' is a fusion_block, not a lidar_backbone"]),
    ("demo_cpu.yaml", ["model.camera_backbone.name=nosuch", "model.fusion.levels[0].block.name=nothere"], [
        "model.camera_backbone.name: no camera_backbone named 'nosuch'; registered: efficientps, pspnet, small_camera, "
        "timm_camera (set in --set model.camera_backbone.name=nosuch)",
        "model.fusion.levels[0].block.name: no fusion_block named 'nothere'; registered: brb_bb, irb "
        "(set in --set model.fusion.levels[0].block.name=nothere)"]),
    ("demo_cpu.yaml", ["model.fusion.levels[0].block.params.reduction=0"], [
        "model.fusion.levels[0].block.params.reduction: Input should be greater than or equal to 1 (got 0) of plugin "
        "pyfu-registry:brb_bb (set in --set model.fusion.levels[0].block.params.reduction=0)\n"
        "  hint: see `pyfu plugins show brb_bb` for its options"]),
    ("demo_cpu.yaml", ["model.fusion.levels[2].block.params.reductio=2"], [
        "model.fusion.levels[2].block.params.reductio: unknown option of plugin pyfu-registry:brb_bb; did you mean "
        "'reduction'? (set in --set model.fusion.levels[2].block.params.reductio=2)\n"
        "  hint: see `pyfu plugins show brb_bb` for its options"]),
    ("demo_cpu.yaml", ["model.camera_backbone=null"], [
        "model.camera_backbone: missing: model.fusion and model.late_fusion fuse camera features "
        "(set in --set model.camera_backbone=null)\n"
        "  hint: name a camera backbone, or remove model.fusion / model.late_fusion for a lidar-only model",
        "train.stages[1]: a camera stage needs model.camera_backbone"]),
    ("demo_cpu.yaml", ["model.head=null"], [
        "model.head: missing: the Pyramid Fusion Backbone (model.fusion) needs a head (set in --set model.head=null)\n"
        "  hint: use head: {name: pyramid_fusion} or {name: lidar_semantic}"]),
    ("demo_cpu.yaml", ["model.fusion=null"], [
        "model.head: a head aggregates the Pyramid Fusion Backbone's levels, but model.fusion is absent"]),
    ("demo_cpu.yaml", ["model.fusion.levels[0].grid_stride=[4,16]"], [
        "model.fusion.levels[0].grid_stride: output grid stride [4, 16] is coarser than the lidar tap "
        "model.lidar_backbone pyramid[0] (32ch@2x8) (set in --set model.fusion.levels[0].grid_stride=[4,16])\n"
        "  hint: fusion modules upsample lidar features; use a grid stride <= the tap's stride per axis",
        "model.fusion.levels[1].grid_stride: grid stride [2, 8] must be a multiple (per axis) of level 0's [4, 16]: "
        "levels go from fine to coarse for the two-way aggregation"]),
    ("demo_cpu.yaml", ["model.fusion.levels[0].grid_stride=[4,8]"], [
        "model.fusion.levels[0].grid_stride: output grid stride [4, 8] is coarser than the lidar tap "
        "model.lidar_backbone pyramid[0] (32ch@2x8) (set in --set model.fusion.levels[0].grid_stride=[4,8])\n"
        "  hint: fusion modules upsample lidar features; use a grid stride <= the tap's stride per axis",
        "model.fusion.levels[1].grid_stride: grid stride [2, 8] must be a multiple (per axis) of level 0's [4, 8]: "
        "levels go from fine to coarse for the two-way aggregation"]),
    ("demo_cpu.yaml", ["model.fusion.levels[2].grid_stride=[8,64]"], [
        "model.fusion.levels[2].grid_stride: output grid stride [8, 64] is coarser than the lidar tap "
        "model.lidar_backbone pyramid[2] (64ch@8x32) (set in --set model.fusion.levels[2].grid_stride=[8,64])\n"
        "  hint: fusion modules upsample lidar features; use a grid stride <= the tap's stride per axis"]),
    ("demo_cpu.yaml", ["model.fusion.levels[2].grid_stride=[3,16]"], [
        "model.fusion.levels[2].grid_stride: grid stride [3, 16] must be a multiple (per axis) of level 1's [2, 8]: "
        "levels go from fine to coarse for the two-way aggregation (set in --set model.fusion.levels[2].grid_stride=[3,16])"]),
    ("demo_cpu.yaml", ["model.fusion.levels[2].grid_stride=[2,4]"], [
        "model.fusion.levels[2].grid_stride: grid stride [2, 4] must be a multiple (per axis) of level 1's [2, 8]: "
        "levels go from fine to coarse for the two-way aggregation (set in --set model.fusion.levels[2].grid_stride=[2,4])"]),
    ("demo_cpu.yaml", [LEVELS4], [
        f"model.fusion.levels: 4 levels, but model.lidar_backbone provides only 3 pyramid taps (32ch@2x8, 48ch@4x16, "
        f"64ch@8x32) (set in --set {LEVELS4})",
        f"model.fusion.levels: 4 levels, but model.camera_backbone provides only 3 pyramid taps (24ch@4x4, 32ch@8x8, "
        f"48ch@16x16) (set in --set {LEVELS4})"]),
    ("demo_cpu.yaml", ["model.fusion.levels=[]"], [
        "model.fusion.levels: the Pyramid Fusion Backbone needs at least one level (set in --set model.fusion.levels=[])"]),
    ("demo_cpu.yaml", ["model.head.params.dpc_levels=9"], [
        "model.head: pyfu-registry:pyramid_fusion refuses its input HeadInput(pyramid=(FeatureSpec(channels=24, "
        "stride=(1, 1)), FeatureSpec(channels=24, stride=(2, 8)), FeatureSpec(channels=24, stride=(4, 16)))): "
        "dpc_levels=9 but the pyramid has 3 level(s) (set in --set model.head.params.dpc_levels=9)"]),
    ("demo_pfb.yaml", ["model.late_fusion={block: {name: brb_bb}}"], [
        "model.late_fusion: is configured, but head pyfu-registry:lidar_semantic does not request late fusion "
        "(set in --set model.late_fusion={block: {name: brb_bb}})\n  hint: remove model.late_fusion (set it to null)"]),
    ("demo_cpu.yaml", ["model.late_fusion.grid_stride=[1,1]"], [
        "model.late_fusion.grid_stride: is used only for late fusion alone: with model.fusion the late-fusion modules "
        "work on the finest PFB level's grid (set in --set model.late_fusion.grid_stride=[1,1])\n"
        "  hint: remove model.late_fusion.grid_stride, or set model.fusion.levels[0].grid_stride"]),
    ("demo_cpu.yaml", ["model.fusion.neck.laterals=false", "model.fusion.channels=null"], [
        "model.fusion.neck: without laterals the fused levels enter the two-way FPN as they are, so they need one width "
        "equal to neck.channels 24; got level 0: 48, level 1: 72, level 2: 96 (set in --set model.fusion.neck.laterals=false)\n"
        "  hint: set model.fusion.neck.laterals: true, or a fixed width model.fusion.channels"]),
    ("demo_cpu.yaml", ["model.fusion.neck.laterals=false", "model.fusion.channels=24", "model.fusion.neck.channels=16"], [
        "model.fusion.neck: without laterals the fused levels enter the two-way FPN as they are, so they need one width "
        "equal to neck.channels 16; got level 0: 24, level 1: 24, level 2: 24 (set in --set model.fusion.neck.channels=16)\n"
        "  hint: set model.fusion.neck.laterals: true, or a fixed width model.fusion.channels"]),
    ("demo_cpu.yaml", ["model.fusion.neck.laterals=false", "model.fusion.neck.channels=null", "model.fusion.channels=null"], [
        "model.fusion.neck: without laterals the fused levels enter the two-way FPN as they are, so they need one width; "
        "got level 0: 48, level 1: 72, level 2: 96 (set in --set model.fusion.neck.channels=null)\n"
        "  hint: set model.fusion.neck.laterals: true, or a fixed width model.fusion.channels"]),
    ("demo_cpu.yaml", ["model.lidar_backbone.num_classes=7"], [
        "model.lidar_backbone.num_classes: 7 classes, but the lidar backbone trains on the point labels' 20 "
        "(model.num_classes) (set in --set model.lidar_backbone.num_classes=7)\n"
        "  hint: remove it (the lidar backbone always uses model.num_classes) or make the two equal"]),
    ("demo_cpu.yaml", ["model.camera_backbone.num_classes=7"], [
        "model.camera_backbone.num_classes: the camera backbone would predict 7 classes, but the camera stage trains "
        "on the camera labels of data set 'synthetic', which have 20 (ignore class included) "
        "(set in --set model.camera_backbone.num_classes=7)\n  hint: set model.camera_backbone.num_classes: 20"]),
    ("demo_lidar_only.yaml", [STAGES], [
        f"train.stages[1]: a camera stage needs model.camera_backbone (set in --set {STAGES})",
        f"train.stages[2]: a fusion stage needs model.fusion or model.late_fusion (this recipe is lidar-only) "
        f"(set in --set {STAGES})"]),
    ("demo_cpu.yaml", ["train.loggers=[{name: nosuch}]"], [
        "train.loggers[0].name: no logger named 'nosuch'; registered: mlflow, tensorboard "
        "(set in --set train.loggers=[{name: nosuch}])"]),
    ("demo_cpu.yaml", ["train.precision=fp16", "train.device=cpu"], [
        "train.precision: fp16 needs a CUDA device (autocast + gradient scaler), but train.device is cpu "
        "(set in --set train.precision=fp16)\n  hint: use bf16 or fp32 on the CPU"]),
]


@pytest.mark.parametrize("recipe, sets, problems", CASES, ids=[" ".join(c[1])[:60] for c in CASES])
def test_each_problem_is_reported_exactly(recipe, sets, problems) -> None:
    with pytest.raises(RecipeError) as refused:
        validate_recipe(load_recipe(RECIPES / recipe, sets))
    assert [str(p) for p in refused.value.problems] == problems


def test_with_a_broken_backbone_every_other_plugin_reference_is_still_checked() -> None:
    with pytest.raises(RecipeError) as refused:
        validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", [
            "model.lidar_backbone.name=nosuch", "model.head.name=nohead", "model.late_fusion.block.name=noblock",
            "model.fusion.levels[1].block.name=nolevel"]))
    assert [p.path for p in refused.value.problems] == [
        "model.lidar_backbone.name", "model.fusion.levels[1].block.name", "model.head.name",
        "model.late_fusion.block.name"]


def test_a_plugin_another_distribution_shadows_is_named_qualified_in_the_hint() -> None:
    from pyfu_plugins.fusion.brb_bb import BottleneckBasicFusion
    from pyfu_registry.registry import Registry

    from test_registry import plugin_module, source

    class Shadowed(BottleneckBasicFusion):
        pass

    registry = Registry.discover(disabled=())
    registry.register_module(plugin_module("m_acme", Shadowed), source("acme_blocks", "acme", "1.0"))
    with pytest.raises(RecipeError) as refused:
        validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", ["model.fusion.levels[0].block.name=acme:brb_bb",
                                                                "model.fusion.levels[0].block.params.reduction=0"]),
                        registry)
    assert refused.value.problems[0].hint == "see `pyfu plugins show acme:brb_bb` for its options"


def test_late_fusion_plans_in_either_order_on_the_finest_grid() -> None:
    from pyfu_registry.recipe.paths import format_path
    from pyfu_registry.specs import FeatureSpec

    coarse = ["model.fusion.levels[0].grid_stride=[2,8]"]
    plan = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", coarse))
    decoders, pyramid = plan.late
    assert (decoders.name, pyramid.name) == ("late_fusion.decoders", "late_fusion.pyramid")
    assert {format_path(m.path) for m in plan.late} == {"model.late_fusion"}
    assert decoders.grid_stride == pyramid.grid_stride == (2, 8) and plan.classifier_input.stride == (2, 8)
    assert pyramid.primary == FeatureSpec(decoders.channels, (2, 8)) and pyramid.align_channels is None
    head_first = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", [*coarse, "model.late_fusion.order=head_first"]))
    camera, lidar = head_first.late
    assert (camera.name, camera.primary_source, camera.secondary_source) == ("late_fusion.camera", "head",
                                                                             "camera_backbone.final")
    assert (lidar.name, lidar.primary_source, lidar.secondary_source) == ("late_fusion.lidar", "previous",
                                                                          "lidar_backbone.final")
    assert lidar.primary == FeatureSpec(camera.channels, (2, 8)) and lidar.grid_stride == (2, 8)
    alone = validate_recipe(load_recipe(RECIPES / "demo_late_fusion.yaml"))
    assert alone.late[0].grid_stride == (1, 1) and alone.classifier_input.stride == (1, 1)


def test_the_necks_width_is_its_own_or_the_finest_levels_and_one_shared_width_needs_no_laterals() -> None:
    plan = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", ["model.fusion.neck.channels=null"]))
    assert plan.neck_channels == plan.levels[0].channels == 48 and plan.levels[1].channels == 72
    assert validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml")).neck_channels == 24
    shared = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", [
        "model.fusion.neck.laterals=false", "model.fusion.channels=24", "model.fusion.neck.channels=null"]))
    assert shared.neck_channels == 24
    same = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", [
        "model.fusion.neck.laterals=false", "model.fusion.channels=24", "model.fusion.neck.channels=24"]))
    assert same.neck_channels == 24


def test_a_fusion_blocks_input_names_its_primary_width_and_a_tiny_width_rounds_up_to_one_channel() -> None:
    plan = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml"))
    assert [m.block_input.primary_channels for m in plan.levels] == [32, 48, 64]  # the lidar taps'
    assert plan.late[0].block_input.primary_channels == 24  # the lidar decoder's final features
    tiny = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", ["model.fusion.channels=null",
                                                                    "model.fusion_module.width=0.001"]))
    assert [m.channels for m in tiny.levels] == [1, 1, 1]


def _problems(recipe: str, sets: list[str]) -> list[str]:
    with pytest.raises(RecipeError) as refused:
        validate_recipe(load_recipe(RECIPES / recipe, sets))
    assert str(refused.value).startswith(f"recipe {RECIPES / recipe} is invalid ("), str(refused.value)
    return [str(p) for p in refused.value.problems]


def test_the_camera_label_checks_name_their_source() -> None:
    from pyfu_registry.data import label_config

    assert _problems("demo_cpu.yaml", ["data.camera_root=/nonexistent/kitti", "model.camera_backbone.num_classes=7"]) == [
        "model.camera_backbone.num_classes: the camera backbone would predict 7 classes, but the camera stage trains "
        "on the camera labels of data.camera_root (KITTI semantic), which have 20 (ignore class included) "
        "(set in --set model.camera_backbone.num_classes=7)\n  hint: set model.camera_backbone.num_classes: 20"]
    resources = Path(label_config.__file__).parent / "resources"
    assert _problems("demo_cpu.yaml", ["data.label_config=nosuch"]) == [
        f"data.label_config: the camera stage's label set cannot be read: {resources / 'nosuch.yaml'}: label "
        "configuration not found (set in --set data.label_config=nosuch)"]
    # without a camera stage (the camera trains inside the fusion stage) its classes are not the camera labels'
    validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", [
        "model.camera_backbone.num_classes=7",
        "train.stages=[{name: lidar, iterations: 1}, {name: fusion, iterations: 1, train_camera: true}]"]))


def test_late_fusion_alone_needs_a_camera_and_fp16_needs_cuda_on_any_cpu_device() -> None:
    assert _problems("demo_late_fusion.yaml", ["model.camera_backbone=null"])[0] == (
        "model.camera_backbone: missing: model.fusion and model.late_fusion fuse camera features "
        "(set in --set model.camera_backbone=null)\n"
        "  hint: name a camera backbone, or remove model.fusion / model.late_fusion for a lidar-only model")
    assert _problems("demo_cpu.yaml", ["train.precision=fp16", "train.device=cpu:0"])[0].startswith(
        "train.precision: fp16 needs a CUDA device")
    validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", ["train.precision=bf16", "train.device=cpu"]))


def test_a_plugin_whose_static_side_raises_or_breaks_its_kind_is_named_at_its_path() -> None:
    from pyfu_plugins.fusion.brb_bb import BottleneckBasicFusion
    from pyfu_registry.registry import Registry
    from pyfu_registry.specs import FeatureSpec

    from test_registry import plugin_module, source

    class Raises(BottleneckBasicFusion):
        name = "raises"

        def output_spec(self, params, input_spec):
            raise KeyError("width")

    class Coarser(BottleneckBasicFusion):
        name = "coarser"

        def output_spec(self, params, input_spec):
            return FeatureSpec(input_spec.out_channels, (2, 2))

    registry = Registry.discover(disabled=())
    registry.register_module(plugin_module("m_liars", Raises, Coarser), source("liars", "acme", "1.0"))
    with pytest.raises(RecipeError) as refused:
        validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", ["model.fusion.levels[0].block.name=raises",
                                                                "model.fusion.levels[1].block.name=coarser"]),
                        registry)
    raised, coarser = refused.value.problems[:2]
    assert (raised.path, coarser.path) == ("model.fusion.levels[0].block", "model.fusion.levels[1].block")
    assert raised.message.startswith("acme:raises.output_spec raised KeyError: 'width'")
    assert coarser.message.startswith("acme:coarser declares an output its kind does not allow: ")
