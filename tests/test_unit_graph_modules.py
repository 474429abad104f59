"""The core modules around the plugins, on stand-in parts: what the full model returns without a
camera image, a camera backbone or a mapping; a fusion module's concatenation (primary first),
resampling and camera sampling in both modes; the mappings pooled once per grid."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from torch import nn

from pyfu_registry.geometry.resample import pool_mapping, resample_to_crop, resample_to_size, sample_camera_features
from pyfu_registry.graph.modules import FusionModule, FusionNetwork, PyFuModel, TwoWayAggregation
from pyfu_registry.specs import Crop


class Backbone(nn.Module):
    def __init__(self, scale: float) -> None:
        super().__init__()
        self.scale = scale

    def forward(self, image):
        return SimpleNamespace(logits=image * self.scale, pyramid=(image,), final=image)


class Records(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def forward(self, lidar, camera, mapping):
        self.calls.append((lidar, camera, mapping))
        return torch.zeros(1)


def test_the_model_without_camera_image_camera_backbone_or_mapping_gives_the_lidar_logits() -> None:
    fusion = Records()
    model = PyFuModel(Backbone(2.0), Backbone(3.0), fusion, Crop(0, 0, 1, 1), "pfb_pfh")
    image, camera, mapping = torch.ones(1, 1, 2, 2), torch.ones(1, 3, 2, 2), torch.zeros(1, 3, 1, 1)
    out = model(image)
    assert out.logits is None and torch.equal(out.lidar_logits, image * 2) and out.camera_logits is None
    out = model(image, camera)  # no mapping: no fused logits, both backbones' own
    assert out.logits is None and torch.equal(out.camera_logits, camera * 3) and fusion.calls == []
    out = model(image, camera, mapping)
    assert out.logits is not None and fusion.calls[0][2] is mapping and torch.equal(out.lidar_logits, image * 2)
    assert model.crop == Crop(0, 0, 1, 1)
    assert torch.equal(fusion.calls[0][0].logits, image * 2) and torch.equal(fusion.calls[0][1].logits, camera * 3)
    lidar_only = PyFuModel(Backbone(2.0), None, None, Crop(0, 0, 1, 1), "lidar_only")
    out = lidar_only(image, camera, mapping)
    assert out.logits is None and out.camera_logits is None and lidar_only.variant == "lidar_only"
    no_fusion = PyFuModel(Backbone(2.0), Backbone(3.0), None, Crop(0, 0, 1, 1), "x")(image, camera, mapping)
    assert no_fusion.logits is None and torch.equal(no_fusion.camera_logits, camera * 3)


def _module(**kwargs) -> FusionModule:
    options = dict(block=nn.Identity(), align=None, crop=Crop(1, 2, 2, 4), grid_stride=(1, 1), grid_index=0,
                   primary_stride=None, secondary_stride=None, secondary_is_camera=False, camera_hw=(8, 8))
    options.update(kwargs)
    return FusionModule(**options)


def test_a_fusion_module_puts_the_primary_first_and_aligns_the_secondary_only() -> None:
    primary, secondary = torch.full((1, 2, 2, 4), 1.0), torch.full((1, 3, 2, 4), 2.0)
    out = _module()(primary, secondary, None)
    assert out.shape == (1, 5, 2, 4) and out[:, :2].eq(1).all() and out[:, 2:].eq(2).all()

    class Double(nn.Module):
        def forward(self, x):
            return x * 2

    aligned = _module(align=Double())(primary, secondary, None)
    assert aligned[:, :2].eq(1).all() and aligned[:, 2:].eq(4).all()  # the primary is never aligned


def test_range_view_inputs_off_the_grid_are_cropped_and_resampled() -> None:
    crop = Crop(1, 2, 2, 4)
    primary = torch.randn(1, 2, 4, 8)  # stride (1, 1) over a 4 x 8 range view
    secondary = torch.randn(1, 3, 2, 4)  # stride (2, 2)
    module = _module(crop=crop, primary_stride=(1, 1), secondary_stride=(2, 2))
    out = module(primary, secondary, None)
    assert torch.allclose(out[:, :2], resample_to_crop(primary, (1, 1), crop, (1, 1)))
    assert torch.allclose(out[:, 2:], resample_to_crop(secondary, (2, 2), crop, (1, 1)))


def test_camera_features_are_sampled_through_the_mapping_bilinear_or_nearest() -> None:
    crop = Crop(0, 0, 4, 4)
    camera = torch.randn(1, 3, 4, 4)  # stride (2, 2) over an 8 x 8 image
    mapping = torch.rand(1, 3, 4, 4) * 2 - 1
    mapping[:, 2] = 1.0
    primary = torch.zeros(1, 1, 2, 2)
    bilinear = _module(crop=crop, grid_stride=(2, 2), secondary_stride=(2, 2), secondary_is_camera=True)
    pooled = pool_mapping(mapping, (2, 2))
    out = bilinear(primary, camera, pooled, mapping)
    assert torch.allclose(out[:, 1:], sample_camera_features(camera, pooled, (2, 2), (8, 8)))
    nearest = _module(crop=crop, grid_stride=(2, 2), secondary_stride=(2, 2), secondary_is_camera=True,
                      sampling="nearest")
    out = nearest(primary, camera, pooled, mapping)
    full = sample_camera_features(camera, mapping, (2, 2), (8, 8), "nearest")
    assert torch.equal(out[:, 1:], resample_to_size(full, (2, 2), "nearest"))
    alone = nearest(primary, camera, mapping[:, :, ::2, ::2])  # no full mapping given: the grid's own
    assert torch.equal(alone[:, 1:], sample_camera_features(camera, mapping[:, :, ::2, ::2], (2, 2), (8, 8),
                                                            "nearest"))
    with pytest.raises(AssertionError) as refused:
        bilinear(primary, camera, None)
    assert str(refused.value).splitlines()[0] == "camera fusion needs the projection mapping"


def test_the_mapping_is_pooled_once_to_every_grid_in_order() -> None:
    network = FusionNetwork(Crop(0, 0, 4, 8), ((1, 1), (2, 4)), None, None, [], [], 4, 3)
    mapping = torch.rand(1, 3, 4, 8)
    mapping[:, 2] = 1.0
    pooled = network.pool_mappings(mapping)
    assert [tuple(m.shape[-2:]) for m in pooled] == [(4, 8), (2, 2)]
    assert pooled[0] is mapping and torch.equal(pooled[1], pool_mapping(mapping, (2, 4)))
    assert network.grids == ((1, 1), (2, 4)) and network.classifier.out_channels == 3


def test_the_aggregation_without_laterals_resamples_as_it_is_told() -> None:
    from pyfu_registry.layers import two_way_aggregate

    torch.manual_seed(0)
    neck = TwoWayAggregation(4, 2, "nearest").eval()
    levels = [torch.randn(1, 4, 4, 4), torch.randn(1, 4, 2, 2)]
    out = neck(levels)
    assert [tuple(t.shape) for t in out] == [(1, 4, 4, 4), (1, 4, 2, 2)] and len(neck.outputs) == 2
    assert all(torch.equal(a, b) for a, b in zip(out, two_way_aggregate(levels, levels, neck.outputs, "nearest")))
    assert not torch.equal(out[0], two_way_aggregate(levels, levels, neck.outputs, "bilinear")[0])


def test_every_camera_fusion_module_gets_the_full_resolution_mapping() -> None:
    """Nearest sampling reads the containing camera cell at the full-resolution crop (the
    authors' lookup): the stride-(1,1) mapping must reach every module, not only its pooled one."""
    from pathlib import Path

    from pyfu_registry.graph import build_model
    from pyfu_registry.recipe.loader import load_recipe

    recipe = load_recipe(Path(__file__).resolve().parent.parent / "recipes" / "demo_cpu.yaml",
                         ["model.fusion_module.sampling=nearest"])
    model = build_model(recipe).eval()
    seen = []
    modules = [*model.fusion_network.pfb.fusion_modules, *model.fusion_network.late_fusion]
    for module in modules:
        module.register_forward_pre_hook(lambda m, args: seen.append((m, args)))
    mapping = torch.zeros(1, 3, 20, 118)
    mapping[:, 2] = 1.0
    with torch.no_grad():
        model(torch.randn(1, 5, 32, 512), torch.randn(1, 3, 96, 320), mapping)
    assert [m for m, _ in seen] == modules
    assert all(len(args) == 4 and args[3] is mapping for _, args in seen)
