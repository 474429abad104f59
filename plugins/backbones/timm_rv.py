"""Lidar backbone ``timm_rv``: any timm model with ``features_only`` on the 5-channel range image.

As the paper does for EfficientNet, the first two octaves of downsampling become
horizontal-only, so the default taps (timm reductions 4, 8, 16) sit at strides (1, 4), (2, 8),
(4, 16). The rule, in :func:`._timm_features.make_horizontal_only`: the strided convolutions and
pools that read the same resolution form one step (a block's main path and its shortcut change
together); in forward order, each step's row stride is divided by 2 until two octaves are
covered -- ResNet: the stem conv and the max pool; MobileNetV3 / EfficientNet: the stem conv and
the first strided depthwise conv; ConvNeXt: the 4x4 patchify stem alone (stride (1, 4), padded
"same" so rows are kept). A model whose first steps are not square power-of-two strides, or
that downsamples by other means (reshapes, functional pooling), is refused when the recipe is
validated: a meta-device probe must show the promised strides.
"""

from __future__ import annotations

from pydantic import Field

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import LidarBackbone

from ._timm_features import TimmBackbone, TimmParams


class TimmRangeViewParams(TimmParams):
    in_chans: int = Field(5, ge=1, description="input channels of the encoder's stem (range, x, y, z, remission)")


class TimmRangeView(TimmBackbone, LidarBackbone[TimmRangeViewParams]):
    name = "timm_rv"
    summary = "Any timm model (features_only) on the range image, first two downsamplings horizontal-only"
    Params = TimmRangeViewParams
    #: The smallest timm model of the three families the tests run (seconds on a CPU).
    conformance_params = {"model": "mobilenetv3_small_050", "fpn_channels": 16, "head_channels": 8}
    horizontal_octaves = 2


@hookimpl
def pyfu_plugins() -> list[type]:
    return [TimmRangeView]
