"""Shared building blocks of the PyFu graph and the EfficientPS-style plugins.

Every convolution pads by ``dilation * (kernel // 2)`` so that a stride-``s`` layer maps
``n`` pixels to ``ceil(n / s)``: the size rule the specs promise. Normalisation is a
parameter (``"batch"`` by default; EfficientPS's in-place activated BN is replaced by
BatchNorm + leaky ReLU, the substitute DESIGN §5 allows).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from .geometry.resample import ResampleMode, resample_to_size

NormName = Literal["batch", "group", "instance"]


def make_norm(norm: NormName, channels: int) -> nn.Module:
    """A normalisation layer by name; ``group`` uses up to 32 groups that divide ``channels``."""
    if norm == "batch":
        return nn.BatchNorm2d(channels)
    if norm == "group":
        groups = next(g for g in (32, 16, 8, 4, 2, 1) if channels % g == 0)
        return nn.GroupNorm(groups, channels)
    if norm == "instance":
        return nn.InstanceNorm2d(channels, affine=True)
    raise ValueError(f"unknown norm {norm!r}; expected batch, group or instance")


def _pair(value: int | tuple[int, int]) -> tuple[int, int]:
    return (value, value) if isinstance(value, int) else (int(value[0]), int(value[1]))


class ConvNormAct(nn.Sequential):
    """Convolution, normalisation, leaky ReLU (or none); ``ceil(n / stride)`` output size."""

    def __init__(
        self, in_ch: int, out_ch: int, kernel: int = 3, stride: int | tuple[int, int] = 1,
        dilation: int | tuple[int, int] = 1, groups: int = 1, norm: NormName = "batch", act: bool = True,
    ) -> None:
        dil = _pair(dilation)
        padding = (dil[0] * (kernel // 2), dil[1] * (kernel // 2))
        layers: list[nn.Module] = [
            nn.Conv2d(in_ch, out_ch, kernel, _pair(stride), padding, dil, groups=groups, bias=False),
            make_norm(norm, out_ch),
        ]
        if act:
            layers.append(nn.LeakyReLU(0.01, inplace=True))
        super().__init__(*layers)


class SeparableConv(nn.Sequential):
    """3x3 depthwise-separable convolution (depthwise, then pointwise), each normalised."""

    def __init__(self, in_ch: int, out_ch: int, dilation: int | tuple[int, int] = 1, norm: NormName = "batch") -> None:
        super().__init__(
            ConvNormAct(in_ch, in_ch, 3, dilation=dilation, groups=in_ch, norm=norm),
            ConvNormAct(in_ch, out_ch, 1, norm=norm),
        )


def _shortcut(in_ch: int, out_ch: int, norm: NormName) -> nn.Module:
    """Identity for equal widths, else a 1x1 convolution + normalisation (ResNet's projection)."""
    return nn.Identity() if in_ch == out_ch else ConvNormAct(in_ch, out_ch, 1, norm=norm, act=False)


ExpandFrom = Literal["input", "output", "wider"]


class InvertedResidual(nn.Module):
    """Inverted residual block (MobileNetV2 / EfficientPS IRB): expand 1x1, depthwise, project 1x1.

    The hidden width is ``expansion`` times the input (``expand_from="input"``), the output or
    the wider of the two. ``kernel`` is the depthwise kernel: 1 gives the authors' pointwise IRB
    (every kernel 1x1: an in -> hidden -> out MLP per pixel), 3 the MobileNetV2 form. With
    ``shortcut`` the block adds the identity (equal widths) or a 1x1 projection of its input;
    without, it is the plain three-layer body (the authors' IRB, whose widths differ).
    """

    def __init__(self, in_ch: int, out_ch: int, expansion: float = 4, norm: NormName = "batch",
                 expand_from: ExpandFrom = "wider", kernel: int = 3, shortcut: bool = True) -> None:
        super().__init__()
        base = {"input": in_ch, "output": out_ch, "wider": max(in_ch, out_ch)}[expand_from]
        hidden = max(int(round(base * expansion)), 1)
        self.body = nn.Sequential(
            ConvNormAct(in_ch, hidden, 1, norm=norm),
            ConvNormAct(hidden, hidden, kernel, groups=hidden, norm=norm),
            ConvNormAct(hidden, out_ch, 1, norm=norm, act=False),
        )
        self.shortcut = _shortcut(in_ch, out_ch, norm) if shortcut else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.body(x)
        return out if self.shortcut is None else self.shortcut(x) + out


class BottleneckResidual(nn.Module):
    """ResNet bottleneck residual block: 1x1 to ``mid``, 3x3, 1x1 to ``out_ch``, shortcut, leaky ReLU.

    ``mid`` is ``width // reduction`` of ``width`` = the output (``reduce_from="output"``) or the
    input (``"input"``: the authors' BRB, ``Bottleneck(in, in // 2)`` with expansion 2).
    """

    def __init__(self, in_ch: int, out_ch: int, reduction: int = 4, norm: NormName = "batch",
                 reduce_from: Literal["input", "output"] = "output") -> None:
        super().__init__()
        mid = max((in_ch if reduce_from == "input" else out_ch) // reduction, 1)
        self.body = nn.Sequential(
            ConvNormAct(in_ch, mid, 1, norm=norm),
            ConvNormAct(mid, mid, 3, norm=norm),
            ConvNormAct(mid, out_ch, 1, norm=norm, act=False),
        )
        self.shortcut = _shortcut(in_ch, out_ch, norm)
        self.act = nn.LeakyReLU(0.01, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.shortcut(x) + self.body(x))


class BasicResidual(nn.Module):
    """ResNet basic residual block: two 3x3 convolutions (in -> out -> out) and the shortcut
    (identity, or 1x1 + normalisation when the width changes)."""

    def __init__(self, channels: int, norm: NormName = "batch", out_ch: int | None = None) -> None:
        super().__init__()
        out_ch = channels if out_ch is None else out_ch
        self.body = nn.Sequential(
            ConvNormAct(channels, out_ch, 3, norm=norm),
            ConvNormAct(out_ch, out_ch, 3, norm=norm, act=False),
        )
        self.shortcut = _shortcut(channels, out_ch, norm)
        self.act = nn.LeakyReLU(0.01, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.shortcut(x) + self.body(x))


class TwoWayFPN(nn.Module):
    """EfficientPS two-way FPN: 1x1 laterals, a top-down (upsample + add) and a bottom-up
    (downsample + add) path; per level the two are summed and passed through a 3x3 conv.

    Inputs fine to coarse; neighbouring levels are resampled to each other's size, so any
    per-axis stride ratio works.
    """

    def __init__(self, in_channels: Sequence[int], out_ch: int, norm: NormName = "batch",
                 resample: ResampleMode = "bilinear") -> None:
        super().__init__()
        self.resample = resample
        self.top_down_laterals = nn.ModuleList(ConvNormAct(c, out_ch, 1, norm=norm) for c in in_channels)
        self.bottom_up_laterals = nn.ModuleList(ConvNormAct(c, out_ch, 1, norm=norm) for c in in_channels)
        self.outputs = nn.ModuleList(ConvNormAct(out_ch, out_ch, 3, norm=norm) for _ in in_channels)

    def forward(self, features: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        return two_way_aggregate(
            [lat(f) for lat, f in zip(self.top_down_laterals, features)],
            [lat(f) for lat, f in zip(self.bottom_up_laterals, features)],
            self.outputs, self.resample,
        )


def two_way_aggregate(
    top_down_in: Sequence[torch.Tensor], bottom_up_in: Sequence[torch.Tensor], outputs: nn.ModuleList,
    resample: ResampleMode = "bilinear",
) -> list[torch.Tensor]:
    """Top-down and bottom-up passes over fine-to-coarse levels, summed per level, then ``outputs[k]``.

    ``resample``: how a neighbouring level is brought to a level's size (the authors' FPN: nearest).
    """
    levels = len(top_down_in)
    top_down = list(top_down_in)
    for k in range(levels - 2, -1, -1):
        top_down[k] = top_down[k] + resample_to_size(top_down[k + 1], top_down[k].shape[-2:], resample)
    bottom_up = list(bottom_up_in)
    for k in range(1, levels):
        bottom_up[k] = bottom_up[k] + resample_to_size(bottom_up[k - 1], bottom_up[k].shape[-2:], resample)
    return [out(t + b) for out, t, b in zip(outputs, top_down, bottom_up)]


class LSFE(nn.Sequential):
    """Large-scale feature extractor: two 3x3 depthwise-separable convolutions."""

    def __init__(self, in_ch: int, out_ch: int = 128, norm: NormName = "batch") -> None:
        super().__init__(SeparableConv(in_ch, out_ch, norm=norm), SeparableConv(out_ch, out_ch, norm=norm))


#: DPC dilations (rows, cols) as published for EfficientPS / DeepLab's DPC.
DPC_DILATIONS = ((1, 6), (1, 1), (6, 21), (18, 15), (6, 3))


DPCWidth = Literal["input", "output"]


class DPC(nn.Module):
    """Dense prediction cell: five separable 3x3 branches; branches 2-4 read branch 1,
    branch 5 reads branch 4; concatenated and reduced by a 1x1 convolution to ``out_ch``.

    ``width``: the branches run at the input's width (``"input"``, the authors' EfficientPS head:
    five 192 -> 192 convolutions, then 960 -> 96) or the first maps to ``out_ch`` and the rest
    stay there (``"output"``).
    """

    def __init__(self, in_ch: int, out_ch: int = 128, norm: NormName = "batch", width: DPCWidth = "input") -> None:
        super().__init__()
        branch = in_ch if width == "input" else out_ch
        self.branches = nn.ModuleList(
            SeparableConv(in_ch if i == 0 else branch, branch, dilation=d, norm=norm)
            for i, d in enumerate(DPC_DILATIONS)
        )
        self.project = ConvNormAct(5 * branch, out_ch, 1, norm=norm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b1 = self.branches[0](x)
        b2, b3, b4 = (self.branches[i](b1) for i in (1, 2, 3))
        b5 = self.branches[4](b4)
        return self.project(torch.cat([b1, b2, b3, b4, b5], dim=1))


class MismatchCorrection(nn.Module):
    """Mismatch correction: two separable 3x3 convolutions, then bilinear upsampling to ``size``."""

    def __init__(self, channels: int, norm: NormName = "batch") -> None:
        super().__init__()
        self.body = nn.Sequential(SeparableConv(channels, channels, norm=norm), SeparableConv(channels, channels, norm=norm))

    def forward(self, x: torch.Tensor, size: Sequence[int]) -> torch.Tensor:
        return resample_to_size(self.body(x), tuple(size))


class SemanticHead(nn.Module):
    """EfficientPS semantic head over fine-to-coarse levels: LSFE on the fine levels, DPC on
    the ``dpc_levels`` coarsest; each level adds the mismatch-corrected output of the next
    coarser one; all levels upsampled to the finest and concatenated.

    Output: ``levels * out_ch`` channels at the finest level's resolution.
    """

    def __init__(self, in_channels: Sequence[int], out_ch: int = 128, dpc_levels: int = 2, norm: NormName = "batch",
                 dpc_width: DPCWidth = "input") -> None:
        super().__init__()
        levels = len(in_channels)
        if not 0 <= dpc_levels <= levels:
            raise ValueError(f"dpc_levels={dpc_levels} must lie in 0..{levels}")
        self.extractors = nn.ModuleList(
            DPC(c, out_ch, norm, dpc_width) if k >= levels - dpc_levels else LSFE(c, out_ch, norm)
            for k, c in enumerate(in_channels)
        )
        self.corrections = nn.ModuleList(MismatchCorrection(out_ch, norm) for _ in range(levels - 1))
        self.out_channels = levels * out_ch

    def forward(self, features: Sequence[torch.Tensor]) -> torch.Tensor:
        outs = [extract(f) for extract, f in zip(self.extractors, features)]
        for k in range(len(outs) - 2, -1, -1):
            outs[k] = outs[k] + self.corrections[k](outs[k + 1], outs[k].shape[-2:])
        finest = outs[0].shape[-2:]
        return torch.cat([resample_to_size(o, finest) for o in outs], dim=1)
