"""Camera backbone ``small_camera``: a small image encoder-decoder for CPU demos and tests.

Taps at strides 4, 8, 16, two-way FPN and the EfficientPS semantic head (DPC on the coarsest
level); the camera's own logits at full image resolution.
"""

from __future__ import annotations

from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import CameraBackbone
from pyfu_registry.specs import BackboneInput, BackboneSpec

from ._conv_pyramid import ConvPyramidNet, ConvPyramidParams, conv_pyramid_spec


class SmallCameraParams(ConvPyramidParams):
    widths: list[int] = [16, 24, 32, 48]
    strides: list[tuple[int, int]] = [(2, 2), (2, 2), (2, 2), (2, 2)]
    taps: tuple[int, int, int] = (1, 2, 3)


class SmallCamera(CameraBackbone[SmallCameraParams]):
    name = "small_camera"
    summary = "Small image CNN (conv stages, two-way FPN, semantic head) for CPU demos"
    Params = SmallCameraParams

    def output_spec(self, params: SmallCameraParams, input_spec: BackboneInput) -> BackboneSpec:
        return conv_pyramid_spec(params, input_spec)

    def build(self, params: SmallCameraParams, input_spec: BackboneInput) -> nn.Module:
        return ConvPyramidNet(params, input_spec)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [SmallCamera]
