"""Fusion block ``brb_bb``: a bottleneck residual block followed by a basic residual block."""

from __future__ import annotations

from pydantic import Field
from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.layers import BasicResidual, BottleneckResidual, NormName
from pyfu_registry.specs import FusionBlockInput


class BRBBBParams(PluginParams):
    reduction: int = Field(4, ge=1, description="bottleneck width is out_channels / reduction")
    norm: NormName = "batch"


class BottleneckBasicFusion(FusionBlock[BRBBBParams]):
    """The paper's best fusion strategy (Table II): BRB (in -> out) then BB (out -> out)."""

    name = "brb_bb"
    summary = "Bottleneck residual block + basic residual block (ResNet blocks)"
    Params = BRBBBParams

    def build(self, params: BRBBBParams, input_spec: FusionBlockInput) -> nn.Module:
        out = input_spec.out_channels
        return nn.Sequential(
            BottleneckResidual(input_spec.features.channels, out, params.reduction, params.norm),
            BasicResidual(out, params.norm),
        )


@hookimpl
def pyfu_plugins() -> list[type]:
    return [BottleneckBasicFusion]
