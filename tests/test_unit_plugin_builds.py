"""The built-in fusion blocks and heads build the layers their parameters and docs/architecture.md
name: each convolution's widths and kernel in order, and where a shortcut sits. Hand-computed
from the parameters, no forward needed (the wiring tests run the forwards)."""

from __future__ import annotations

import pytest
from torch import nn

from pyfu_plugins.fusion.brb_bb import BottleneckBasicFusion
from pyfu_plugins.fusion.irb import IRBFusion
from pyfu_plugins.heads.lidar_semantic import LidarSemanticHead
from pyfu_plugins.heads.pyramid_fusion import PyramidFusionHead
from pyfu_registry.errors import SpecError
from pyfu_registry.layers import DPC, LSFE, BasicResidual, BottleneckResidual, InvertedResidual
from pyfu_registry.specs import FeatureSpec, FusionBlockInput, HeadInput


def convs(module: nn.Module) -> list[tuple[int, int, int]]:
    """``(in, out, kernel)`` of every convolution of ``module`` in order, shortcuts included."""
    return [(m.in_channels, m.out_channels, m.kernel_size[0]) for m in module.modules() if isinstance(m, nn.Conv2d)]


def body_widths(block: InvertedResidual) -> list[tuple[int, int, int]]:
    return convs(block.body)


def build_irb(width: int, out: int, **params) -> nn.Sequential:
    plugin = IRBFusion()
    return plugin.build(plugin.Params(**params), FusionBlockInput(FeatureSpec(width, (1, 1)), out))


@pytest.mark.parametrize("params, chain", [
    ({}, [(12, 6)]),                                           # 1xIRB: in -> out
    ({"repeats": 2}, [(12, 6), (6, 6)]),                       # the authors' 2x: in -> in/2 -> out
    ({"repeats": 3}, [(12, 6), (6, 6), (6, 6)]),
    ({"repeats": 2, "intermediate": "output"}, [(12, 6), (6, 6)]),
])
def test_irb_stacks_its_blocks_through_the_intermediate_width(params, chain):
    blocks = build_irb(12, 6, **params)
    assert all(isinstance(b, InvertedResidual) for b in blocks)
    assert [(b.body[0][0].in_channels, b.body[2][0].out_channels) for b in blocks] == chain


def test_irb_intermediate_width_is_half_the_input_or_the_output():
    half = build_irb(20, 6, repeats=2)
    assert half[0].body[2][0].out_channels == 10 and half[1].body[0][0].in_channels == 10
    output = build_irb(20, 6, repeats=2, intermediate="output")
    assert output[0].body[2][0].out_channels == 6 and output[1].body[0][0].in_channels == 6
    one = build_irb(1, 4, repeats=2)  # half of one channel is still one
    assert one[0].body[2][0].out_channels == 1


def test_irb_defaults_are_the_authors_pointwise_block_without_shortcut():
    (block,) = build_irb(12, 6)
    assert body_widths(block) == [(12, 12, 1), (12, 12, 1), (12, 6, 1)]  # hidden = input, 1x1 kernels
    assert block.shortcut is None


def test_irb_passes_expansion_kernel_and_shortcut_on():
    (block,) = build_irb(12, 6, expansion=2.0, expand_from="output", kernel=3, shortcut=True)
    assert body_widths(block) == [(12, 12, 1), (12, 12, 3), (12, 6, 1)]  # hidden = 2 x the output
    assert convs(block.shortcut) == [(12, 6, 1)]
    (wider,) = build_irb(4, 6, expansion=0.5, expand_from="wider", shortcut=True)
    assert body_widths(wider)[0] == (4, 3, 1)


def build_brb_bb(width: int, out: int, **params) -> nn.Sequential:
    plugin = BottleneckBasicFusion()
    return plugin.build(plugin.Params(**params), FusionBlockInput(FeatureSpec(width, (1, 1)), out))


def test_brb_bb_defaults_keep_the_width_in_the_bottleneck_and_change_it_in_the_basic_block():
    bottleneck, basic = build_brb_bb(16, 6)
    assert isinstance(bottleneck, BottleneckResidual) and isinstance(basic, BasicResidual)
    assert convs(bottleneck.body) == [(16, 8, 1), (8, 8, 3), (8, 16, 1)]  # mid = input / 2
    assert isinstance(bottleneck.shortcut, nn.Identity)
    assert convs(basic.body) == [(16, 6, 3), (6, 6, 3)] and convs(basic.shortcut) == [(16, 6, 1)]


def test_brb_bb_bottleneck_form_changes_the_width_first():
    bottleneck, basic = build_brb_bb(16, 8, width_change="bottleneck", reduction=4)
    assert convs(bottleneck.body) == [(16, 2, 1), (2, 2, 3), (2, 8, 1)]  # mid = output / 4
    assert convs(bottleneck.shortcut) == [(16, 8, 1)]
    assert convs(basic.body) == [(8, 8, 3), (8, 8, 3)] and isinstance(basic.shortcut, nn.Identity)
    (reduced, _) = build_brb_bb(16, 6, reduction=4)
    assert convs(reduced.body)[0] == (16, 4, 1)


def norms(module: nn.Module) -> set[type]:
    return {type(m) for m in module.modules() if isinstance(m, (nn.BatchNorm2d, nn.GroupNorm, nn.InstanceNorm2d))}


@pytest.mark.parametrize("build, params", [(build_irb, {}), (build_irb, {"repeats": 2, "shortcut": True}),
                                           (build_brb_bb, {}), (build_brb_bb, {"width_change": "bottleneck"})])
def test_fusion_blocks_use_the_norm_they_are_given_in_every_layer(build, params):
    assert norms(build(8, 4, **params)) == {nn.BatchNorm2d}
    assert norms(build(8, 4, norm="group", **params)) == {nn.GroupNorm}


PYRAMID = HeadInput((FeatureSpec(6, (1, 2)), FeatureSpec(10, (2, 4)), FeatureSpec(14, (4, 8))))


@pytest.mark.parametrize("head, late", [(LidarSemanticHead, False), (PyramidFusionHead, True)])
def test_head_spec_is_levels_times_channels_at_the_finest_stride(head, late):
    plugin = head()
    spec = plugin.output_spec(plugin.Params(channels=5), PYRAMID)
    assert spec.features == FeatureSpec(15, (1, 2)) and spec.late_fusion is late


def test_pyramid_head_late_fusion_follows_its_parameter_and_the_lidar_head_never_asks():
    plugin = PyramidFusionHead()
    assert plugin.output_spec(plugin.Params(late_fusion=False), PYRAMID).late_fusion is False
    lidar = LidarSemanticHead()
    assert lidar.output_spec(lidar.Params(), PYRAMID).late_fusion is False


@pytest.mark.parametrize("pyramid, params, message", [
    (HeadInput(()), {}, "the head needs at least one pyramid level"),
    (PYRAMID, {"dpc_levels": 4}, "dpc_levels=4 but the pyramid has 3 level(s)"),
])
def test_head_refuses_what_it_cannot_build_naming_the_numbers(pyramid, params, message):
    plugin = LidarSemanticHead()
    with pytest.raises(SpecError) as refused:
        plugin.output_spec(plugin.Params(**params), pyramid)
    assert str(refused.value) == message


def test_head_allows_one_level_and_a_dpc_on_every_level():
    plugin = LidarSemanticHead()
    assert plugin.output_spec(plugin.Params(dpc_levels=3, channels=4), PYRAMID).features.channels == 12
    one = HeadInput(PYRAMID.pyramid[:1])
    assert plugin.output_spec(plugin.Params(dpc_levels=1, channels=4), one).features == FeatureSpec(4, (1, 2))


@pytest.mark.parametrize("head", [LidarSemanticHead, PyramidFusionHead])
def test_head_builds_lsfe_on_fine_levels_and_dpc_on_the_coarsest(head):
    plugin = head()
    built = plugin.build(plugin.Params(channels=4, dpc_levels=1, norm="group"), PYRAMID)
    assert [type(e) for e in built.extractors] == [LSFE, LSFE, DPC]
    assert [convs(e)[0][0] for e in built.extractors] == [6, 10, 14]  # each level's own width in
    assert built.out_channels == 12 and norms(built) == {nn.GroupNorm}
    two = plugin.build(plugin.Params(channels=4, dpc_levels=2), PYRAMID)
    assert [type(e) for e in two.extractors] == [LSFE, DPC, DPC]


def test_head_dpc_width_reaches_the_dpc():
    plugin = LidarSemanticHead()
    at_input = plugin.build(plugin.Params(channels=4, dpc_width="input"), PYRAMID).extractors[-1]
    at_channels = plugin.build(plugin.Params(channels=4, dpc_width="output"), PYRAMID).extractors[-1]
    assert convs(at_input)[1] == (14, 14, 1) and convs(at_channels)[1] == (14, 4, 1)  # after the depthwise 3x3
