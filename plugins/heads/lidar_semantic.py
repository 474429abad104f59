"""Head ``lidar_semantic``: the lidar backbone's EfficientPS semantic head, used as pyramid head."""

from __future__ import annotations

from pydantic import Field
from torch import nn

from pyfu_registry.errors import SpecError
from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import Head, PluginParams
from pyfu_registry.layers import DPCWidth, NormName, SemanticHead
from pyfu_registry.specs import FeatureSpec, HeadInput, HeadSpec


class SemanticHeadParams(PluginParams):
    channels: int = Field(128, ge=1, description="channels of each LSFE/DPC branch")
    dpc_levels: int = Field(1, ge=0, description="coarsest levels that get a DPC instead of an LSFE")
    dpc_width: DPCWidth = Field("input", description="DPC branches at the input's width (authors) or at channels")
    norm: NormName = "batch"
    init_from_lidar_head: bool = Field(
        False, description="start the head in a fresh fusion stage from the trained lidar backbone's "
        "semantic head (same levels, channels and dpc_levels needed; checked strictly); "
        "false: trained from scratch")


class LidarSemanticHead(Head[SemanticHeadParams]):
    """LSFE on the fine levels, DPC on the coarse ones, mismatch correction between levels;
    the levels are upsampled to the finest and concatenated (``levels * channels``)."""

    name = "lidar_semantic"
    summary = "EfficientPS semantic head (LSFE / DPC / mismatch correction) over the fused pyramid"
    Params = SemanticHeadParams
    late_fusion = False

    def output_spec(self, params: SemanticHeadParams, input_spec: HeadInput) -> HeadSpec:
        levels = len(input_spec.pyramid)
        if levels < 1:
            raise SpecError("the head needs at least one pyramid level")
        if params.dpc_levels > levels:
            raise SpecError(f"dpc_levels={params.dpc_levels} but the pyramid has {levels} level(s)")
        return HeadSpec(FeatureSpec(levels * params.channels, input_spec.pyramid[0].stride), self.wants_late_fusion(params))

    def wants_late_fusion(self, params: SemanticHeadParams) -> bool:
        return self.late_fusion

    def build(self, params: SemanticHeadParams, input_spec: HeadInput) -> nn.Module:
        return SemanticHead([s.channels for s in input_spec.pyramid], params.channels, params.dpc_levels, params.norm,
                            params.dpc_width)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [LidarSemanticHead]
