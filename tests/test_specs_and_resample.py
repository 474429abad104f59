"""Specs (ceil size rule) and the resampling ops the fusion modules use."""

import math

import pytest
import torch

from pyfu_registry.geometry.resample import pool_mapping, resample_to_crop, sample_camera_features
from pyfu_registry.layers import ConvNormAct
from pyfu_registry.specs import Crop, FeatureSpec, output_size


@pytest.mark.parametrize("size", [(31, 97), (64, 2048), (1, 1), (7, 9)])
@pytest.mark.parametrize("stride", [(1, 2), (2, 2), (2, 8)])
def test_ceil_rule_matches_strided_convolutions(size, stride):
    conv = ConvNormAct(1, 1, 3, stride=stride).eval()
    out = conv(torch.zeros(1, 1, *size))
    assert tuple(out.shape[-2:]) == output_size(size, stride) == (math.ceil(size[0] / stride[0]), math.ceil(size[1] / stride[1]))


def test_feature_spec_rejects_bad_values_and_compares_by_value():
    assert FeatureSpec(8, (2, 4)) == FeatureSpec(8, [2, 4])  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        FeatureSpec(0)
    with pytest.raises(ValueError):
        FeatureSpec(3, (0, 1))
    assert str(FeatureSpec(48, (4, 16))) == "48ch@4x16"


def test_pool_mapping_averages_valid_cells_only():
    mapping = torch.zeros(1, 3, 2, 4)
    mapping[0, 0, 0, 0], mapping[0, 2, 0, 0] = 0.5, 1.0  # one valid pixel in the first 2x2 cell
    mapping[0, 0, :, 2:], mapping[0, 2, :, 2:] = -0.25, 1.0  # second cell fully valid
    pooled = pool_mapping(mapping, (2, 2))
    assert pooled.shape == (1, 3, 1, 2)
    assert pooled[0, 0, 0, 0] == pytest.approx(0.5)  # the empty pixels do not dilute the mean
    assert pooled[0, 0, 0, 1] == pytest.approx(-0.25)
    assert pooled[0, 2].tolist() == [[1.0, 1.0]]


def test_sample_camera_features_reads_the_mapped_pixel_and_masks_empty_cells():
    width = 8
    image = torch.arange(width, dtype=torch.float32).repeat(1, 1, 4, 1)  # value = column index
    mapping = torch.zeros(1, 3, 1, 2)
    column = 5
    mapping[0, 0, 0, 0] = 2 * (column + 0.5) / width - 1  # centre of column 5
    mapping[0, 2, 0, 0] = 1.0
    mapping[0, 0, 0, 1] = 0.0  # invalid cell: must come out as zero
    sampled = sample_camera_features(image, mapping, (1, 1), (4, width))
    assert sampled[0, 0, 0, 0] == pytest.approx(column)
    assert sampled[0, 0, 0, 1] == 0.0


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
@pytest.mark.parametrize("pixel", [3.5, 640.2, 1236.0, 1240.9])
def test_a_strided_camera_map_is_sampled_at_the_pixels_own_cell(pixel: float, mode: str) -> None:
    """A 1241-pixel image at stride 8 has ceil(1241 / 8) = 156 cells covering 1248 pixels: the
    mapping (normalised by the image) must be rescaled to that extent, or a point near the right
    edge reads a cell up to 7 px to its left. Each cell's value is its index: nearest sampling
    reads floor(pixel / 8), bilinear the position between cell centres, pixel / 8 - 0.5."""
    image_hw, stride = (376, 1241), (8, 8)
    cells = -(-image_hw[1] // stride[1])
    features = torch.arange(cells, dtype=torch.float32).repeat(1, 1, 47, 1)
    mapping = torch.zeros(1, 3, 1, 1)
    mapping[0, 0] = 2 * pixel / image_hw[1] - 1
    mapping[0, 1] = 0.0
    mapping[0, 2] = 1.0
    sampled = sample_camera_features(features, mapping, stride, image_hw, mode)[0, 0, 0, 0].item()
    if mode == "nearest":
        assert sampled == pixel // 8
    else:
        expected = min(max(pixel / 8 - 0.5, 0.0), cells - 1)
        weight = 1.0 if 0.0 <= pixel / 8 - 0.5 <= cells - 1 else 1 - abs(pixel / 8 - 0.5 - expected)
        assert sampled == pytest.approx(expected * weight, abs=1e-3)


def test_resample_to_crop_picks_the_crop_window():
    rows, cols = torch.meshgrid(torch.arange(16.0), torch.arange(64.0), indexing="ij")
    image = (rows * 100 + cols)[None, None]
    crop = Crop(top=4, left=20, height=8, width=16)
    out = resample_to_crop(image, (1, 1), crop, (1, 1))
    assert out.shape == (1, 1, 8, 16)
    assert torch.allclose(out[0, 0], image[0, 0, 4:12, 20:36])
    coarse = resample_to_crop(image[:, :, ::2, ::4], (2, 4), crop, (2, 4))  # same window at stride (2, 4)
    assert coarse.shape == (1, 1, 4, 4)
    assert torch.allclose(coarse[0, 0], image[0, 0, 4:12:2, 20:36:4])
