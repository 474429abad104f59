"""Move features onto the range-view crop grid: camera features through the projection mapping,
range-view features by bilinear resampling. Used by the fusion modules at every scale.

The projection mapping is a tensor ``B x 3 x Hc x Wc`` over the overlap crop at stride (1, 1):
channels 0 and 1 are the normalised camera coordinates ``(u, v)`` of the pixel's 3D point in
``grid_sample`` convention (``align_corners=False``: -1 and +1 are the image's outer edges),
channel 2 is 1.0 where the pixel has a point that lands in the image and 0.0 elsewhere.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from ..specs import Crop, Size, Stride, output_size

#: How features move between grids: bilinear, or nearest (the authors' two-way FPN and camera lookup).
ResampleMode = Literal["bilinear", "nearest"]


def pool_mapping(mapping: torch.Tensor, stride: Stride) -> torch.Tensor:
    """Pool a stride-(1,1) mapping to ``stride``: mean coordinate of the valid pixels per cell."""
    if tuple(stride) == (1, 1):
        return mapping
    valid = mapping[:, 2:3]
    weighted = torch.cat([mapping[:, :2] * valid, valid], dim=1)
    pooled = F.avg_pool2d(weighted, kernel_size=stride, stride=stride, ceil_mode=True)
    count = pooled[:, 2:3]
    coords = pooled[:, :2] / count.clamp_min(1e-12)
    present = (count > 0).to(mapping.dtype)
    return torch.cat([coords * present, present], dim=1)


def sample_camera_features(features: torch.Tensor, mapping: torch.Tensor, feature_stride: Stride,
                           image_hw: Size, mode: ResampleMode = "bilinear") -> torch.Tensor:
    """Sample camera features of ``feature_stride`` at the mapping's cells; cells without a point are 0.

    The mapping's coordinates are normalised by the camera image (``image_hw``); a stride-``s``
    map of ``n`` cells covers ``n * s`` pixels (``ceil`` sizes: 1248 for a 1241-pixel side at
    stride 8), so they are rescaled to that extent first, and a point at pixel ``u`` reads cell
    ``floor(u / s)``. ``mode="nearest"`` reads that cell's value (the authors' lookup), bilinear
    interpolates between cell centres.
    """
    fh, fw = features.shape[-2:]
    scale = mapping.new_tensor([image_hw[1] / (fw * feature_stride[1]), image_hw[0] / (fh * feature_stride[0])])
    grid = ((mapping[:, :2].permute(0, 2, 3, 1) + 1.0) * scale - 1.0).to(features.dtype)
    sampled = F.grid_sample(features, grid, mode=mode, padding_mode="zeros", align_corners=False)
    return sampled * mapping[:, 2:3].to(sampled.dtype)


def crop_grid(
    feature_hw: tuple[int, int], feature_stride: Stride, crop: Crop, grid_stride: Stride,
    device: torch.device | None = None, dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Sampling grid (``1 x h x w x 2``) of the crop's cells at ``grid_stride`` in a feature map.

    A cell's centre in range-view pixels is ``top + (i + 0.5) * gh``; the feature map of
    stride ``s`` and ``hf`` rows spans ``hf * s`` pixels, so its normalised row is
    ``2 * y / (hf * s) - 1`` (``align_corners=False``). Columns alike.
    """
    out_h, out_w = output_size(crop.size, grid_stride)
    ys = crop.top + (torch.arange(out_h, device=device, dtype=dtype) + 0.5) * grid_stride[0]
    xs = crop.left + (torch.arange(out_w, device=device, dtype=dtype) + 0.5) * grid_stride[1]
    ys = 2.0 * ys / (feature_hw[0] * feature_stride[0]) - 1.0
    xs = 2.0 * xs / (feature_hw[1] * feature_stride[1]) - 1.0
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], dim=-1).unsqueeze(0)


def resample_to_crop(features: torch.Tensor, feature_stride: Stride, crop: Crop, grid_stride: Stride) -> torch.Tensor:
    """Crop range-view features to the overlap and bilinearly resample them to ``grid_stride``."""
    grid = crop_grid(tuple(features.shape[-2:]), feature_stride, crop, grid_stride, features.device, features.dtype)
    grid = grid.expand(features.shape[0], -1, -1, -1)
    return F.grid_sample(features, grid, mode="bilinear", padding_mode="border", align_corners=False)


def resample_to_size(features: torch.Tensor, size: tuple[int, int], mode: ResampleMode = "bilinear") -> torch.Tensor:
    """Resampling between neighbouring grids of the same crop (identity when equal)."""
    if tuple(features.shape[-2:]) == tuple(size):
        return features
    if mode == "nearest":
        return F.interpolate(features, size=size, mode="nearest")
    return F.interpolate(features, size=size, mode="bilinear", align_corners=False)
