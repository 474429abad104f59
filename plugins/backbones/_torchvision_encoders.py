"""torchvision encoders for the paper backbones: build, adapt (input channels, per-axis
strides, dilation, normalisation), describe statically and cut into tapped stages.

One place for the three plugins (``efficientps_rv``, ``efficientps``, ``pspnet``). Encoders are
built from torchvision's own builders with ``weights=None`` (nothing is ever downloaded) and
kept under the attribute ``model`` of :class:`TorchvisionEncoder`, so a torchvision state-dict
key ``K`` lives at ``<encoder path>.model.K`` (what :mod:`pyfu_registry.weights` relies on).

Stage numbering (written once, used by all plugins):

* EfficientNet: the helpers index torchvision's ``features[i]``: ``features[0]`` the 3x3 stem,
  ``[1]..[7]`` the seven MBConv stages, ``[8]`` the final 1x1 convolution. The paper (and
  EfficientPS, and DESIGN) count stages as the EfficientNet paper's Table 1, from 1 with the
  stem as stage 1: paper stage ``s`` is ``features[s - 1]`` (its stage 9 also holds the
  pooling and classifier, which the encoders drop). Downsampling layers of the B-family: the
  stem, and the first block of ``features[2]``, ``[3]``, ``[4]`` and ``[6]``.
* ResNet: stage 0 is the stem (conv1, bn1, relu, maxpool; stride 4), stages 1..4 are
  ``layer1..layer4`` (conv2_x .. conv5_x).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from pyfu_registry.errors import SpecError
from pyfu_registry.layers import make_norm
from pyfu_registry.specs import Stride

EncoderNorm = Literal["batch", "group"]
EncoderActivation = Literal["silu", "leaky_relu"]
ResNetDepth = Literal[18, 34, 50, 101, 152]


@dataclass(frozen=True)
class StageInfo:
    """Static description of one encoder stage: output channels and cumulative per-axis stride."""

    channels: int
    stride: Stride


# --------------------------------------------------------------------------- static side


def cumulative_strides(factors: Sequence[int], horizontal_only: int = 0) -> list[Stride]:
    """Cumulative per-axis strides of stages with downsampling ``factors``; the first
    ``horizontal_only`` downsampling stages (factor 2) downsample columns only."""
    sh = sw = 1
    seen = 0
    out: list[Stride] = []
    for factor in factors:
        if factor == 2:
            sw *= 2
            if seen >= horizontal_only:
                sh *= 2
            seen += 1
        elif factor != 1:
            raise SpecError(f"unsupported stage stride {factor}")
        out.append((sh, sw))
    return out


def efficientnet_setting(width_mult: float, depth_mult: float) -> tuple[list, int]:
    """torchvision's MBConv settings of the EfficientNet-B family for these multipliers,
    and the final 1x1 convolution's channels (pure: configuration objects only)."""
    from torchvision.models import efficientnet as tv_efficientnet  # here: `pyfu` starts without torchvision

    setting, last_channel = tv_efficientnet._efficientnet_conf(
        "efficientnet_b0", width_mult=width_mult, depth_mult=depth_mult
    )
    last = last_channel if last_channel is not None else 4 * setting[-1].out_channels
    return list(setting), last


def efficientnet_stages(width_mult: float, depth_mult: float, horizontal_only: int = 0) -> list[StageInfo]:
    """Channels and strides of the nine EfficientNet stages (stem, 7 MBConv, 1x1 conv), indexed as ``features``."""
    setting, last = efficientnet_setting(width_mult, depth_mult)
    channels = [setting[0].input_channels] + [c.out_channels for c in setting] + [last]
    factors = [2] + [c.stride for c in setting] + [1]
    return [StageInfo(c, s) for c, s in zip(channels, cumulative_strides(factors, horizontal_only))]


def resnet_expansion(depth: int) -> int:
    """Channel expansion of the residual blocks: 1 for basic-block ResNets, 4 for bottlenecks."""
    return 1 if depth in (18, 34) else 4


def resnet_stages(depth: int, dilated: Sequence[bool] = (False, False, False)) -> list[StageInfo]:
    """Channels and strides of the five ResNet stages (stem, layer1..layer4); ``dilated[i]``
    replaces the stride of ``layer{i+2}`` by dilation as torchvision's flag of the same name."""
    e = resnet_expansion(depth)
    channels = [64, 64 * e, 128 * e, 256 * e, 512 * e]
    factors = [4, 1] + [1 if d else 2 for d in dilated]
    strides: list[Stride] = []
    s = 1
    for f in factors:
        s *= f
        strides.append((s, s))
    return [StageInfo(c, st) for c, st in zip(channels, strides)]


def scaled(stride: Stride, factor: int) -> Stride:
    """A stride multiplied by ``factor`` on both axes (the input downsampled ``factor`` x first)."""
    return (stride[0] * factor, stride[1] * factor)


# --------------------------------------------------------------------------- runtime side


def halve(x: torch.Tensor) -> torch.Tensor:
    """The paper's additional 2x camera downsampling: 2x2 average pooling, ``ceil(n / 2)`` sizes."""
    return F.avg_pool2d(x, 2, ceil_mode=True)


class TorchvisionEncoder(nn.Module):
    """A torchvision network cut into named stages; ``forward`` returns the tapped stages' outputs.

    ``model`` keeps torchvision's own module names (so its state dict has torchvision's keys);
    parts after the last tapped stage are deleted. ``stem_key`` names the first convolution's
    weight, whose input channels may differ from torchvision's 3 (see the weight loader).
    """

    #: Marks the module for :func:`pyfu_registry.weights.load_weights` (torchvision key mapping).
    weights_source = "torchvision"

    def __init__(self, model: nn.Module, stages: Sequence[Sequence[str]], taps: Sequence[int], stem_key: str) -> None:
        super().__init__()
        self.model = model
        self.stages = [tuple(s) for s in stages]
        self.taps = tuple(taps)
        self.stem_key = stem_key
        if not self.taps or sorted(set(self.taps)) != list(self.taps) or self.taps[-1] >= len(self.stages):
            raise ValueError(f"taps {self.taps} must be increasing stage indices below {len(self.stages)}")

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outs: list[torch.Tensor] = []
        for index, names in enumerate(self.stages[: self.taps[-1] + 1]):
            for name in names:
                x = self.model.get_submodule(name)(x)
            if index in self.taps:
                outs.append(x)
        return outs


def replace_batchnorm(module: nn.Module, norm: EncoderNorm) -> nn.Module:
    """Replace every ``BatchNorm2d`` in ``module`` (in place) by ``make_norm(norm, C)``."""
    if norm == "batch":
        return module
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, make_norm(norm, child.num_features))
        else:
            replace_batchnorm(child, norm)
    return module


def _replace_stem(conv: nn.Conv2d, in_channels: int, stride: Stride) -> nn.Conv2d:
    """The stem convolution with ``in_channels`` inputs and ``stride`` (same kernel and padding;
    a new one is initialised as torchvision initialises its convolutions, Kaiming normal fan-out)."""
    if conv.in_channels == in_channels:
        conv.stride = stride
        return conv
    stem = nn.Conv2d(
        in_channels, conv.out_channels, conv.kernel_size, stride, conv.padding,
        conv.dilation, conv.groups, conv.bias is not None,
    )
    nn.init.kaiming_normal_(stem.weight, mode="fan_out", nonlinearity="relu")
    return stem


def _first_strided_conv(module: nn.Module) -> nn.Conv2d:
    """The first convolution with a stride above 1 inside ``module`` (the block's downsampler)."""
    for sub in module.modules():
        if isinstance(sub, nn.Conv2d) and max(sub.stride) > 1:
            return sub
    raise ValueError("no strided convolution found")


def efficientnet_encoder(
    width_mult: float, depth_mult: float, taps: Sequence[int], *, in_channels: int = 3,
    horizontal_only: int = 0, norm: EncoderNorm = "batch", bn_eps: float = 1e-5, bn_momentum: float = 0.1,
    stochastic_depth: float = 0.2, squeeze_excitation: bool = True, activation: EncoderActivation = "silu",
) -> TorchvisionEncoder:
    """EfficientNet-B-family encoder (torchvision ``EfficientNet`` with these multipliers),
    truncated after the last tapped stage; the first ``horizontal_only`` downsampling layers
    get stride (1, 2). B1 is (1.0, 1.1), B5 (1.6, 2.2) with BN eps 1e-3, momentum 0.01.
    ``squeeze_excitation=False`` drops the MBConv SE blocks and ``activation="leaky_relu"`` puts
    leaky ReLU 0.01 (in-place activated BN's) where SiLU was: the authors' geffnet encoder."""
    from torchvision.models import efficientnet as tv_efficientnet

    setting, last = efficientnet_setting(width_mult, depth_mult)
    net = tv_efficientnet.EfficientNet(
        setting, dropout=0.0, stochastic_depth_prob=stochastic_depth, last_channel=last,
        norm_layer=partial(nn.BatchNorm2d, eps=bn_eps, momentum=bn_momentum),
    )
    del net.avgpool, net.classifier
    features = net.features
    factors = [2] + [c.stride for c in setting] + [1]
    strided = [i for i, f in enumerate(factors) if f == 2]
    for stage in strided[:horizontal_only]:
        if stage == 0:
            continue  # the stem is rebuilt below
        _first_strided_conv(features[stage][0]).stride = (1, 2)
    stem_stride: Stride = (1, 2) if horizontal_only > 0 else (2, 2)
    features[0][0] = _replace_stem(features[0][0], in_channels, stem_stride)
    net.features = features[: max(taps) + 1]
    _adapt_mbconv(net, squeeze_excitation, activation)
    replace_batchnorm(net, norm)
    return TorchvisionEncoder(net, [[f"features.{i}"] for i in range(len(net.features))], taps, "features.0.0.weight")


def _adapt_mbconv(net: nn.Module, squeeze_excitation: bool, activation: EncoderActivation) -> None:
    """Drop the squeeze-excitation blocks and / or swap SiLU for leaky ReLU 0.01, in place."""
    from torchvision.ops import SqueezeExcitation

    for module in list(net.modules()):
        for name, child in module.named_children():
            if not squeeze_excitation and isinstance(child, SqueezeExcitation):
                setattr(module, name, nn.Identity())
            elif activation == "leaky_relu" and isinstance(child, nn.SiLU):
                setattr(module, name, nn.LeakyReLU(0.01, inplace=True))


def dilate_basic_layer(layer: nn.Sequential, dilation: int, previous: int) -> None:
    """Dilate a layer of ``BasicBlock`` s in place (torchvision supports it for bottlenecks only):
    stride 1 everywhere; the first block's first 3x3 keeps the previous dilation, all others
    get ``dilation`` -- the convention torchvision's ``replace_stride_with_dilation`` follows."""
    for i, block in enumerate(layer):
        for j, conv in enumerate((block.conv1, block.conv2)):
            d = previous if (i == 0 and j == 0) else dilation
            conv.stride, conv.dilation, conv.padding = (1, 1), (d, d), (d, d)
        if block.downsample is not None:
            block.downsample[0].stride = (1, 1)


def _deep_base_stem(in_channels: int) -> nn.Sequential:
    """PSPNet's deep-base stem: three 3x3 convolutions (in -> 64 stride 2, 64 -> 64, 64 -> 128),
    the first two with BN + ReLU; the third's BN and ReLU are the ResNet's own ``bn1`` / ``relu``."""
    layers: list[nn.Module] = []
    for i, (cin, cout) in enumerate(((in_channels, 64), (64, 64), (64, 128))):
        layers.append(nn.Conv2d(cin, cout, 3, 2 if i == 0 else 1, 1, bias=False))
        nn.init.kaiming_normal_(layers[-1].weight, mode="fan_out", nonlinearity="relu")
        if i < 2:
            layers += [nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _dilate_every_block(layer: nn.Sequential, dilation: int) -> None:
    """Dilate every block's 3x3 convolution by ``dilation``, the first block's included (PSPNet)."""
    for block in layer:
        convs = (block.conv2,) if hasattr(block, "conv3") else (block.conv1, block.conv2)
        for conv in convs:
            conv.dilation, conv.padding = (dilation, dilation), (dilation, dilation)


def resnet_encoder(
    depth: ResNetDepth, taps: Sequence[int], *, dilated: Sequence[bool] = (False, True, True),
    in_channels: int = 3, norm: EncoderNorm = "batch", deep_stem: bool = False, dilate_first_block: bool = False,
) -> TorchvisionEncoder:
    """torchvision ResNet-``depth`` encoder; ``dilated`` as ``replace_stride_with_dilation``
    (done by hand for basic-block ResNets, which torchvision refuses to dilate).

    ``deep_stem``: PSPNet's deep-base stem (three 3x3 convolutions, 128 channels into layer1)
    instead of the 7x7 convolution; ``dilate_first_block``: every block of a dilated layer gets
    that layer's dilation (PSPNet: 2 in layer3, 4 in layer4), not only the blocks after the first.
    """
    from torchvision.models import resnet as tv_resnet

    builder = getattr(tv_resnet, f"resnet{depth}")
    if resnet_expansion(depth) == 4:
        net = builder(weights=None, replace_stride_with_dilation=list(dilated))
    else:
        net = builder(weights=None)
        current = 1
        for k, flag in enumerate(dilated):
            previous = current
            if flag:
                current *= 2
                dilate_basic_layer(getattr(net, f"layer{k + 2}"), current, previous)
            elif current > 1:
                raise ValueError("a strided layer after a dilated one is not supported")
    del net.avgpool, net.fc
    if deep_stem:
        net.conv1, net.bn1 = _deep_base_stem(in_channels), nn.BatchNorm2d(128)
        net.inplanes = 128
        block = type(net.layer1[0])
        net.layer1 = net._make_layer(block, 64, len(net.layer1))  # layer1 reads the stem's 128 channels
    else:
        net.conv1 = _replace_stem(net.conv1, in_channels, (2, 2))
    if dilate_first_block:
        dilation = 1
        for k, flag in enumerate(dilated):
            dilation = dilation * 2 if flag else dilation
            if flag:
                _dilate_every_block(getattr(net, f"layer{k + 2}"), dilation)
    stages = [("conv1", "bn1", "relu", "maxpool"), ("layer1",), ("layer2",), ("layer3",), ("layer4",)]
    for k in range(max(taps) + 1, 5):
        delattr(net, f"layer{k}")
    replace_batchnorm(net, norm)
    return TorchvisionEncoder(net, stages[: max(taps) + 1], taps, "conv1.0.weight" if deep_stem else "conv1.weight")
