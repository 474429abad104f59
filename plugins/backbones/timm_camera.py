"""Camera backbone ``timm_camera``: any timm model with ``features_only`` as the encoder.

Taps at strides 4, 8, 16 by default (``out_indices`` picks others from timm's ``feature_info``),
a two-way FPN and the EfficientPS semantic head (``final``), a 1x1 classifier upsampled to the
image (``logits``). timm's ``pretrained`` is always off; ``weights`` loads a local file.
"""

from __future__ import annotations

from pydantic import Field

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import CameraBackbone

from ._timm_features import TimmBackbone, TimmParams


class TimmCameraParams(TimmParams):
    in_chans: int = Field(3, ge=1, description="input channels of the encoder's stem (RGB: 3)")


class TimmCamera(TimmBackbone, CameraBackbone[TimmCameraParams]):
    name = "timm_camera"
    summary = "Any timm model (features_only) as camera encoder, two-way FPN, semantic head"
    Params = TimmCameraParams
    #: The smallest timm model of the three families the tests run (seconds on a CPU).
    conformance_params = {"model": "mobilenetv3_small_050", "fpn_channels": 16, "head_channels": 8}


@hookimpl
def pyfu_plugins() -> list[type]:
    return [TimmCamera]
