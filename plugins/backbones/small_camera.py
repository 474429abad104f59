"""Camera backbone ``small_camera``: a small image encoder-decoder for CPU demos and tests.

Taps at strides 4, 8, 16, two-way FPN and the EfficientPS semantic head (DPC on the coarsest
level); the camera's own logits at full image resolution.
"""

from __future__ import annotations

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import CameraBackbone

from ._conv_pyramid import ConvPyramidBackbone, ConvPyramidParams


class SmallCameraParams(ConvPyramidParams):
    widths: list[int] = [16, 24, 32, 48]
    strides: list[tuple[int, int]] = [(2, 2), (2, 2), (2, 2), (2, 2)]
    taps: tuple[int, int, int] = (1, 2, 3)


class SmallCamera(ConvPyramidBackbone, CameraBackbone[SmallCameraParams]):
    name = "small_camera"
    summary = "Small image CNN (conv stages, two-way FPN, semantic head) for CPU demos"
    Params = SmallCameraParams


@hookimpl
def pyfu_plugins() -> list[type]:
    return [SmallCamera]
