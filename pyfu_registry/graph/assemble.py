"""Assemble the PyFu model from a validated :class:`GraphPlan` (plugins build their modules)."""

from __future__ import annotations

from torch import nn

from ..recipe.schema import Recipe
from ..registry import Registry
from .modules import FusionModule, FusionNetwork, PyFuModel, PyramidFusionBackbone
from .validate import FusionModulePlan, GraphPlan, ResolvedPlugin, validate_recipe


def _build(resolved: ResolvedPlugin, input_spec: object) -> nn.Module:
    return resolved.info.plugin.build(resolved.params, input_spec)  # type: ignore[attr-defined]


def _fusion_module(plan: GraphPlan, module: FusionModulePlan) -> FusionModule:
    return FusionModule(
        block=_build(module.block, module.block_input), crop=plan.crop, grid_stride=module.grid_stride,
        secondary_channels=module.secondary.channels, channels=module.channels,
        primary_stride=None if module.primary_on_grid else module.primary.stride,
        secondary_stride=module.secondary.stride, secondary_is_camera=module.secondary_is_camera,
    )


def assemble(plan: GraphPlan) -> PyFuModel:
    """Build every module the plan names; weights are allocated here, not in validation."""
    lidar = _build(plan.lidar, plan.lidar_input)
    camera = _build(plan.camera, plan.camera_input) if plan.camera else None
    fusion_network = None
    if plan.classifier_input is not None and plan.camera is not None:
        pfb = head = None
        if plan.levels:
            pfb = PyramidFusionBackbone([_fusion_module(plan, m) for m in plan.levels], plan.levels[0].channels)
            head = _build(plan.head, plan.head_input)
        late = [_fusion_module(plan, m) for m in plan.late]
        fusion_network = FusionNetwork(plan.crop, pfb, head, late, plan.classifier_input.channels, plan.num_classes)
    return PyFuModel(lidar, camera, fusion_network, plan.crop, plan.variant)


def build_model(recipe: Recipe, registry: Registry | None = None) -> PyFuModel:
    """Validate ``recipe`` statically, then assemble its PyFu graph from the registered plugins."""
    return assemble(validate_recipe(recipe, registry))
