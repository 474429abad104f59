"""Moving features between grids by hand: the mapping pooled per stride, the camera cell a point
reads at an anisotropic stride, dtypes kept, the crop's edge cells, and resampling between
neighbouring grids (identity, nearest, bilinear with align_corners=False)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from pyfu_registry.geometry.resample import (crop_grid, pool_mapping, resample_to_crop, resample_to_size,
                                             sample_camera_features)
from pyfu_registry.specs import Crop


def mapping_of(points: list[tuple[float, float]], image_hw: tuple[int, int]) -> torch.Tensor:
    """A 1 x 3 x 1 x N mapping of camera pixels ``(u, v)`` (all valid), normalised by the image."""
    h, w = image_hw
    cells = torch.tensor([[2 * u / w - 1, 2 * v / h - 1, 1.0] for u, v in points])
    return cells.T.reshape(1, 3, 1, len(points))


@pytest.mark.parametrize("stride", [(2, 1), (1, 2)])
def test_a_mapping_pooled_along_one_axis_halves_that_axis(stride) -> None:
    mapping = torch.zeros(1, 3, 4, 4)
    mapping[:, 2] = 1
    pooled = pool_mapping(mapping, stride)
    assert pooled.shape == (1, 3, 4 // stride[0], 4 // stride[1])
    identity = pool_mapping(mapping, (1, 1))
    assert identity is mapping


def test_pooling_averages_only_the_valid_pixels_of_a_cell() -> None:
    mapping = torch.zeros(1, 3, 2, 2)
    mapping[0, :, 0, 0] = torch.tensor([0.5, -0.5, 1.0])
    mapping[0, :, 1, 1] = torch.tensor([0.1, 0.3, 1.0])
    mapping[0, :2, 0, 1] = 0.9  # no point: its coordinates must not count
    pooled = pool_mapping(mapping, (2, 2))
    assert torch.allclose(pooled[0, :, 0, 0], torch.tensor([0.3, -0.1, 1.0]))
    empty = pool_mapping(torch.zeros(1, 3, 2, 2), (2, 2))
    assert torch.equal(empty, torch.zeros(1, 3, 1, 1))


def test_a_point_reads_the_camera_cell_it_falls_in_at_an_anisotropic_stride() -> None:
    image_hw, stride = (5, 9), (2, 4)  # ceil sizes: 3 x 3 cells covering 6 x 12 pixels
    features = (10 * torch.arange(3).view(3, 1) + torch.arange(3).view(1, 3)).float().view(1, 1, 3, 3)
    points = [(8.5, 4.5), (3.9, 1.9), (4.1, 2.1), (0.2, 4.9)]  # (u, v) pixels
    sampled = sample_camera_features(features, mapping_of(points, image_hw), stride, image_hw, mode="nearest")
    assert sampled.flatten().tolist() == [22.0, 0.0, 11.0, 20.0]  # row floor(v / 2), column floor(u / 4)


def test_cells_without_a_point_are_zero_and_dtypes_follow_the_features() -> None:
    mapping = mapping_of([(1.0, 1.0), (2.0, 2.0)], (4, 4))
    mapping[0, 2, 0, 1] = 0
    for dtype in (torch.bfloat16, torch.float64):
        features = torch.ones(1, 2, 2, 2, dtype=dtype)
        sampled = sample_camera_features(features, mapping, (2, 2), (4, 4))
        assert sampled.dtype == dtype and sampled[0, :, 0, 0].tolist() == [1.0, 1.0]
        assert sampled[0, :, 0, 1].tolist() == [0.0, 0.0]


def test_the_crop_grid_keeps_its_dtype_and_orders_x_then_y() -> None:
    grid = crop_grid((4, 8), (1, 1), Crop(top=1, left=2, height=2, width=3), (1, 1), dtype=torch.float64)
    assert grid.dtype == torch.float64 and grid.shape == (1, 2, 3, 2)
    assert grid[0, 0, 0].tolist() == [2 * 2.5 / 8 - 1, 2 * 1.5 / 4 - 1]  # (x, y) of cell (0, 0)
    assert grid[0, 1, 2].tolist() == [2 * 4.5 / 8 - 1, 2 * 2.5 / 4 - 1]


def test_range_view_features_resampled_to_the_crop_repeat_the_border_and_keep_their_dtype() -> None:
    features = torch.ones(1, 1, 2, 2, dtype=torch.float64)  # stride 2: covers 4 x 4 pixels
    out = resample_to_crop(features, (2, 2), Crop(top=0, left=0, height=4, width=4), (1, 1))
    assert out.dtype == torch.float64 and torch.equal(out, torch.ones(1, 1, 4, 4, dtype=torch.float64))
    ramp = torch.arange(4.0).view(1, 1, 1, 4).expand(1, 1, 2, 4).contiguous()
    half = resample_to_crop(ramp, (1, 1), Crop(top=0, left=0, height=2, width=4), (1, 2))
    assert half[0, 0, 0].tolist() == [0.5, 2.5]  # bilinear between the two pixels of each cell


def test_resampling_between_grids_is_identity_nearest_or_bilinear() -> None:
    features = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])
    assert resample_to_size(features, (2, 2)) is features
    nearest = resample_to_size(features, (4, 4), mode="nearest")
    assert nearest[0, 0, 0].tolist() == [1.0, 1.0, 2.0, 2.0] and nearest[0, 0, 3].tolist() == [3.0, 3.0, 4.0, 4.0]
    bilinear = resample_to_size(features, (4, 4))
    assert torch.equal(bilinear, F.interpolate(features, size=(4, 4), mode="bilinear", align_corners=False))
    assert bilinear[0, 0, 0].tolist() == [1.0, 1.25, 1.75, 2.0]  # not align_corners=True's 1, 4/3, 5/3, 2
