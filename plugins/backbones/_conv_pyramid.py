"""A small encoder-decoder shared by the CPU backbones: strided conv stages, a two-way FPN
over three taps and the EfficientPS semantic head. Real layers, small widths."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from pyfu_registry.interfaces import BackboneFeatures, PluginParams
from pyfu_registry.layers import BasicResidual, ConvNormAct, NormName, SemanticHead, TwoWayFPN
from pyfu_registry.specs import BackboneInput, BackboneSpec, FeatureSpec


class ConvPyramidParams(PluginParams):
    """Encoder stages (width and stride each), which stages are tapped, decoder widths."""

    widths: list[int] = Field(min_length=3)
    strides: list[tuple[int, int]] = Field(min_length=3)
    taps: tuple[int, int, int]
    fpn_channels: int = Field(32, ge=1)
    head_channels: int = Field(32, ge=1)
    dpc_levels: int = Field(1, ge=0, le=3)
    norm: NormName = "batch"

    @model_validator(mode="after")
    def _consistent(self) -> ConvPyramidParams:
        if len(self.widths) != len(self.strides):
            raise ValueError(f"widths ({len(self.widths)}) and strides ({len(self.strides)}) differ in length")
        if sorted(set(self.taps)) != list(self.taps) or not all(0 <= t < len(self.widths) for t in self.taps):
            raise ValueError(f"taps {self.taps} must be increasing stage indices below {len(self.widths)}")
        return self

    def tap_strides(self) -> list[tuple[int, int]]:
        """Cumulative stride of each tapped stage."""
        sh = sw = 1
        cumulative = []
        for h, w in self.strides:
            sh, sw = sh * h, sw * w
            cumulative.append((sh, sw))
        return [cumulative[t] for t in self.taps]


def conv_pyramid_spec(params: ConvPyramidParams, input_spec: BackboneInput) -> BackboneSpec:
    """Static side shared by the small backbones."""
    strides = params.tap_strides()
    return BackboneSpec(
        pyramid=tuple(FeatureSpec(params.widths[t], s) for t, s in zip(params.taps, strides)),
        final=FeatureSpec(3 * params.head_channels, strides[0]),
        logits=FeatureSpec(input_spec.num_classes, (1, 1)),
    )


class ConvPyramidNet(nn.Module):
    """Conv stages (stride conv + basic residual) -> taps -> two-way FPN -> semantic head -> logits."""

    def __init__(self, params: ConvPyramidParams, input_spec: BackboneInput) -> None:
        super().__init__()
        used = params.taps[-1] + 1  # stages past the last tap would hold unused weights
        channels: Sequence[int] = [input_spec.channels, *params.widths[:used]]
        self.stages = nn.ModuleList(
            nn.Sequential(ConvNormAct(i, o, 3, stride=s, norm=params.norm), BasicResidual(o, params.norm))
            for i, o, s in zip(channels, channels[1:], params.strides[:used])
        )
        self.taps = params.taps
        self.fpn = TwoWayFPN([params.widths[t] for t in params.taps], params.fpn_channels, params.norm)
        self.semantic_head = SemanticHead([params.fpn_channels] * 3, params.head_channels, params.dpc_levels, params.norm)
        self.classifier = nn.Conv2d(self.semantic_head.out_channels, input_spec.num_classes, 1)

    def forward(self, x: torch.Tensor) -> BackboneFeatures:
        taps = []
        features = x
        for index, stage in enumerate(self.stages):
            features = stage(features)
            if index in self.taps:
                taps.append(features)
        final = self.semantic_head(self.fpn(taps))
        logits = F.interpolate(self.classifier(final), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return BackboneFeatures(tuple(taps), final, logits)


class ConvPyramidBackbone:
    """Static and runtime side of the small backbones; mixed in before a kind base."""

    def output_spec(self, params: ConvPyramidParams, input_spec: BackboneInput) -> BackboneSpec:
        return conv_pyramid_spec(params, input_spec)

    def build(self, params: ConvPyramidParams, input_spec: BackboneInput) -> nn.Module:
        return ConvPyramidNet(params, input_spec)
