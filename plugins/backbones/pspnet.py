"""Camera backbone ``pspnet``: PSPNet on a dilated ResNet (ResNet-101 by default, output stride 8).

Architecture (paper §III-B; PSPNet as published and as the authors' ``CameraPSPNet``), stage
numbering of ``_torchvision_encoders``:

* encoder: torchvision ``resnet{depth}(weights=None)`` with PSPNet's deep-base stem (three 3x3
  convolutions, 3 -> 64 stride 2, 64 -> 64, 64 -> 128; ``deep_stem``) and the strides of layer3
  and layer4 replaced by dilation 2 and 4 in *every* block (``dilate_first_block``; torchvision's
  ``replace_stride_with_dilation`` leaves the first block of each at the previous dilation).
  PSPNet's own (deep-base) checkpoints fit the default; a torchvision ResNet checkpoint fits
  ``deep_stem: false`` (its 7x7 stem).
* ``pyramid``: ends of layer2, layer3, layer4 (conv3_4, conv4_23, conv5_3 for ResNet-101), all
  at stride 8.
* pyramid pooling module, bins 1, 2, 3, 6: adaptive average pool -> 1x1 conv (C -> C/4) -> BN
  -> ReLU -> bilinear upsample (``align_corners=True``); concatenated with its input: ``final``
  is that raw concatenation (2C = 4096 channels for ResNet-50/101), as in the authors' fusion
  model. ``ppm_fuse: true`` adds PSPNet's 3x3 conv -> BN -> ReLU to ``ppm_channels`` (the form
  used here before: 18.9 M more frozen parameters at ResNet-101).
* ``logits``: dropout (0.1) and a 1x1 classifier on ``final`` (the camera stage trains it; the
  authors' model has none), bilinearly upsampled to the input.
* ``extra_downsample`` (paper Table III): the image is first halved by 2x2 average pooling
  (``ceil`` sizes), so every stride except the logits' doubles; logits return to the input size.

Where the paper is silent: PSPNet's auxiliary loss head on layer3 is a training aid outside the
backbone interface and is left out; BN in the 1x1 bin needs more than one sample per batch when
training (as in PSPNet), ``norm: group`` avoids that.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field, field_validator
from torch import nn

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import BackboneFeatures, CameraBackbone, PluginParams
from pyfu_registry.layers import ConvNormAct, NormName
from pyfu_registry.specs import BackboneInput, BackboneSpec, FeatureSpec

from ._torchvision_encoders import EncoderNorm, ResNetDepth, halve, resnet_encoder, resnet_stages, scaled

#: Encoder stages tapped for the pyramid: ends of layer2, layer3, layer4.
TAPS = (2, 3, 4)
DILATED = (False, True, True)


class PSPNetParams(PluginParams):
    """ResNet depth, PPM bins and width, classifier dropout, optional 2x input downsampling."""

    depth: ResNetDepth = Field(101, description="ResNet depth (18/34/50/101/152)")
    bins: tuple[int, ...] = Field((1, 2, 3, 6), description="pyramid pooling bin sizes")
    ppm_fuse: bool = Field(False, description="a 3x3 conv (PSPNet's classifier head) after the PPM concatenation; "
                           "false: final is the raw concatenation (2C channels), as the authors' fusion model")
    ppm_channels: int = Field(512, ge=1, description="channels of that 3x3 conv (with ppm_fuse)")
    align_corners: bool = Field(True, description="PPM bilinear upsampling with align_corners (PSPNet / authors)")
    deep_stem: bool = Field(True, description="PSPNet's deep-base stem (three 3x3 convs); false: the 7x7 stem")
    dilate_first_block: bool = Field(True, description="dilation in every block of layer3 / layer4 (PSPNet); "
                                     "false: torchvision's (the first block keeps the previous dilation)")
    dropout: float = Field(0.1, ge=0, lt=1, description="dropout before the classifier")
    extra_downsample: bool = Field(False, description="halve the image first (paper Table III); strides double")
    norm: EncoderNorm = Field("batch", description="normalisation everywhere (group replaces the encoder's BN)")

    @field_validator("bins")
    @classmethod
    def _positive(cls, bins: tuple[int, ...]) -> tuple[int, ...]:
        if not bins or min(bins) < 1:
            raise ValueError(f"bins {bins} must be positive pool sizes")
        return bins


def _conv_bn_relu(in_ch: int, out_ch: int, kernel: int, norm: NormName) -> nn.Sequential:
    """Convolution + normalisation + ReLU (PSPNet's activation; the shared block without its leaky ReLU)."""
    return nn.Sequential(ConvNormAct(in_ch, out_ch, kernel, norm=norm, act=False), nn.ReLU(inplace=True))


def ppm_out_channels(in_ch: int, bins: tuple[int, ...], out_ch: int | None) -> int:
    """Width of the PPM's output: the concatenation (``out_ch`` None) or the fusing conv's."""
    return in_ch + max(in_ch // len(bins), 1) * len(bins) if out_ch is None else out_ch


class PyramidPooling(nn.Module):
    """PSPNet pyramid pooling module: pooled branches upsampled and concatenated with the input;
    with ``out_ch`` a 3x3 conv fuses the concatenation (without: the raw concatenation, the authors')."""

    def __init__(self, in_ch: int, bins: tuple[int, ...], out_ch: int | None, norm: NormName = "batch",
                 align_corners: bool = True) -> None:
        super().__init__()
        branch = max(in_ch // len(bins), 1)
        self.align_corners = align_corners
        self.branches = nn.ModuleList(
            nn.Sequential(nn.AdaptiveAvgPool2d(b), _conv_bn_relu(in_ch, branch, 1, norm)) for b in bins
        )
        self.fuse = nn.Identity() if out_ch is None else _conv_bn_relu(in_ch + branch * len(bins), out_ch, 3, norm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        pooled = [F.interpolate(b(x), size=size, mode="bilinear", align_corners=self.align_corners)
                  for b in self.branches]
        return self.fuse(torch.cat([x, *pooled], dim=1))


class PSPNetModule(nn.Module):
    """(optional 2x pooling) -> dilated ResNet taps -> PPM -> classifier."""

    def __init__(self, params: PSPNetParams, input_spec: BackboneInput) -> None:
        super().__init__()
        self.extra_downsample = params.extra_downsample
        self.encoder = resnet_encoder(
            params.depth, TAPS, dilated=DILATED, in_channels=input_spec.channels, norm=params.norm,
            deep_stem=params.deep_stem, dilate_first_block=params.dilate_first_block)
        channels = resnet_stages(params.depth, DILATED)[TAPS[-1]].channels
        fused = params.ppm_channels if params.ppm_fuse else None
        self.ppm = PyramidPooling(channels, params.bins, fused, params.norm, params.align_corners)
        self.dropout = nn.Dropout2d(params.dropout)
        self.classifier = nn.Conv2d(ppm_out_channels(channels, params.bins, fused), input_spec.num_classes, 1)

    def forward(self, x: torch.Tensor) -> BackboneFeatures:
        size = x.shape[-2:]
        if self.extra_downsample:
            x = halve(x)
        taps = self.encoder(x)
        final = self.ppm(taps[-1])
        logits = F.interpolate(self.classifier(self.dropout(final)), size=size, mode="bilinear", align_corners=False)
        return BackboneFeatures(tuple(taps), final, logits)


class PSPNet(CameraBackbone[PSPNetParams]):
    name = "pspnet"
    summary = "PSPNet: dilated ResNet-101 (output stride 8), pyramid pooling module (bins 1,2,3,6)"
    Params = PSPNetParams
    #: A small variant of the same network for the conformance kit (CPU, seconds).
    conformance_params = {"depth": 18, "ppm_fuse": True, "ppm_channels": 16}

    def output_spec(self, params: PSPNetParams, input_spec: BackboneInput) -> BackboneSpec:
        stages = resnet_stages(params.depth, DILATED)
        k = 2 if params.extra_downsample else 1
        pyramid = tuple(FeatureSpec(stages[t].channels, scaled(stages[t].stride, k)) for t in TAPS)
        return BackboneSpec(
            pyramid=pyramid,
            final=FeatureSpec(ppm_out_channels(stages[TAPS[-1]].channels, params.bins,
                                               params.ppm_channels if params.ppm_fuse else None), pyramid[-1].stride),
            logits=FeatureSpec(input_spec.num_classes, (1, 1)),
        )

    def build(self, params: PSPNetParams, input_spec: BackboneInput) -> nn.Module:
        return PSPNetModule(params, input_spec)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [PSPNet]
