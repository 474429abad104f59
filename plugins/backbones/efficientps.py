"""Camera backbone ``efficientps``: EfficientPS's semantic branch on an EfficientNet-B5 encoder.

Architecture (paper §III-B: "EfficientPS is used nearly unchanged"; EfficientPS as published).
Stage numbers follow the EfficientNet paper's Table 1 (stage 1 = the stem); ``taps`` indexes
torchvision's ``efficientnet_b5().features[i]``, which is stage ``i + 1``:

* encoder: torchvision EfficientNet-B5 (``width_mult`` 1.6, ``depth_mult`` 2.2, BN eps 1e-3,
  momentum 0.01 as torchvision builds it), all nine stages kept.
* two-way FPN with 4 levels (``fpn_channels``, 256) on stages 3, 4, 6 and 9 as in EfficientPS
  (``features[2]``, ``[3]``, ``[5]``, ``[8]``: 40, 64, 176, 2048 channels for B5 at strides 4,
  8, 16, 32).
* semantic head: LSFE on the two fine levels, DPC (published dilations) on the two coarse ones,
  mismatch correction between levels; ``final`` = the concatenated head features
  (4 x ``head_channels`` at stride 4); ``logits`` = 1x1 classifier upsampled to the input size.
* ``pyramid``: the raw encoder outputs of stages 3, 4, 6 ("again, the output of stages three,
  four and six"; ``features[2]``, ``[3]``, ``[5]``: 40, 64, 176 channels at strides 4, 8, 16),
  the same stages as the lidar backbone ``efficientps_rv`` taps.
* ``extra_downsample`` (paper Table III, "add. down."): the image is first halved by 2x2 average
  pooling, so every stride except the logits' doubles; logits return to the input size.

Where the paper is silent: squeeze-excitation and SiLU kept in the encoder (EfficientPS drops
SE and uses iABN); BatchNorm + leaky ReLU in the decoder; no instance branch. ``taps`` keeps
other readings one parameter away (the numbering used before, ``features[i]`` read as stage
``i``, is ``taps: [3, 4, 6]``: 64, 128, 304 channels at strides 8, 16, 32).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field, field_validator
from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import BackboneFeatures, CameraBackbone, PluginParams
from pyfu_registry.layers import SemanticHead, TwoWayFPN
from pyfu_registry.specs import BackboneInput, BackboneSpec, FeatureSpec

from ._torchvision_encoders import EncoderNorm, efficientnet_encoder, efficientnet_stages, halve, scaled

#: torchvision ``features`` indices EfficientPS feeds its two-way FPN: stages 3, 4, 6, 9 (strides 4, 8, 16, 32).
FPN_STAGES = (2, 3, 5, 8)


class EfficientPSParams(PluginParams):
    """Encoder multipliers (B5 by default; smaller for CPU tests), pyramid taps and decoder widths."""

    width_mult: float = Field(1.6, gt=0, description="EfficientNet width multiplier (B5: 1.6)")
    depth_mult: float = Field(2.2, gt=0, description="EfficientNet depth multiplier (B5: 2.2)")
    taps: tuple[int, int, int] = Field(
        (2, 3, 5), description="torchvision features[i] (= paper stage i+1) handed to the PFB")
    fpn_channels: int = Field(256, ge=1, description="two-way FPN channels")
    head_channels: int = Field(128, ge=1, description="channels of each LSFE/DPC branch (final = 4x)")
    norm: EncoderNorm = Field("batch", description="normalisation everywhere (group replaces the encoder's BN)")
    stochastic_depth: float = Field(0.2, ge=0, lt=1, description="MBConv stochastic depth (torchvision default)")
    extra_downsample: bool = Field(False, description="halve the image first (paper Table III); strides double")

    @field_validator("taps")
    @classmethod
    def _increasing(cls, taps: tuple[int, int, int]) -> tuple[int, int, int]:
        if not (0 <= taps[0] < taps[1] < taps[2] <= 8):
            raise ValueError(f"taps {taps} must be increasing torchvision features indices in 0..8")
        return taps


class EfficientPSNet(nn.Module):
    """Encoder -> (pyramid taps, 4-level two-way FPN -> semantic head -> classifier)."""

    def __init__(self, params: EfficientPSParams, input_spec: BackboneInput) -> None:
        super().__init__()
        self.extra_downsample = params.extra_downsample
        used = sorted(set(params.taps) | set(FPN_STAGES))
        self.encoder = efficientnet_encoder(
            params.width_mult, params.depth_mult, used, in_channels=input_spec.channels,
            norm=params.norm, bn_eps=1e-3, bn_momentum=0.01, stochastic_depth=params.stochastic_depth,
        )
        self._pyramid_index = [used.index(t) for t in params.taps]
        self._fpn_index = [used.index(s) for s in FPN_STAGES]
        stages = efficientnet_stages(params.width_mult, params.depth_mult)
        self.fpn = TwoWayFPN([stages[s].channels for s in FPN_STAGES], params.fpn_channels, norm=params.norm)
        self.head = SemanticHead([params.fpn_channels] * 4, params.head_channels, dpc_levels=2, norm=params.norm)
        self.classifier = nn.Conv2d(self.head.out_channels, input_spec.num_classes, 1)

    def forward(self, x: torch.Tensor) -> BackboneFeatures:
        size = x.shape[-2:]
        outs = self.encoder(halve(x) if self.extra_downsample else x)
        final = self.head(self.fpn([outs[i] for i in self._fpn_index]))
        logits = F.interpolate(self.classifier(final), size=size, mode="bilinear", align_corners=False)
        return BackboneFeatures(tuple(outs[i] for i in self._pyramid_index), final, logits)


class EfficientPS(CameraBackbone[EfficientPSParams]):
    name = "efficientps"
    summary = "EfficientPS semantic branch: EfficientNet-B5, 4-level two-way FPN, LSFE/DPC/MC semantic head"
    Params = EfficientPSParams
    #: A small variant of the same network for the conformance kit (CPU, seconds).
    conformance_params = {"width_mult": 0.25, "depth_mult": 0.25, "fpn_channels": 16, "head_channels": 8}

    def output_spec(self, params: EfficientPSParams, input_spec: BackboneInput) -> BackboneSpec:
        stages = efficientnet_stages(params.width_mult, params.depth_mult)
        k = 2 if params.extra_downsample else 1
        return BackboneSpec(
            pyramid=tuple(FeatureSpec(stages[t].channels, scaled(stages[t].stride, k)) for t in params.taps),
            final=FeatureSpec(4 * params.head_channels, scaled(stages[FPN_STAGES[0]].stride, k)),
            logits=FeatureSpec(input_spec.num_classes, (1, 1)),
        )

    def build(self, params: EfficientPSParams, input_spec: BackboneInput) -> nn.Module:
        return EfficientPSNet(params, input_spec)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [EfficientPS]
