"""Fusion block ``irb``: one or more inverted residual blocks (the paper's 1xIRB / 2xIRB)."""

from __future__ import annotations

from pydantic import Field
from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.layers import InvertedResidual, NormName
from pyfu_registry.specs import FusionBlockInput


class IRBParams(PluginParams):
    repeats: int = Field(1, ge=1, description="number of stacked inverted residual blocks")
    expansion: int = Field(4, ge=1, description="channel expansion of the depthwise stage")
    norm: NormName = "batch"


class IRBFusion(FusionBlock[IRBParams]):
    """Inverted residual fusion: the first block maps in -> out, later ones keep out channels."""

    name = "irb"
    summary = "Inverted residual fusion block(s) (EfficientPS IRB), 1x or Nx"
    Params = IRBParams

    def build(self, params: IRBParams, input_spec: FusionBlockInput) -> nn.Module:
        channels = [input_spec.features.channels] + [input_spec.out_channels] * params.repeats
        return nn.Sequential(*(InvertedResidual(i, o, params.expansion, params.norm)
                               for i, o in zip(channels, channels[1:])))


@hookimpl
def pyfu_plugins() -> list[type]:
    return [IRBFusion]
