"""Paper fidelity beyond the backbones' shapes: the LF baseline is one fusion module (Table I),
the PFH keeps its two; checked on the paper recipe statically and on the assembled model."""

from __future__ import annotations

from pathlib import Path

import torch

from pyfu_registry import build_model, load_recipe, validate_recipe
from pyfu_registry.graph.summary import graph_nodes

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "recipes" / "paper"


def test_late_fusion_baseline_is_one_module() -> None:
    """Table I's LF row: the authors' first late-fusion module (lidar final + camera final) alone."""
    plan = validate_recipe(load_recipe(PAPER / "semantic_kitti_late_fusion.yaml"))
    assert plan.variant == "late_fusion"
    assert [m.name for m in plan.late] == ["late_fusion.decoders"]
    (module,) = plan.late
    # Primary: the lidar decoder's final features; secondary: the camera's final features.
    assert module.primary == plan.lidar_spec.final and not module.primary_on_grid
    assert module.secondary == plan.camera_spec.final and module.secondary_is_camera
    assert module.grid_stride == (1, 1) and module.align_channels == plan.lidar_spec.final.channels
    assert [n.name for n in graph_nodes(plan) if n.name.startswith("late_fusion")] == ["late_fusion.decoders"]


def test_pfh_late_fusion_follows_the_authors_order() -> None:
    """The authors' EffPSFusionNet: (lidar final, IRB(camera final)) first, then (that, head S) without IRB."""
    plan = validate_recipe(load_recipe(PAPER / "semantic_kitti_pfb_pfh_pspnet.yaml"))
    first, second = plan.late
    assert (first.primary_source, first.secondary_source) == ("lidar_backbone.final", "camera_backbone.final")
    assert first.align_channels == 192 and first.block_input.features.channels == 384 and first.channels == 288
    assert (second.primary_source, second.secondary_source) == ("previous", "head")
    assert second.align_channels is None and not second.secondary_is_camera
    assert second.block_input.features.channels == 576 and second.channels == 432
    assert plan.classifier_input.channels == 432 and plan.classifier_input.stride == (1, 1)


def test_pfh_head_first_order_stays_an_option() -> None:
    recipe = load_recipe(PAPER / "semantic_kitti_pfb_pfh_brb_bb.yaml", overrides=["model.late_fusion.order=head_first"])
    plan = validate_recipe(recipe)
    assert [(m.primary_source, m.secondary_source) for m in plan.late] == [
        ("head", "camera_backbone.final"), ("previous", "lidar_backbone.final")]
    assert all(m.align_channels is not None for m in plan.late)


def test_late_fusion_model_has_one_module_and_runs() -> None:
    recipe = load_recipe(ROOT / "recipes" / "demo_late_fusion.yaml")
    torch.manual_seed(0)
    model = build_model(recipe).eval()
    assert len(model.fusion_network.late_fusion) == 1
    data = recipe.data
    crop = model.crop
    mapping = torch.cat([torch.rand(1, 2, crop.height, crop.width) * 2 - 1, torch.ones(1, 1, crop.height, crop.width)], 1)
    with torch.no_grad():
        out = model(torch.randn(1, 5, data.range_image.height, data.range_image.width),
                    torch.randn(1, 3, data.camera_image.height, data.camera_image.width), mapping)
    assert tuple(out.logits.shape) == (1, recipe.model.num_classes, crop.height, crop.width)


def test_aligning_irb_has_no_spatial_kernel() -> None:
    """The authors' IRB (make_inv_block): every kernel 1x1, hidden = its input width, no skip;
    PSPNet's 2048-channel tap aligned to the lidar tap's 112 channels."""
    with torch.device("meta"):
        model = build_model(load_recipe(PAPER / "semantic_kitti_pfb_pfh_pspnet.yaml"))
    align = model.fusion_network.pfb.fusion_modules[2].align
    convs = [m for m in align.modules() if isinstance(m, torch.nn.Conv2d)]
    assert all(c.kernel_size == (1, 1) for c in convs)
    assert [(c.in_channels, c.out_channels) for c in convs] == [(2048, 2048), (2048, 2048), (2048, 112)]
    assert align.shortcut is None
    assert sum(p.numel() for p in align.parameters()) == 4_434_144


#: The authors' EffPSFusionNet (PSPNet camera), part by part (shared/research/authors_code.md §3):
#: IRB + block per PFB level, the two-way FPN, the head, the two late-fusion modules, classifier
#: (432 -> 20 here: 19 classes + the ignore logit, 433 more than their 432 -> 19).
AUTHORS_PARTS = {
    "pfb.level0": 277_040 + 36_840, "pfb.level1": 1_094_736 + 101_880, "pfb.level2": 4_434_144 + 795_312,
    "pfb.aggregation": 1_100_160, "head": 393_408,
    "late_fusion.decoders": 17_584_512 + 2_334_912, "late_fusion.pyramid": 5_251_104, "classifier": 8_660,
}


def test_pspnet_recipe_builds_the_authors_network_part_by_part() -> None:
    from pyfu_registry.graph.summary import graph_summary

    summary = graph_summary(validate_recipe(load_recipe(PAPER / "semantic_kitti_pfb_pfh_pspnet.yaml")))
    nodes = {n["name"]: n for n in summary["nodes"]}
    assert {name: nodes[name]["parameters"] for name in AUTHORS_PARTS} == AUTHORS_PARTS
    trained = sum(AUTHORS_PARTS.values())
    assert abs(trained - 33_412_275) / 33_412_275 < 0.01
    assert nodes["camera_backbone"]["parameters"] == 46_822_336 + 4096 * 20 + 20  # deep-base R101 + PPM + classifier
    assert nodes["lidar_backbone"]["outputs"]["final"]["channels"] == 192
    levels = [nodes[f"pfb.level{k}"]["outputs"]["fused"] for k in range(3)]
    assert [tuple(lv["stride"]) for lv in levels] == [(1, 1), (1, 4), (2, 8)]
    assert [lv["channels"] for lv in levels] == [36, 60, 168]
    assert nodes["classifier"]["outputs"]["logits"]["stride"] == [1, 1]


def test_fused_point_set_is_crop_and_camera() -> None:
    """Points in the camera image but outside the crop count in ``points_camera_fov`` only."""
    from pyfu_registry.evaluate import ScanPrediction, point_in_crop, point_sets
    from pyfu_registry.specs import Crop

    crop = Crop(1, 2, 2, 3)
    px, py = torch.tensor([2, 4, 5, 3, 3]), torch.tensor([1, 2, 2, 0, 1])
    in_view = torch.tensor([True, True, True, True, False])
    labels = torch.tensor([1, 2, 0, 3, 4])
    scan = ScanPrediction({}, None, None, None, None, in_view & point_in_crop(px, py, crop), 0,
                          {"point_in_fov": in_view[None]})
    sets = point_sets(scan, labels)
    assert sets["points"].tolist() == [True, True, False, False, False]
    assert sets["points_camera_fov"].tolist() == [True, True, False, True, False]


def test_the_previous_form_stays_a_recipe_away() -> None:
    """benchmarks/previous_form.sets rebuilds the graph used before the authors' code was followed
    (grids (1,2)/(2,4)/(4,8), 128 everywhere, 3x3 IRBs, head first): 5,752,596 trained parameters."""
    from pyfu_registry.graph.summary import graph_summary

    lines = (ROOT / "benchmarks" / "previous_form.sets").read_text().splitlines()
    sets = [line for line in lines if line.strip() and not line.startswith("#")]
    summary = graph_summary(validate_recipe(load_recipe(PAPER / "semantic_kitti_pfb_pfh_pspnet.yaml", sets)))
    nodes = {n["name"]: n["parameters"] for n in summary["nodes"]}
    assert summary["parameters"] == 73_357_504
    assert summary["parameters"] - nodes["lidar_backbone"] - nodes["camera_backbone"] == 5_752_596
