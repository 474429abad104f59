"""``pyfu graph``'s data, per variant of the demo recipes, written from docs/architecture.md: the
nodes in order, every edge (which output feeds which module), the sizes on each grid, and the
parameter counts, which must be those of the model the recipe builds."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pyfu_registry.graph import validate_recipe
from pyfu_registry.graph.assemble import assemble
from pyfu_registry.graph.summary import graph_summary
from pyfu_registry.recipe.loader import load_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"

BACKBONES = [("range_image", "lidar_backbone"), ("camera_image", "camera_backbone")]
PFB = [edge for k in range(3) for edge in ((f"lidar_backbone.pyramid[{k}]", f"pfb.level{k}"),
                                           (f"camera_backbone.pyramid[{k}]", f"pfb.level{k}"),
                                           ("mapping", f"pfb.level{k}"))]
AGGREGATION = [(f"pfb.level{k}.fused", "pfb.aggregation") for k in range(3)]
HEAD = [(f"pfb.aggregation.level{k}", "head") for k in range(3)]
# decoders_first: A1 fuses the lidar decoder's final features with the camera decoder's (through
# the mapping), A2 fuses A1 with the head's features; the classifier reads the last one.
DECODERS = [("lidar_backbone.final", "late_fusion.decoders"), ("camera_backbone.final", "late_fusion.decoders"),
            ("mapping", "late_fusion.decoders")]
PYRAMID = [("late_fusion.decoders.fused", "late_fusion.pyramid"), ("head.features", "late_fusion.pyramid")]

VARIANTS = {
    "demo_lidar_only.yaml": ("lidar_only", [("range_image", "lidar_backbone")]),
    "demo_late_fusion.yaml": ("late_fusion", [*BACKBONES, *DECODERS, ("late_fusion.decoders.fused", "classifier")]),
    "demo_pfb.yaml": ("pfb", [*BACKBONES, *PFB, *AGGREGATION, *HEAD, ("head.features", "classifier")]),
    "demo_cpu.yaml": ("pfb_pfh", [*BACKBONES, *PFB, *AGGREGATION, *HEAD, *DECODERS, *PYRAMID,
                                  ("late_fusion.pyramid.fused", "classifier")]),
}


def _summary(name: str):
    plan = validate_recipe(load_recipe(RECIPES / name))
    return plan, graph_summary(plan)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_every_edge_of_each_variant(name) -> None:
    variant, edges = VARIANTS[name]
    _, summary = _summary(name)
    assert summary["variant"] == variant
    assert [(e["from"], e["to"]) for e in summary["edges"]] == edges
    targets = list(dict.fromkeys(to for _, to in edges))
    assert [n["name"] for n in summary["nodes"]] == targets  # a node per module, in the order they run


@pytest.mark.parametrize("name", list(VARIANTS))
def test_parameter_counts_are_those_of_the_built_model(name) -> None:
    plan, summary = _summary(name)
    model = assemble(plan, load_checkpoints=False)
    modules = {"lidar_backbone": "lidar_backbone", "camera_backbone": "camera_backbone", "head": "fusion_network.head",
               "pfb.aggregation": "fusion_network.pfb.neck", "classifier": "fusion_network.classifier",
               **{f"pfb.level{k}": f"fusion_network.pfb.fusion_modules.{k}" for k in range(3)},
               "late_fusion.decoders": "fusion_network.late_fusion.0", "late_fusion.pyramid": "fusion_network.late_fusion.1"}
    for node in summary["nodes"]:
        module = model.get_submodule(modules[node["name"]])
        assert node["parameters"] == sum(p.numel() for p in module.parameters()) > 0, node["name"]
    assert summary["parameters"] == sum(p.numel() for p in model.parameters())


def test_sizes_follow_each_grid_and_the_classifier_covers_the_crop() -> None:
    _, summary = _summary("demo_cpu.yaml")
    assert summary["input"] == {"range_image": [32, 512], "camera_image": [96, 320],
                                "overlap": {"top": 0, "left": 197, "height": 20, "width": 118}}
    nodes = {n["name"]: n for n in summary["nodes"]}
    lidar, camera = nodes["lidar_backbone"], nodes["camera_backbone"]
    assert (lidar["grid"], camera["grid"], nodes["pfb.level1"]["grid"]) == ("range", "camera", "crop")
    assert lidar["outputs"]["pyramid[1]"] == {"channels": 48, "stride": [4, 16], "size": [8, 32]}  # 32 x 512 range view
    assert camera["outputs"]["pyramid[1]"] == {"channels": 32, "stride": [8, 8], "size": [12, 40]}  # 96 x 320 image
    assert nodes["pfb.level1"]["outputs"]["fused"] == {"channels": 72, "stride": [2, 8], "size": [10, 15]}  # 20 x 118
    assert nodes["classifier"]["outputs"]["logits"] == {"channels": 20, "stride": [1, 1], "size": [20, 118]}
    assert (lidar["recipe_path"], lidar["plugin"]) == ("model.lidar_backbone", "pyfu-registry:small_rv")
    assert (nodes["pfb.level2"]["recipe_path"], nodes["pfb.aggregation"]["plugin"]) == ("model.fusion.levels[2]", None)
    assert summary["recipe"] == load_recipe(RECIPES / "demo_cpu.yaml").name


def _port(channels: int, stride: tuple[int, int], size: tuple[int, int]) -> dict:
    return {"channels": channels, "stride": list(stride), "size": list(size)}


# demo_cpu.yaml's graph: range view 32 x 512, camera 96 x 320, crop 20 x 118; PFB grids (1,1), (2,8),
# (4,16) at widths 48, 72, 96 (model.fusion.width x the concatenation), neck and head at 24.
NODES = [
    ("lidar_backbone", "model.lidar_backbone", "pyfu-registry:small_rv", "range", {
        "pyramid[0]": _port(32, (2, 8), (16, 64)), "pyramid[1]": _port(48, (4, 16), (8, 32)),
        "pyramid[2]": _port(64, (8, 32), (4, 16)), "final": _port(24, (2, 8), (16, 64)),
        "logits": _port(20, (1, 1), (32, 512))}),
    ("camera_backbone", "model.camera_backbone", "pyfu-registry:small_camera", "camera", {
        "pyramid[0]": _port(24, (4, 4), (24, 80)), "pyramid[1]": _port(32, (8, 8), (12, 40)),
        "pyramid[2]": _port(48, (16, 16), (6, 20)), "final": _port(24, (4, 4), (24, 80)),
        "logits": _port(20, (1, 1), (96, 320))}),
    ("pfb.level0", "model.fusion.levels[0]", "pyfu-registry:brb_bb", "crop", {"fused": _port(48, (1, 1), (20, 118))}),
    ("pfb.level1", "model.fusion.levels[1]", "pyfu-registry:brb_bb", "crop", {"fused": _port(72, (2, 8), (10, 15))}),
    ("pfb.level2", "model.fusion.levels[2]", "pyfu-registry:brb_bb", "crop", {"fused": _port(96, (4, 16), (5, 8))}),
    ("pfb.aggregation", "model.fusion.neck", None, "crop", {
        "level0": _port(24, (1, 1), (20, 118)), "level1": _port(24, (2, 8), (10, 15)),
        "level2": _port(24, (4, 16), (5, 8))}),
    ("head", "model.head", "pyfu-registry:pyramid_fusion", "crop", {"features": _port(24, (1, 1), (20, 118))}),
    ("late_fusion.decoders", "model.late_fusion", "pyfu-registry:brb_bb", "crop", {"fused": _port(36, (1, 1), (20, 118))}),
    ("late_fusion.pyramid", "model.late_fusion", "pyfu-registry:brb_bb", "crop", {"fused": _port(45, (1, 1), (20, 118))}),
    ("classifier", "model", None, "crop", {"logits": _port(20, (1, 1), (20, 118))}),
]


def test_every_node_of_the_full_model_with_its_recipe_path_plugin_grid_and_ports() -> None:
    _, summary = _summary("demo_cpu.yaml")
    assert [(n["name"], n["recipe_path"], n["plugin"], n["grid"], n["outputs"]) for n in summary["nodes"]] == NODES


def test_the_summary_loads_no_weights_and_builds_nothing_in_memory(tmp_path: Path) -> None:
    (tmp_path / "not_weights.pt").write_bytes(b"not a checkpoint")
    plan = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml", [f"model.checkpoint={tmp_path / 'not_weights.pt'}"]))
    before = torch.empty(0).device
    assert graph_summary(plan)["parameters"] == _summary("demo_cpu.yaml")[1]["parameters"]  # the file is never read
    assert torch.empty(0).device == before  # the meta device stays inside the summary


def test_late_fusion_alone_on_a_coarser_grid_shows_its_stride_and_size() -> None:
    plan = validate_recipe(load_recipe(RECIPES / "demo_late_fusion.yaml", ["model.late_fusion.grid_stride=[2,8]"]))
    nodes = {n["name"]: n for n in graph_summary(plan)["nodes"]}
    assert nodes["late_fusion.decoders"]["outputs"]["fused"] == {"channels": 36, "stride": [2, 8], "size": [10, 15]}
    assert nodes["classifier"]["outputs"]["logits"]["size"] == [20, 118]  # logits come back to the crop
