"""The paper's recipes (Tables I-III): every row parses and validates statically, carries the
paper's geometry and hyper-parameters, and the full SemanticKITTI model runs on the meta device."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pyfu_registry import build_model, load_recipe, validate_recipe

PAPER = Path(__file__).resolve().parents[1] / "recipes" / "paper"

#: recipe -> (graph variant, camera backbone, fusion block, head) per paper table row.
ROWS = {
    "semantic_kitti_lidar_only": ("lidar_only", None, None, None),
    "semantic_kitti_late_fusion": ("late_fusion", "efficientps", None, None),
    "semantic_kitti_pfb_brb_bb": ("pfb", "efficientps", "brb_bb", "lidar_semantic"),
    "semantic_kitti_pfb_pfh_brb_bb": ("pfb_pfh", "efficientps", "brb_bb", "pyramid_fusion"),
    "semantic_kitti_camera": ("pfb_pfh", "efficientps", "brb_bb", "pyramid_fusion"),  # shared camera stage
    "semantic_kitti_pfb_irb1": ("pfb", "efficientps", "irb", "lidar_semantic"),
    "semantic_kitti_pfb_irb2": ("pfb", "efficientps", "irb", "lidar_semantic"),
    "semantic_kitti_pfb_pfh_irb2": ("pfb_pfh", "efficientps", "irb", "pyramid_fusion"),
    "semantic_kitti_pfb_pfh_pspnet": ("pfb_pfh", "pspnet", "brb_bb", "pyramid_fusion"),
    "pandaset_lidar_only": ("lidar_only", None, None, None),
    "pandaset_pfb_efficientps": ("pfb", "efficientps", "brb_bb", "lidar_semantic"),
    "pandaset_pfb_pfh_efficientps": ("pfb_pfh", "efficientps", "brb_bb", "pyramid_fusion"),
    "pandaset_pfb_pfh_efficientps_downsample": ("pfb_pfh", "efficientps", "brb_bb", "pyramid_fusion"),
    "pandaset_pfb_pspnet": ("pfb", "pspnet", "brb_bb", "lidar_semantic"),
    "pandaset_pfb_pfh_pspnet": ("pfb_pfh", "pspnet", "brb_bb", "pyramid_fusion"),
}


def test_every_paper_recipe_is_listed() -> None:
    found = {p.stem for p in PAPER.glob("*.yaml")} - {"semantic_kitti_base", "pandaset_base"}
    assert found == set(ROWS)


@pytest.mark.parametrize("name", sorted(ROWS))
def test_recipe_parses_and_validates(name: str) -> None:
    variant, camera, block, head = ROWS[name]
    recipe = load_recipe(PAPER / f"{name}.yaml")
    assert recipe.name == name
    model = recipe.model
    assert model.lidar_backbone.name == "efficientps_rv"
    assert (model.camera_backbone.name if model.camera_backbone else None) == camera
    assert (model.head.name if model.head else None) == head
    if block is not None:
        assert {level.block.name for level in model.fusion.levels} == {block}
        assert [tuple(level.grid_stride) for level in model.fusion.levels] == [(1, 1), (1, 4), (2, 8)]
    plan = validate_recipe(recipe)
    assert plan.variant == variant
    assert [p.stride for p in plan.lidar_spec.pyramid] == [(1, 4), (2, 8), (4, 16)]


def test_fusion_block_parameters_per_row() -> None:
    def repeats(name: str) -> set[int]:
        return {lvl.block.params.get("repeats", 1) for lvl in load_recipe(PAPER / f"{name}.yaml").model.fusion.levels}

    assert repeats("semantic_kitti_pfb_irb1") == {1}
    assert repeats("semantic_kitti_pfb_irb2") == {2} == repeats("semantic_kitti_pfb_pfh_irb2")
    late = load_recipe(PAPER / "semantic_kitti_pfb_pfh_irb2.yaml").model.late_fusion
    assert late.block.name == "irb" and late.block.params == {"repeats": 2}
    lf = load_recipe(PAPER / "semantic_kitti_late_fusion.yaml").model
    assert lf.fusion is None and lf.head is None and lf.late_fusion is not None


def _stages(name: str) -> dict:
    return {s.name: s for s in load_recipe(PAPER / f"{name}.yaml").train.stages}


def test_semantic_kitti_geometry_and_stages() -> None:
    recipe = load_recipe(PAPER / "semantic_kitti_pfb_pfh_brb_bb.yaml")
    data = recipe.data
    assert (data.range_image.height, data.range_image.width) == (64, 2048)
    assert (data.range_image.fov_up_deg, data.range_image.fov_down_deg) == (3.0, -25.0)
    assert (data.camera_image.height, data.camera_image.width) == (376, 1241)
    crop = data.overlap.crop()
    assert (crop.height, crop.width) == (45, 485) and crop.left == (2048 - 485) // 2 and crop.top == 0
    assert recipe.model.num_classes == 20
    # The table in order: lidar-only row -> shared camera stage -> each fusion row's fusion stage.
    lidar, camera = _stages("semantic_kitti_lidar_only")["lidar"], _stages("semantic_kitti_camera")["camera"]
    assert list(_stages("semantic_kitti_pfb_pfh_brb_bb")) == ["fusion"]
    fusion = _stages("semantic_kitti_pfb_pfh_brb_bb")["fusion"]
    assert (lidar.batch_size, lidar.optimizer.name, lidar.optimizer.lr, lidar.crop) == (16, "sgd", 0.07, (64, 1024))
    assert (camera.batch_size, camera.optimizer.lr, camera.crop, camera.blur, camera.rotation_deg) == (
        4, 0.0007, (300, 600), 0.5, 5.0)
    assert camera.init_from == "runs/paper/semantic_kitti_lidar_only/lidar"
    assert (fusion.batch_size, fusion.optimizer.lr, fusion.crop, fusion.flip) == (16, 0.07, None, 0.5)
    for row in ROWS:
        if row.startswith("semantic_kitti") and ROWS[row][1] == "efficientps" and row != "semantic_kitti_camera":
            assert _stages(row)["fusion"].init_from == "runs/paper/semantic_kitti_camera/camera", row
    assert all(s.optimizer.weight_decay == 1e-4 for s in (lidar, camera, fusion))
    psp = _stages("semantic_kitti_pfb_pfh_pspnet")
    assert list(psp) == ["camera", "fusion"] and psp["camera"].optimizer.lr == 0.0001
    assert psp["camera"].init_from == "runs/paper/semantic_kitti_lidar_only/lidar" and psp["fusion"].init_from is None


def test_pandaset_geometry_and_stages() -> None:
    recipe = load_recipe(PAPER / "pandaset_pfb_pfh_efficientps.yaml")
    data = recipe.data
    assert data.dataset == "pandaset" and recipe.model.num_classes == 15
    assert (data.range_image.height, data.range_image.fov_up_deg, data.range_image.fov_down_deg) == (64, 15.0, -25.0)
    crop = data.overlap.crop()
    # The paper's 61 x 266: 61 Pandar64 lasers, 262 columns of camera widened to be centred (docs/pandaset.md).
    assert (crop.top, crop.height, crop.width) == (1, 61, 276) and 2 * crop.left + crop.width == data.range_image.width
    assert data.range_image.beam_table == "pandar64" and data.range_image.forward_axis is None
    assert len(data.train_sequences) == 65 and len(data.valid_sequences) == 11
    assert not set(data.train_sequences) & set(data.valid_sequences)
    lidar = _stages("pandaset_lidar_only")["lidar"]
    assert (lidar.optimizer.name, lidar.optimizer.lr) == ("adam", 0.001)
    stages = {s.name: s for s in recipe.train.stages}
    assert list(stages) == ["fusion"]  # no camera labels on PandaSet; the lidar stage is the lidar-only row's
    fusion = stages["fusion"]
    assert (fusion.batch_size, fusion.optimizer.name, fusion.optimizer.lr) == (8, "adam", 0.001)
    assert fusion.train_camera and fusion.camera_lr == 0.0001
    assert fusion.init_from == "runs/paper/pandaset_lidar_only/lidar"
    psp = load_recipe(PAPER / "pandaset_pfb_pfh_pspnet.yaml")
    assert psp.model.camera_backbone.params["extra_downsample"] is True
    assert {s.name: s for s in psp.train.stages}["fusion"].camera_lr == 0.001
    assert {s.name: s for s in psp.train.stages}["fusion"].init_from == "runs/paper/pandaset_lidar_only/lidar"
    down = load_recipe(PAPER / "pandaset_pfb_pfh_efficientps_downsample.yaml")
    assert down.model.camera_backbone.params == {"extra_downsample": True}
    assert load_recipe(PAPER / "pandaset_pfb_pfh_efficientps.yaml").model.camera_backbone.params == {}


def test_full_semantic_kitti_model_on_meta() -> None:
    recipe = load_recipe(PAPER / "semantic_kitti_pfb_pfh_brb_bb.yaml")
    with torch.device("meta"):
        model = build_model(recipe).eval()
        crop = model.crop
        out = model(torch.empty(1, 5, 64, 2048), torch.empty(1, 3, 376, 1241),
                    torch.zeros(1, 3, crop.height, crop.width))
    assert tuple(out.logits.shape) == (1, 20, 45, 485)
    assert tuple(out.lidar_logits.shape) == (1, 20, 64, 2048)
    assert tuple(out.camera_logits.shape) == (1, 20, 376, 1241)
