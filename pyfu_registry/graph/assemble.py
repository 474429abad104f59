"""Assemble the PyFu model from a validated :class:`GraphPlan` (plugins build their modules).

Every plugin module gets the run-time guard (:mod:`.guard`) with the spec the plan holds for
it, so each entry point that builds a model here checks the plugins' promises.
"""

from __future__ import annotations

import logging

from torch import nn

from ..contracts import OutputSpec
from ..errors import PluginError
from ..recipe.schema import BackboneRef, Recipe
from ..registry import Registry
from ..specs import Size
from .guard import ContractGuard, attach_guard
from ..layers import InvertedResidual, TwoWayFPN
from .modules import FusionModule, FusionNetwork, PyFuModel, PyramidFusionBackbone, TwoWayAggregation
from .validate import FusionModulePlan, GraphPlan, ResolvedPlugin, validate_recipe

log = logging.getLogger(__name__)


def _build(plan: GraphPlan, resolved: ResolvedPlugin, input_spec: object, spec: OutputSpec, input_name: str,
           reference: Size | None = None) -> nn.Module:
    """The plugin's module, guarded against its declared ``spec`` (over ``reference``, else its input)."""
    module = resolved.info.plugin.build(resolved.params, input_spec)  # type: ignore[attr-defined]
    if not isinstance(module, nn.Module):
        raise PluginError(f"{resolved.info.qualified_name} ({resolved.where}): build() returned "
                          f"{type(module).__name__}, not a torch.nn.Module")
    guard = ContractGuard(resolved.info.kind, resolved.info.qualified_name, resolved.where, spec,
                          plan.recipe.model.guard, reference, input_name)
    return attach_guard(module, guard)


def _fusion_module(plan: GraphPlan, module: FusionModulePlan) -> FusionModule:
    """The plan's fusion module with its block and aligning IRB built; ``grid_index`` picks its pooled mapping."""
    config = plan.recipe.model.fusion_module
    block = _build(plan, module.block, module.block_input, module.block_input.expected_output(), "crop", plan.crop.size)
    align = None
    if module.align_channels is not None:
        a = config.align
        align = InvertedResidual(module.secondary.channels, module.align_channels, a.expansion,
                                 expand_from=a.expand_from, kernel=a.kernel, shortcut=a.shortcut)
    return FusionModule(
        block=block, align=align, crop=plan.crop, grid_stride=module.grid_stride,
        grid_index=plan.grids.index(module.grid_stride),
        primary_stride=None if module.primary_on_grid else module.primary.stride,
        secondary_stride=None if module.secondary_on_grid else module.secondary.stride,
        secondary_is_camera=module.secondary_is_camera, camera_hw=plan.graph_input.camera_hw,
        sampling=config.sampling,
    )


def _neck(plan: GraphPlan) -> TwoWayFPN | TwoWayAggregation:
    """The PFB's two-way FPN: with laterals (the authors') or over the fused levels as they are."""
    neck = plan.recipe.model.fusion.neck  # type: ignore[union-attr]
    assert plan.neck_channels is not None
    if neck.laterals:
        return TwoWayFPN([m.channels for m in plan.levels], plan.neck_channels, resample=neck.resample)
    return TwoWayAggregation(plan.neck_channels, len(plan.levels), neck.resample)


def _load_checkpoint(module: nn.Module, path: str | None, what: str, strict: bool = False) -> None:
    """Load local weights named by the recipe (a backbone or torchvision state dict, or a model)."""
    if not path:
        return
    from ..weights import load_weights  # imported here: only recipes with checkpoints need it

    report = load_weights(module, path, strict=strict, source="pyfu" if strict else "auto")
    log.info("loaded %s weights from %s\n%s", what, path, report)


def assemble(plan: GraphPlan, load_checkpoints: bool = True) -> PyFuModel:
    """Build every module the plan names (weights are allocated here, not in validation) and
    load the local checkpoints the recipe names, unless ``load_checkpoints`` is False."""
    model_config = plan.recipe.model
    lidar = _build(plan, plan.lidar, plan.lidar_input, plan.lidar_spec, "range image")
    camera = _build(plan, plan.camera, plan.camera_input, plan.camera_spec, "camera image") if plan.camera else None
    if load_checkpoints:
        _load_checkpoint(lidar, model_config.lidar_backbone.checkpoint, "lidar backbone")
        if camera is not None and isinstance(model_config.camera_backbone, BackboneRef):
            _load_checkpoint(camera, model_config.camera_backbone.checkpoint, "camera backbone")
    fusion_network = None
    if plan.classifier_input is not None and plan.camera is not None:
        pfb = head = None
        if plan.levels:
            pfb = PyramidFusionBackbone([_fusion_module(plan, m) for m in plan.levels], _neck(plan))
            head = _build(plan, plan.head, plan.head_input, plan.head_spec, "crop", plan.crop.size)
        late = [_fusion_module(plan, m) for m in plan.late]
        sources = [(m.primary_source, m.secondary_source) for m in plan.late]
        fusion_network = FusionNetwork(plan.crop, plan.grids, pfb, head, late, sources,  # type: ignore[arg-type]
                                       plan.classifier_input.channels, plan.num_classes)
    model = PyFuModel(lidar, camera, fusion_network, plan.crop, plan.variant)
    if load_checkpoints:
        _load_checkpoint(model, model_config.checkpoint, "model", strict=True)
    return model


def build_model(recipe: Recipe, registry: Registry | None = None) -> PyFuModel:
    """Validate ``recipe`` statically, then assemble its PyFu graph from the registered plugins."""
    return assemble(validate_recipe(recipe, registry))
