"""Camera backbone ``pspnet``: PSPNet on a dilated ResNet (ResNet-101 by default, output stride 8).

Architecture (paper §III-B; PSPNet as published), stage numbering of ``_torchvision_encoders``:

* encoder: torchvision ``resnet{depth}(weights=None)`` with the strides of layer3 and layer4
  replaced by dilation 2 and 4 (``replace_stride_with_dilation=[False, True, True]``; done by
  hand, same convention, for the basic-block ResNet-18/34 that torchvision refuses to dilate).
* ``pyramid``: ends of layer2, layer3, layer4 (conv3_4, conv4_23, conv5_3 for ResNet-101), all
  at stride 8.
* pyramid pooling module, bins 1, 2, 3, 6: adaptive average pool -> 1x1 conv (C -> C/4) -> BN
  -> ReLU -> bilinear upsample; concatenated with its input (2C) -> 3x3 conv -> BN -> ReLU to
  ``ppm_channels`` (512): that is ``final``. C = 2048 for ResNet-50/101, 512 for 18/34.
* ``logits``: dropout (0.1) and a 1x1 classifier on ``final``, bilinearly upsampled to the input.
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
    ppm_channels: int = Field(512, ge=1, description="channels of the PPM output (final)")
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


class PyramidPooling(nn.Module):
    """PSPNet pyramid pooling module: pooled branches upsampled and concatenated with the input, then fused."""

    def __init__(self, in_ch: int, bins: tuple[int, ...], out_ch: int, norm: NormName = "batch") -> None:
        super().__init__()
        branch = max(in_ch // len(bins), 1)
        self.branches = nn.ModuleList(
            nn.Sequential(nn.AdaptiveAvgPool2d(b), _conv_bn_relu(in_ch, branch, 1, norm)) for b in bins
        )
        self.fuse = _conv_bn_relu(in_ch + branch * len(bins), out_ch, 3, norm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        pooled = [F.interpolate(b(x), size=size, mode="bilinear", align_corners=False) for b in self.branches]
        return self.fuse(torch.cat([x, *pooled], dim=1))


class PSPNetModule(nn.Module):
    """(optional 2x pooling) -> dilated ResNet taps -> PPM -> classifier."""

    def __init__(self, params: PSPNetParams, input_spec: BackboneInput) -> None:
        super().__init__()
        self.extra_downsample = params.extra_downsample
        self.encoder = resnet_encoder(
            params.depth, TAPS, dilated=DILATED, in_channels=input_spec.channels, norm=params.norm)
        channels = resnet_stages(params.depth, DILATED)[TAPS[-1]].channels
        self.ppm = PyramidPooling(channels, params.bins, params.ppm_channels, params.norm)
        self.dropout = nn.Dropout2d(params.dropout)
        self.classifier = nn.Conv2d(params.ppm_channels, input_spec.num_classes, 1)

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
    conformance_params = {"depth": 18, "ppm_channels": 16}

    def output_spec(self, params: PSPNetParams, input_spec: BackboneInput) -> BackboneSpec:
        stages = resnet_stages(params.depth, DILATED)
        k = 2 if params.extra_downsample else 1
        pyramid = tuple(FeatureSpec(stages[t].channels, scaled(stages[t].stride, k)) for t in TAPS)
        return BackboneSpec(
            pyramid=pyramid,
            final=FeatureSpec(params.ppm_channels, pyramid[-1].stride),
            logits=FeatureSpec(input_spec.num_classes, (1, 1)),
        )

    def build(self, params: PSPNetParams, input_spec: BackboneInput) -> nn.Module:
        return PSPNetModule(params, input_spec)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [PSPNet]
