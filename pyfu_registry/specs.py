"""Typed ports: what a module promises to produce, written once and compared by value.

The resolver validates recipes against these values and the conformance kit checks that
built modules keep them. Strides are per axis ``(sh, sw)`` relative to the module's input;
an output of stride ``s`` on an input of ``n`` pixels has ``ceil(n / s)`` pixels, which is
what stride-2 convolutions with ``padding = kernel // 2`` give for any input size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Stride = tuple[int, int]
Size = tuple[int, int]


def output_size(input_hw: Size, stride: Stride) -> Size:
    """Spatial size of a tensor of ``stride`` over an input of ``input_hw`` (ceil rule)."""
    return (math.ceil(input_hw[0] / stride[0]), math.ceil(input_hw[1] / stride[1]))


def implied_stride(input_hw: Size, output_hw: Size) -> str:
    """The per-axis stride that gives ``output_hw`` over ``input_hw`` by the ceil rule, as ``2x4``
    (an axis no integer stride explains reads as its ratio, e.g. ``2.5``), for messages."""
    axes = []
    for n, m in zip(input_hw, output_hw):
        stride = math.ceil(n / m) if m >= 1 else 0
        axes.append(str(stride) if stride and math.ceil(n / stride) == m else f"{n / m:.3g}" if m else "inf")
    return "x".join(axes)


@dataclass(frozen=True)
class FeatureSpec:
    """One feature map: channel count and per-axis stride relative to a reference grid."""

    channels: int
    stride: Stride = (1, 1)

    def __post_init__(self) -> None:
        if self.channels < 1:
            raise ValueError(f"channels must be >= 1, got {self.channels}")
        if len(self.stride) != 2 or min(self.stride) < 1:
            raise ValueError(f"stride must be two positive ints, got {self.stride}")
        object.__setattr__(self, "stride", (int(self.stride[0]), int(self.stride[1])))

    def size(self, input_hw: Size) -> Size:
        """Spatial size of this feature map for a reference grid of ``input_hw``."""
        return output_size(input_hw, self.stride)

    def __str__(self) -> str:
        return f"{self.channels}ch@{self.stride[0]}x{self.stride[1]}"


@dataclass(frozen=True)
class BackboneInput:
    """What a backbone is given: input channels and the class count of its own logits."""

    channels: int
    num_classes: int


@dataclass(frozen=True)
class BackboneSpec:
    """What a backbone promises: encoder taps, decoder features and its own logits.

    ``pyramid`` lists encoder taps from fine to coarse; ``final`` is the decoder output
    used by late fusion; ``logits`` has ``num_classes`` channels (single-sensor prediction).
    """

    pyramid: tuple[FeatureSpec, ...]
    final: FeatureSpec
    logits: FeatureSpec

    def __post_init__(self) -> None:
        object.__setattr__(self, "pyramid", tuple(self.pyramid))


@dataclass(frozen=True)
class FusionBlockInput:
    """What a fusion block is given: the concatenated input and the channels it must emit.

    The input holds the primary (range-view) features first, ``primary_channels`` of them, then
    the aligned secondary features; None leaves the split unstated (a block that treats the
    concatenation as one tensor needs neither).
    """

    features: FeatureSpec
    out_channels: int
    primary_channels: int | None = None

    def expected_output(self) -> FeatureSpec:
        """What every fusion block must emit for this input: ``out_channels`` on the same grid."""
        return FeatureSpec(self.out_channels, self.features.stride)


@dataclass(frozen=True)
class HeadInput:
    """What a head is given: the fused pyramid (fine to coarse) on the overlap crop."""

    pyramid: tuple[FeatureSpec, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "pyramid", tuple(self.pyramid))


@dataclass(frozen=True)
class HeadSpec:
    """What a head promises: aggregated features, and whether it asks for late fusion.

    ``features`` has the stride of the finest pyramid level. The core adds the late-fusion
    modules (when ``late_fusion``) and the 1x1 classifier after the head.
    """

    features: FeatureSpec
    late_fusion: bool = False


@dataclass(frozen=True)
class Crop:
    """The overlap field of view as a window of the range image, in range-view pixels."""

    top: int
    left: int
    height: int
    width: int

    def __post_init__(self) -> None:
        if self.top < 0 or self.left < 0 or self.height < 1 or self.width < 1:
            raise ValueError(f"invalid crop {self}")

    @property
    def size(self) -> Size:
        return (self.height, self.width)

    def fits(self, image_hw: Size) -> bool:
        """True when the window lies inside an image of ``image_hw``."""
        return self.top + self.height <= image_hw[0] and self.left + self.width <= image_hw[1]


@dataclass(frozen=True)
class GraphInput:
    """Input sizes a recipe declares: range image, camera image and the overlap crop."""

    range_hw: Size
    camera_hw: Size
    crop: Crop
    range_channels: int = 5
    camera_channels: int = 3
