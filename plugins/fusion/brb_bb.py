"""Fusion block ``brb_bb``: a bottleneck residual block followed by a basic residual block."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.layers import BasicResidual, BottleneckResidual, NormName
from pyfu_registry.specs import FusionBlockInput


class BRBBBParams(PluginParams):
    """Defaults follow the authors' ``FusedResBlock``: the BRB keeps the width (mid = in / 2),
    the BB maps in -> out (1x1 + norm shortcut). ``{width_change: bottleneck, reduction: 4}``
    is the form used here before (BRB in -> out with mid = out / 4, then BB out -> out)."""

    width_change: Literal["basic", "bottleneck"] = Field(
        "basic", description="which block changes the width: the basic block (authors) or the bottleneck")
    reduction: int = Field(2, ge=1, description="bottleneck width = (the width it keeps or reaches) / reduction")
    norm: NormName = "batch"


class BottleneckBasicFusion(FusionBlock[BRBBBParams]):
    """The paper's best fusion strategy (Table II): a bottleneck residual block, then a basic one."""

    name = "brb_bb"
    summary = "Bottleneck residual block + basic residual block (ResNet blocks)"
    Params = BRBBBParams

    def build(self, params: BRBBBParams, input_spec: FusionBlockInput) -> nn.Module:
        width, out = input_spec.features.channels, input_spec.out_channels
        if params.width_change == "basic":
            return nn.Sequential(
                BottleneckResidual(width, width, params.reduction, params.norm, reduce_from="input"),
                BasicResidual(width, params.norm, out_ch=out),
            )
        return nn.Sequential(
            BottleneckResidual(width, out, params.reduction, params.norm),
            BasicResidual(out, params.norm),
        )


@hookimpl
def pyfu_plugins() -> list[type]:
    return [BottleneckBasicFusion]
