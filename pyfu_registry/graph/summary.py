"""The graph of a recipe as data: nodes, edges, specs, sizes and parameter counts.

Parameter counts come from building the model on the meta device: shapes only, no memory.
"""

from __future__ import annotations

from typing import Any

import torch

from .assemble import assemble
from .validate import GraphPlan


def _count(module: torch.nn.Module) -> tuple[int, int]:
    total = sum(p.numel() for p in module.parameters())
    trainable = sum(p.numel() for p in module.parameters() if p.requires_grad)
    return total, trainable


def graph_summary(plan: GraphPlan) -> dict[str, Any]:
    """Every node and edge with channels, stride and spatial size for the recipe's input size."""
    with torch.device("meta"):
        model = assemble(plan, load_checkpoints=False)
    grids = {"range": plan.graph_input.range_hw, "camera": plan.graph_input.camera_hw, "crop": plan.crop.size}
    nodes, edges = [], []
    for node in plan.nodes:
        params = _count(model.get_submodule(node.module))[0] if node.module else 0
        outputs = {port: {"channels": spec.channels, "stride": list(spec.stride),
                          "size": list(spec.size(grids[node.grid]))} for port, spec in node.outputs.items()}
        if node.name == "classifier":
            outputs["logits"]["size"] = list(plan.crop.size)
        nodes.append({"name": node.name, "recipe_path": node.path, "plugin": node.plugin, "grid": node.grid,
                      "parameters": params, "outputs": outputs})
        edges += [{"from": source, "to": node.name} for source in node.inputs]
    total = _count(model)[0]
    return {"recipe": plan.recipe.name, "variant": plan.variant,
            "input": {"range_image": list(plan.graph_input.range_hw), "camera_image": list(plan.graph_input.camera_hw),
                      "overlap": {"top": plan.crop.top, "left": plan.crop.left, "height": plan.crop.height,
                                  "width": plan.crop.width}},
            "nodes": nodes, "edges": edges, "parameters": total}
