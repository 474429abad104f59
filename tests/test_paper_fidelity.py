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
    plan = validate_recipe(load_recipe(PAPER / "semantic_kitti_late_fusion.yaml"))
    assert plan.variant == "late_fusion"
    assert [m.name for m in plan.late] == ["late_fusion.camera"]
    (module,) = plan.late
    # Primary: the lidar decoder's final features; secondary: the camera's final features.
    assert module.primary == plan.lidar_spec.final and not module.primary_on_grid
    assert module.secondary == plan.camera_spec.final and module.secondary_is_camera
    assert [n.name for n in graph_nodes(plan) if n.name.startswith("late_fusion")] == ["late_fusion.camera"]


def test_pfh_keeps_two_late_fusion_modules() -> None:
    plan = validate_recipe(load_recipe(PAPER / "semantic_kitti_pfb_pfh_brb_bb.yaml"))
    assert [m.name for m in plan.late] == ["late_fusion.camera", "late_fusion.lidar"]
    assert plan.late[1].secondary == plan.lidar_spec.final and not plan.late[1].secondary_is_camera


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


def test_aligning_irb_expands_relative_to_its_output() -> None:
    """PSPNet's 2048-channel tap aligned to 128 channels: 4 x 128 hidden, not 4 x 2048."""
    with torch.device("meta"):
        model = build_model(load_recipe(PAPER / "pandaset_pfb_pspnet.yaml"))
    align = model.fusion_network.pfb.fusion_modules[2].align
    first = next(m for m in align.modules() if isinstance(m, torch.nn.Conv2d))
    assert (first.in_channels, first.out_channels) == (2048, 4 * 128)
    assert sum(p.numel() for p in align.parameters()) < 2_000_000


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
