"""Lidar backbone ``small_rv``: a small range-view encoder-decoder for CPU demos and tests.

Built like the paper's lidar backbone ``efficientps_rv`` (horizontal-only downsampling first,
three taps, two-way FPN, semantic head with one DPC), with five plain conv stages instead of
EfficientNet-B1. Its ``taps`` (2, 3, 4) index its own stages, at strides (2,8), (4,16), (8,32):
one level deeper than ``efficientps_rv``'s EfficientNet stages 3, 4, 6 at (1,4), (2,8), (4,16)
(docs/architecture.md, "Stage numbers"), which keeps the CPU demo small.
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
