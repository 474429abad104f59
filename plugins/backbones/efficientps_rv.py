"""Lidar backbone ``efficientps_rv``: the paper's range-view EfficientPS (EfficientNet-B1 encoder).

Architecture (paper §III-A, DESIGN §5). Stage numbers follow the EfficientNet paper's Table 1,
as the paper does (stage 1 = the stem, stage 9 = 1x1 conv + pooling + classifier); the
``taps`` parameter indexes torchvision's ``features[i]``, which is stage ``i + 1``:

* encoder: torchvision EfficientNet-B1 (``width_mult`` 1.0, ``depth_mult`` 1.1) with a
  ``in_channels``-channel stem (5 for range, x, y, z, remission). B1 downsamples in the stem
  and in the first block of ``features[2]``, ``[3]``, ``[4]`` and ``[6]``; "the downsampling step
  in the first two stages is only performed horizontally": the first two of these (stem,
  ``features[2]``) get stride (1, 2). The encoder ends after ``features[5]`` (stage 6): the
  paper's "remove the last three stages" removes stages 7-9.
* ``pyramid``: the raw encoder outputs of stages 3, 4, 6 (``features[2]``, ``[3]``, ``[5]``;
  24, 40, 112 channels for B1 at strides (1, 4), (2, 8), (4, 16)) -- the paper hands "the
  computed feature maps of stages three, four and six" to the Pyramid Fusion Backbone.
* decoder: two-way FPN over the same three taps (``fpn_channels``, 128 in the paper); EfficientPS
  semantic head with LSFE on the two fine levels and one DPC on the coarse one (the DPC of
  the removed level removed) and mismatch correction between levels.
* ``final``: the semantic head's concatenated features (3 x ``head_channels`` at the finest tap's
  stride); ``logits``: a 1x1 classifier on them, bilinearly upsampled to the input size.

Where the paper is silent: the defaults keep torchvision's encoder (SiLU, squeeze-excitation,
BN eps 1e-5, stochastic depth 0.2); the paper recipes set the authors' (``squeeze_excitation:
false``, ``activation: leaky_relu``, ``bn_eps: 0.001``, ``stochastic_depth: 0``, and
``head_channels: 64``, so ``final`` has 192 channels). BatchNorm + leaky ReLU replaces in-place
activated BN in the decoder. The range image has 5 channels (range, x, y, z, remission); the
authors' config declares 6 without saying what the sixth is. Other
readings stay one parameter away: ``taps`` (``features`` indices, the encoder ends at the last)
and ``horizontal_only`` (how many of the downsampling layers stride (1, 2)); e.g. the
numbering this plugin used before (``features[i]`` read as stage ``i``) is ``taps: [3, 4, 6]``,
taps at (2, 8), (4, 16), (8, 32).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field, field_validator
from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import BackboneFeatures, LidarBackbone, PluginParams
from pyfu_registry.layers import SemanticHead, TwoWayFPN
from pyfu_registry.specs import BackboneInput, BackboneSpec, FeatureSpec

from ._torchvision_encoders import EncoderActivation, EncoderNorm, efficientnet_encoder, efficientnet_stages


class EfficientPSRangeViewParams(PluginParams):
    """Encoder multipliers (B1 by default; smaller for CPU tests), taps and decoder widths."""

    width_mult: float = Field(1.0, gt=0, description="EfficientNet width multiplier (B1: 1.0)")
    depth_mult: float = Field(1.1, gt=0, description="EfficientNet depth multiplier (B1: 1.1)")
    taps: tuple[int, int, int] = Field(
        (2, 3, 5), description="tapped torchvision features[i] (= paper stage i+1); the encoder ends at the last")
    horizontal_only: int = Field(2, ge=0, le=5, description="first downsampling layers with stride (1, 2)")
    fpn_channels: int = Field(128, ge=1, description="two-way FPN channels")
    head_channels: int = Field(128, ge=1, description="channels of each LSFE/DPC branch (final = 3x)")
    norm: EncoderNorm = Field("batch", description="normalisation everywhere (group replaces the encoder's BN)")
    stochastic_depth: float = Field(0.2, ge=0, lt=1, description="MBConv stochastic depth (torchvision default)")
    squeeze_excitation: bool = Field(True, description="MBConv squeeze-excitation (the authors' encoder has none)")
    activation: EncoderActivation = Field("silu", description="encoder activation: silu (torchvision) or "
                                          "leaky_relu 0.01 (the authors' in-place activated BN)")
    bn_eps: float = Field(1e-5, gt=0, description="encoder BatchNorm eps (the authors' TF-style encoder: 1e-3)")

    @field_validator("taps")
    @classmethod
    def _increasing(cls, taps: tuple[int, int, int]) -> tuple[int, int, int]:
        if not (0 <= taps[0] < taps[1] < taps[2] <= 7):
            raise ValueError(f"taps {taps} must be increasing torchvision features indices in 0..7")
        return taps


class EfficientPSRangeViewNet(nn.Module):
    """Encoder taps -> two-way FPN -> semantic head -> classifier; see the module docstring."""

    def __init__(self, params: EfficientPSRangeViewParams, input_spec: BackboneInput) -> None:
        super().__init__()
        self.encoder = efficientnet_encoder(
            params.width_mult, params.depth_mult, params.taps, in_channels=input_spec.channels,
            horizontal_only=params.horizontal_only, norm=params.norm, stochastic_depth=params.stochastic_depth,
            squeeze_excitation=params.squeeze_excitation, activation=params.activation, bn_eps=params.bn_eps,
        )
        stages = efficientnet_stages(params.width_mult, params.depth_mult, params.horizontal_only)
        tap_channels = [stages[t].channels for t in params.taps]
        self.fpn = TwoWayFPN(tap_channels, params.fpn_channels, norm=params.norm)
        self.head = SemanticHead([params.fpn_channels] * 3, params.head_channels, dpc_levels=1, norm=params.norm)
        self.classifier = nn.Conv2d(self.head.out_channels, input_spec.num_classes, 1)

    def forward(self, x: torch.Tensor) -> BackboneFeatures:
        taps = self.encoder(x)
        final = self.head(self.fpn(taps))
        logits = F.interpolate(self.classifier(final), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return BackboneFeatures(tuple(taps), final, logits)


class EfficientPSRangeView(LidarBackbone[EfficientPSRangeViewParams]):
    name = "efficientps_rv"
    summary = "Range-view EfficientPS: EfficientNet-B1 (first downsamplings horizontal), 3-level FPN, semantic head"
    Params = EfficientPSRangeViewParams
    #: A small variant of the same network for the conformance kit (CPU, seconds).
    conformance_params = {"width_mult": 0.25, "depth_mult": 0.25, "fpn_channels": 16, "head_channels": 8}

    def output_spec(self, params: EfficientPSRangeViewParams, input_spec: BackboneInput) -> BackboneSpec:
        stages = efficientnet_stages(params.width_mult, params.depth_mult, params.horizontal_only)
        pyramid = tuple(FeatureSpec(stages[t].channels, stages[t].stride) for t in params.taps)
        return BackboneSpec(
            pyramid=pyramid,
            final=FeatureSpec(3 * params.head_channels, pyramid[0].stride),
            logits=FeatureSpec(input_spec.num_classes, (1, 1)),
        )

    def build(self, params: EfficientPSRangeViewParams, input_spec: BackboneInput) -> nn.Module:
        return EfficientPSRangeViewNet(params, input_spec)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [EfficientPSRangeView]
