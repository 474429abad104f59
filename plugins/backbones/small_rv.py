"""Lidar backbone ``small_rv``: a small range-view encoder-decoder for CPU demos and tests.

Same layout as the paper's lidar backbone (horizontal-only downsampling in the first two
stages, taps at strides (2,8), (4,16), (8,32), two-way FPN, semantic head with one DPC),
with plain conv stages instead of EfficientNet-B1.
"""

from __future__ import annotations

from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import LidarBackbone
from pyfu_registry.specs import BackboneInput, BackboneSpec

from ._conv_pyramid import ConvPyramidNet, ConvPyramidParams, conv_pyramid_spec


class SmallRangeViewParams(ConvPyramidParams):
    widths: list[int] = [16, 24, 32, 48, 64]
    strides: list[tuple[int, int]] = [(1, 2), (1, 2), (2, 2), (2, 2), (2, 2)]
    taps: tuple[int, int, int] = (2, 3, 4)


class SmallRangeView(LidarBackbone[SmallRangeViewParams]):
    name = "small_rv"
    summary = "Small range-view CNN (conv stages, two-way FPN, semantic head) for CPU demos"
    Params = SmallRangeViewParams

    def output_spec(self, params: SmallRangeViewParams, input_spec: BackboneInput) -> BackboneSpec:
        return conv_pyramid_spec(params, input_spec)

    def build(self, params: SmallRangeViewParams, input_spec: BackboneInput) -> nn.Module:
        return ConvPyramidNet(params, input_spec)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [SmallRangeView]
