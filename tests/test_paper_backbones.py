"""The paper backbones (efficientps_rv, efficientps, pspnet): static specs exact for any input size
(full-size models on the meta device, no weights allocated), encoder parameter counts equal to
torchvision's own models; their small real-weight variants run through the conformance kit in
test_conformance.py (once per installed plugin)."""

from __future__ import annotations

import pytest
import torch
import torchvision
from torch import nn

from pyfu_plugins.backbones._torchvision_encoders import (
    cumulative_strides, efficientnet_encoder, efficientnet_stages, resnet_encoder, resnet_stages)
from pyfu_plugins.backbones.efficientps import EfficientPS
from pyfu_plugins.backbones.efficientps_rv import EfficientPSRangeView
from pyfu_plugins.backbones.pspnet import PSPNet
from pyfu_registry.interfaces import BackboneFeatures
from pyfu_registry.specs import BackboneInput, output_size

LIDAR = BackboneInput(5, 20)
CAMERA = BackboneInput(3, 20)
SMALL_EFF = {"width_mult": 0.25, "depth_mult": 0.25, "fpn_channels": 16, "head_channels": 8}


def _params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _assert_matches_spec(plugin, params, input_spec: BackboneInput, out: BackboneFeatures, hw) -> None:
    spec = plugin.output_spec(params, input_spec)
    declared = [*spec.pyramid, spec.final, spec.logits]
    actual = [*out.pyramid, out.final, out.logits]
    assert len(out.pyramid) == len(spec.pyramid) == 3
    for d, a in zip(declared, actual):
        assert tuple(a.shape[1:]) == (d.channels, *output_size(hw, d.stride)), (d, tuple(a.shape), hw)


def _meta_forward(plugin, raw: dict, input_spec: BackboneInput, sizes) -> nn.Module:
    params = plugin.parse_params(raw)
    with torch.device("meta"):
        module = plugin.build(params, input_spec).eval()
        for hw in sizes:
            out = module(torch.empty(1, input_spec.channels, *hw))
            _assert_matches_spec(plugin, params, input_spec, out, hw)
    return module


# ------------------------------------------------------------------- full size, meta device


def test_efficientps_rv_full_size_spec_and_params() -> None:
    """Paper §III-A: stages 3, 4, 6 (Table 1 numbering) = features[2], [3], [5]; stages 7-9 removed;
    the stem and features[2] (the first two downsamplings) stride (1, 2)."""
    plugin = EfficientPSRangeView()
    module = _meta_forward(plugin, {}, LIDAR, [(64, 2048), (31, 97), (64, 1800)])
    spec = plugin.output_spec(plugin.parse_params({}), LIDAR)
    assert [(p.channels, p.stride) for p in spec.pyramid] == [(24, (1, 4)), (40, (2, 8)), (112, (4, 16))]
    assert spec.final.channels == 3 * 128 and spec.final.stride == (1, 4)
    with torch.device("meta"):
        reference = torchvision.models.efficientnet_b1(weights=None).features[:6]
    stem = reference[0][0]
    # features[0..5] of torchvision's B1 (stages 1-6), plus the two extra stem input channels.
    assert _params(module.encoder) == _params(reference) + stem.out_channels * 2 * 3 * 3
    features = module.encoder.model.features
    assert len(features) == 6
    assert features[0][0].stride == (1, 2) and features[0][0].in_channels == 5
    strided = [m.stride for m in features[2][0].modules() if isinstance(m, nn.Conv2d) and max(m.stride) > 1]
    assert strided == [(1, 2)]
    strided = [m.stride for m in features[3][0].modules() if isinstance(m, nn.Conv2d) and max(m.stride) > 1]
    assert strided == [(2, 2)]
    # A 3-level FPN and a head with one DPC (the removed level's DPC removed).
    assert len(module.fpn.outputs) == 3
    assert [type(e).__name__ for e in module.head.extractors] == ["LSFE", "LSFE", "DPC"]


def test_efficientps_full_size_spec_and_params() -> None:
    """EfficientPS with B5: FPN on stages 3, 4, 6, 9 (features[2], [3], [5], [8]); the PFB gets
    stages 3, 4, 6 (40, 64, 176 channels at strides 4, 8, 16)."""
    plugin = EfficientPS()
    module = _meta_forward(plugin, {}, CAMERA, [(376, 1241), (31, 97)])
    spec = plugin.output_spec(plugin.parse_params({}), CAMERA)
    assert [(p.channels, p.stride) for p in spec.pyramid] == [(40, (4, 4)), (64, (8, 8)), (176, (16, 16))]
    assert (spec.final.channels, spec.final.stride) == (512, (4, 4))
    with torch.device("meta"):
        reference = torchvision.models.efficientnet_b5(weights=None).features
    assert _params(module.encoder) == _params(reference)
    bn = next(m for m in module.encoder.modules() if isinstance(m, nn.BatchNorm2d))
    assert (bn.eps, bn.momentum) == (1e-3, 0.01)  # as torchvision builds B5
    down = plugin.parse_params({"extra_downsample": True})
    _meta_forward(plugin, {"extra_downsample": True}, CAMERA, [(1080, 1920), (31, 97)])
    assert plugin.output_spec(down, CAMERA).pyramid[0].stride == (8, 8)


def test_pspnet_full_size_spec_and_params() -> None:
    """The authors' CameraPSPNet: deep-base ResNet-101 (42,623,936) + PPM (4,198,400), final = the
    raw 4096-channel concatenation; ``ppm_fuse`` and the 7x7 stem stay options."""
    plugin = PSPNet()
    module = _meta_forward(plugin, {}, CAMERA, [(376, 1241), (31, 97)])
    spec = plugin.output_spec(plugin.parse_params({}), CAMERA)
    assert [(p.channels, p.stride) for p in spec.pyramid] == [(512, (8, 8)), (1024, (8, 8)), (2048, (8, 8))]
    assert (spec.final.channels, spec.final.stride) == (4096, (8, 8))
    assert _params(module.encoder) == 42_623_936
    stem = [m for m in module.encoder.model.conv1.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size) for c in stem] == [(3, 64, (3, 3)), (64, 64, (3, 3)),
                                                                              (64, 128, (3, 3))]
    layer3, layer4 = module.encoder.model.layer3, module.encoder.model.layer4
    assert {b.conv2.dilation for b in layer3} == {(2, 2)} and {b.conv2.dilation for b in layer4} == {(4, 4)}
    assert _params(module.ppm) == 4 * (2048 * 512 + 2 * 512)
    assert module.ppm.align_corners
    old = plugin.parse_params({"ppm_fuse": True, "deep_stem": False, "dilate_first_block": False})
    with torch.device("meta"):
        reference = torchvision.models.resnet101(weights=None)
        before = plugin.build(old, CAMERA)
    expected = sum(p.numel() for n, p in reference.named_parameters() if not n.startswith("fc."))
    assert _params(before.encoder) == expected
    # PPM: four 1x1 branches 2048 -> 512 (+BN), 3x3 4096 -> 512 (+BN), as published.
    assert _params(before.ppm) == 4 * (2048 * 512 + 2 * 512) + 4096 * 512 * 9 + 2 * 512
    assert plugin.output_spec(old, CAMERA).final.channels == 512
    _meta_forward(plugin, {"extra_downsample": True}, CAMERA, [(1080, 1920), (31, 97)])
    assert plugin.output_spec(plugin.parse_params({"extra_downsample": True}), CAMERA).final.stride == (16, 16)


# ------------------------------------------------------------------- encoder helpers


def test_cumulative_strides_horizontal_only() -> None:
    b1 = [2, 1, 2, 2, 2, 1, 2, 1, 1]  # stem, seven MBConv stages, 1x1 conv
    assert cumulative_strides(b1, 2)[2:6] == [(1, 4), (2, 8), (4, 16), (4, 16)]
    assert cumulative_strides(b1, 0)[6] == (32, 32)
    assert [s.stride for s in efficientnet_stages(1.0, 1.1, 2)] == cumulative_strides(b1, 2)


@pytest.mark.parametrize("depth", [18, 34, 50])
def test_resnet_encoder_variants(depth: int) -> None:
    with torch.device("meta"):
        encoder = resnet_encoder(depth, (2, 3, 4))
        reference = getattr(torchvision.models, f"resnet{depth}")(weights=None)
        taps = encoder(torch.empty(1, 3, 33, 67))
    expected = sum(p.numel() for n, p in reference.named_parameters() if not n.startswith("fc."))
    assert _params(encoder) == expected
    stages = resnet_stages(depth, (False, True, True))
    assert [tuple(t.shape[1:]) for t in taps] == [(stages[k].channels, 5, 9) for k in (2, 3, 4)]
    if depth < 50:  # dilated by hand, with torchvision's bottleneck convention
        layer4 = encoder.model.layer4
        assert layer4[0].conv1.dilation == (2, 2) and layer4[0].conv2.dilation == (4, 4)
        assert layer4[1].conv1.dilation == (4, 4)


def test_group_norm_replaces_every_batchnorm() -> None:
    encoder = efficientnet_encoder(0.25, 0.25, (3, 4, 6), norm="group")
    assert not any(isinstance(m, nn.BatchNorm2d) for m in encoder.modules())
    assert any(isinstance(m, nn.GroupNorm) for m in encoder.modules())
    module = PSPNet().build(PSPNet().parse_params({"depth": 18, "ppm_channels": 16, "norm": "group"}), CAMERA)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in module.modules())


def test_params_reject_unknown_and_bad_values() -> None:
    with pytest.raises(ValueError):
        EfficientPSRangeView().parse_params({"checkpoint": "x.pt"})
    with pytest.raises(ValueError):
        EfficientPSRangeView().parse_params({"taps": [4, 3, 6]})
    with pytest.raises(ValueError):
        PSPNet().parse_params({"depth": 42})


# ------------------------------------------------------------------- small real weights


@pytest.mark.parametrize("plugin, raw, input_spec", [
    (EfficientPSRangeView(), {**SMALL_EFF, "norm": "group"}, LIDAR),
    (EfficientPS(), {**SMALL_EFF, "extra_downsample": True}, CAMERA),
    (PSPNet(), {"depth": 34, "ppm_channels": 16, "extra_downsample": True}, CAMERA),
])
def test_small_variants_forward_odd_sizes(plugin, raw, input_spec) -> None:
    params = plugin.parse_params(raw)
    torch.manual_seed(0)
    module = plugin.build(params, input_spec).eval()
    for hw in [(31, 97), (17, 45)]:
        with torch.no_grad():
            out = module(torch.randn(2, input_spec.channels, *hw))
        _assert_matches_spec(plugin, params, input_spec, out, hw)
        assert all(torch.isfinite(t).all() for t in (*out.pyramid, out.final, out.logits))
