"""The graph of a recipe as data: nodes, edges, specs, sizes and parameter counts.

Parameter counts come from building the model on the meta device: shapes only, no memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from ..recipe.paths import format_path
from ..specs import BackboneSpec, FeatureSpec
from .assemble import assemble
from .validate import GraphPlan


@dataclass(frozen=True)
class Node:
    """A node of the graph for display: its outputs' specs on a reference grid."""

    name: str
    path: str
    plugin: str | None
    grid: str  # "range", "camera" or "crop": what the strides are relative to
    inputs: tuple[str, ...]
    outputs: dict[str, FeatureSpec]
    module: str  # attribute path of the node's module in PyFuModel (for parameter counts)


def graph_nodes(plan: GraphPlan) -> list[Node]:
    """The graph as display nodes (backbones, fusion modules, aggregation, head, late fusion)."""
    nodes = [Node("lidar_backbone", plan.lidar.where, plan.lidar.info.qualified_name, "range", ("range_image",),
                  _backbone_outputs(plan.lidar_spec), "lidar_backbone")]
    if plan.camera and plan.camera_spec:
        nodes.append(Node("camera_backbone", plan.camera.where, plan.camera.info.qualified_name, "camera",
                          ("camera_image",), _backbone_outputs(plan.camera_spec), "camera_backbone"))
    for k, module in enumerate(plan.levels):
        nodes.append(Node(module.name, format_path(module.path), module.block.info.qualified_name, "crop",
                          (module.primary_source, module.secondary_source, "mapping"),
                          {"fused": FeatureSpec(module.channels, module.grid_stride)},
                          f"fusion_network.pfb.fusion_modules.{k}"))
    if plan.levels:
        nodes.append(Node("pfb.aggregation", "model.fusion.neck", None, "crop",
                          tuple(f"{m.name}.fused" for m in plan.levels),
                          {f"level{k}": FeatureSpec(plan.neck_channels or m.channels, m.grid_stride)
                           for k, m in enumerate(plan.levels)},
                          "fusion_network.pfb.neck"))
    if plan.head and plan.head_spec:
        nodes.append(Node("head", plan.head.where, plan.head.info.qualified_name, "crop",
                          tuple(f"pfb.aggregation.level{k}" for k in range(len(plan.levels))),
                          {"features": plan.head_spec.features}, "fusion_network.head"))
    previous = "head.features" if plan.head else ""
    for k, module in enumerate(plan.late):
        names = {"head": "head.features", "previous": previous}
        inputs = tuple(names.get(source, source) for source in (module.primary_source, module.secondary_source))
        nodes.append(Node(module.name, format_path(module.path), module.block.info.qualified_name, "crop",
                          (*inputs, "mapping") if module.secondary_is_camera else inputs,
                          {"fused": FeatureSpec(module.channels, module.grid_stride)},
                          f"fusion_network.late_fusion.{k}"))
        previous = f"{module.name}.fused"
    if plan.classifier_input is not None:
        nodes.append(Node("classifier", "model", None, "crop", (previous,),
                          {"logits": FeatureSpec(plan.num_classes, (1, 1))}, "fusion_network.classifier"))
    return nodes


def _backbone_outputs(spec: BackboneSpec) -> dict[str, FeatureSpec]:
    outputs = {f"pyramid[{k}]": s for k, s in enumerate(spec.pyramid)}
    outputs.update(final=spec.final, logits=spec.logits)
    return outputs


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def graph_summary(plan: GraphPlan) -> dict[str, Any]:
    """Every node and edge with channels, stride and spatial size for the recipe's input size."""
    with torch.device("meta"):
        model = assemble(plan, load_checkpoints=False)
    grids = {"range": plan.graph_input.range_hw, "camera": plan.graph_input.camera_hw, "crop": plan.crop.size}
    nodes, edges = [], []
    for node in graph_nodes(plan):
        outputs = {port: {"channels": spec.channels, "stride": list(spec.stride),
                          "size": list(spec.size(grids[node.grid]))} for port, spec in node.outputs.items()}
        nodes.append({"name": node.name, "recipe_path": node.path, "plugin": node.plugin, "grid": node.grid,
                      "parameters": _count(model.get_submodule(node.module)), "outputs": outputs})
        edges += [{"from": source, "to": node.name} for source in node.inputs]
    total = _count(model)
    return {"recipe": plan.recipe.name, "variant": plan.variant,
            "input": {"range_image": list(plan.graph_input.range_hw), "camera_image": list(plan.graph_input.camera_hw),
                      "overlap": {"top": plan.crop.top, "left": plan.crop.left, "height": plan.crop.height,
                                  "width": plan.crop.width}},
            "nodes": nodes, "edges": edges, "parameters": total}
