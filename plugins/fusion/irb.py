"""Fusion block ``irb``: one or more inverted residual blocks (the paper's 1xIRB / 2xIRB)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.layers import ExpandFrom, InvertedResidual, NormName
from pyfu_registry.specs import FusionBlockInput


class IRBParams(PluginParams):
    """Defaults follow the authors' ``FusedInvBlock`` (every kernel 1x1, hidden = input width,
    no skip, 2x = in -> in/2 -> out); ``{expansion: 4, expand_from: wider, kernel: 3,
    shortcut: true, intermediate: output}`` is the MobileNetV2-style form used here before."""

    repeats: int = Field(1, ge=1, description="number of stacked inverted residual blocks (1xIRB, 2xIRB)")
    expansion: float = Field(1.0, gt=0, description="hidden width = expansion x the expand_from side")
    expand_from: ExpandFrom = Field("input", description="which side the hidden width is counted from")
    kernel: Literal[1, 3] = Field(1, description="depthwise kernel (1: the authors' pointwise IRB)")
    shortcut: bool = Field(False, description="residual shortcut (identity, or 1x1 projection when widths differ)")
    intermediate: Literal["half_input", "output"] = Field(
        "half_input", description="width between stacked blocks: half the input (authors) or the output")
    norm: NormName = "batch"


class IRBFusion(FusionBlock[IRBParams]):
    """Inverted residual fusion: 1x maps in -> out; Nx passes through the intermediate width first.

    1xIRB is named but not defined in the paper (and absent from the authors' code): here it is one
    block of the authors' IRB form, in -> out.
    """

    name = "irb"
    summary = "Inverted residual fusion block(s) (EfficientPS IRB), 1x or Nx"
    Params = IRBParams

    def build(self, params: IRBParams, input_spec: FusionBlockInput) -> nn.Module:
        first, out = input_spec.features.channels, input_spec.out_channels
        middle = max(first // 2, 1) if params.intermediate == "half_input" else out
        channels = [first] + [middle] * (params.repeats - 1) + [out]
        return nn.Sequential(*(InvertedResidual(i, o, params.expansion, params.norm, params.expand_from,
                                                params.kernel, params.shortcut)
                               for i, o in zip(channels, channels[1:])))


@hookimpl
def pyfu_plugins() -> list[type]:
    return [IRBFusion]
