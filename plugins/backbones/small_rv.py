"""Lidar backbone ``small_rv``: a small range-view encoder-decoder for CPU demos and tests.

Same layout as the paper's lidar backbone (horizontal-only downsampling in the first two
stages, taps at strides (2,8), (4,16), (8,32), two-way FPN, semantic head with one DPC),
with plain conv stages instead of EfficientNet-B1.
"""

from __future__ import annotations

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import LidarBackbone

from ._conv_pyramid import ConvPyramidBackbone, ConvPyramidParams


class SmallRangeViewParams(ConvPyramidParams):
    widths: list[int] = [16, 24, 32, 48, 64]
    strides: list[tuple[int, int]] = [(1, 2), (1, 2), (2, 2), (2, 2), (2, 2)]
    taps: tuple[int, int, int] = (2, 3, 4)


class SmallRangeView(ConvPyramidBackbone, LidarBackbone[SmallRangeViewParams]):
    name = "small_rv"
    summary = "Small range-view CNN (conv stages, two-way FPN, semantic head) for CPU demos"
    Params = SmallRangeViewParams


@hookimpl
def pyfu_plugins() -> list[type]:
    return [SmallRangeView]
