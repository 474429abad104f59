"""Batched spherical projection in torch (CPU or CUDA), so a GPU run can project on the device.

Same convention, arithmetic order and winner rule as :func:`~.spherical.spherical_projection`
(float32 throughout for float32 points; the closest point wins a pixel; points without a usable
range never claim one), and on CPU the same outputs: there the per-point angles come from the
numpy function, since torch's float32 trigonometry differs from numpy's in the last bit. On a
GPU a point within an ulp of a pixel border may land one pixel over. A scan whose pixel holds an exact range tie
is projected by the numpy reference instead, because only the reference's argsort order defines
that winner; such ties need duplicate points and are rare.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .spherical import _FORWARD_AXES, check_row_elevations, spherical_pixels, spherical_projection


@dataclass(frozen=True, eq=False)
class BatchedProjection:
    """A batch of scans in range view; per-point tensors are padded to ``N`` (``B x N``).

    ``index_image`` holds each pixel's winning point (index within its own scan), -1 where
    empty; ``images`` (range, x, y, z, remission) that point's values, -1 where empty. Padded
    points have column and row 0 and range 0.
    """

    proj_x: torch.Tensor         # (B, N) int64
    proj_y: torch.Tensor         # (B, N) int64
    unproj_range: torch.Tensor   # (B, N) points' dtype
    index_image: torch.Tensor    # (B, H, W) int64
    images: torch.Tensor         # (B, 5, H, W) float32
    mask: torch.Tensor           # (B, H, W) bool


def _pixel_index(coordinate: torch.Tensor, size: int) -> torch.Tensor:
    """Floor, NaN to 0, clamp to ``[0, size - 1]``, as int64 (as the numpy projection does)."""
    coordinate = torch.nan_to_num(torch.floor(coordinate), nan=0.0)
    return coordinate.clamp_(0, size - 1).to(torch.int64)


def _pixels(points: torch.Tensor, height: int, width: int, fov_up: float, fov_down: float,
            forward: str = "+x", row_elevations_deg=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-point (column, row, range), ``B x N`` each.

    On CPU the numpy projection's own function computes them, because torch's float32 atan2,
    asin and sqrt differ from numpy's in the last bit for many points, which moves points near a
    pixel border; on other devices torch computes them in the same operation order.
    """
    batch, n = points.shape[:2]
    if points.device.type == "cpu":
        flat = points[..., :3].reshape(-1, 3).numpy()
        px, py, depth = spherical_pixels(flat, height=height, width=width, fov_up=fov_up, fov_down=fov_down,
                                         forward=forward, row_elevations_deg=row_elevations_deg)
        return (torch.from_numpy(px).view(batch, n), torch.from_numpy(py).view(batch, n),
                torch.from_numpy(depth).view(batch, n))
    fov_up_rad = fov_up / 180.0 * math.pi
    fov_down_rad = fov_down / 180.0 * math.pi
    fov_rad = abs(fov_down_rad) + abs(fov_up_rad)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    depth = torch.sqrt(x * x + y * y + z * z)
    if forward not in _FORWARD_AXES:
        raise ValueError(f"forward must be one of {', '.join(_FORWARD_AXES)}, got {forward!r}")
    (fi, fs), (li, ls) = _FORWARD_AXES[forward]
    ahead, left = points[..., fi] * fs, points[..., li] * ls
    col = (-torch.atan2(left, ahead) / math.pi + 1.0) * 0.5 * width
    pitch = torch.asin(z / depth)
    if row_elevations_deg is not None:
        elevations = torch.as_tensor(check_row_elevations(row_elevations_deg, height), device=points.device)
        borders = -torch.deg2rad(elevations[:-1] + elevations[1:]) / 2.0
        rows = torch.bucketize(-pitch.double(), borders, right=False)
        return _pixel_index(col, width), rows.masked_fill_(torch.isnan(pitch), 0), depth
    row = (1.0 - (pitch + abs(fov_down_rad)) / fov_rad) * height
    return _pixel_index(col, width), _pixel_index(row, height), depth


@torch.no_grad()
def spherical_projection_batched(
    points: torch.Tensor,
    num_points: torch.Tensor | None = None,
    *,
    height: int,
    width: int,
    fov_up: float,
    fov_down: float,
    forward: str = "+x",
    row_elevations_deg=None,
) -> BatchedProjection:
    """Project a batch of scans ``B x N x 4`` (x, y, z, remission; sensor frame) on their device.

    ``num_points`` (``B``) gives each scan's real length; points beyond it are padding and never
    claim a pixel. Fields of view in degrees; ``forward`` and ``row_elevations_deg`` as in
    :func:`~.spherical.spherical_projection`.
    """
    if points.ndim != 3 or points.shape[-1] < 4:
        raise ValueError(f"points must be B x N x 4 (x, y, z, remission), got shape {tuple(points.shape)}")
    if not points.is_floating_point():
        points = points.float()
    batch, n = points.shape[0], points.shape[1]
    device = points.device
    if num_points is None:
        num_points = torch.full((batch,), n, dtype=torch.int64, device=device)
    num_points = num_points.to(device=device, dtype=torch.int64)
    real = torch.arange(n, device=device)[None, :] < num_points[:, None]

    geometry = {"forward": forward, "row_elevations_deg": row_elevations_deg}
    proj_x, proj_y, depth = _pixels(points, height, width, fov_up, fov_down, **geometry)
    proj_x.masked_fill_(~real, 0)
    proj_y.masked_fill_(~real, 0)

    size = height * width
    usable = real & torch.isfinite(depth) & (depth > 0)
    pixel = proj_y * width + proj_x + torch.arange(batch, device=device)[:, None] * size
    closest = torch.full((batch * size,), math.inf, dtype=depth.dtype, device=device)
    closest.scatter_reduce_(0, pixel[usable], depth[usable], reduce="amin", include_self=True)
    is_winner = usable & (depth == closest[pixel])
    batch_of, point_of = torch.nonzero(is_winner, as_tuple=True)
    index_flat = torch.full((batch * size,), -1, dtype=torch.int64, device=device)
    index_flat[pixel[batch_of, point_of]] = point_of
    index_image = index_flat.view(batch, height, width)
    mask = index_image >= 0
    winners_per_scan = torch.bincount(batch_of, minlength=batch)
    tied = (winners_per_scan != mask.flatten(1).sum(1)).nonzero().flatten().tolist()

    # One gather fills all channels: a trailing -1 per scan is what an empty pixel's -1 reads.
    per_point = torch.full((batch, 5, n + 1), -1.0, dtype=torch.float32, device=device)
    per_point[:, 0, :n] = depth
    per_point[:, 1:4, :n] = points[..., :3].transpose(1, 2)
    per_point[:, 4, :n] = points[..., 3]
    gather_at = torch.where(index_image >= 0, index_image, n).view(batch, 1, size).expand(batch, 5, size)
    images = per_point.gather(2, gather_at).view(batch, 5, height, width)
    unproj_range = depth.masked_fill(~real, 0.0)
    for b in tied:
        _reference_into(b, points, int(num_points[b]), (height, width, fov_up, fov_down), geometry,
                        index_image, images, mask)
    return BatchedProjection(proj_x, proj_y, unproj_range, index_image, images, mask)


def _reference_into(b: int, points: torch.Tensor, count: int, view: tuple[int, int, float, float], geometry: dict,
                    index_image: torch.Tensor, images: torch.Tensor, mask: torch.Tensor) -> None:
    """Overwrite scan ``b``'s images with the numpy projection (its argsort settles range ties)."""
    height, width, fov_up, fov_down = view
    scan = points[b, :count].detach().cpu().numpy()
    proj = spherical_projection(scan[:, :3], scan[:, 3], height=height, width=width, fov_up=fov_up,
                                fov_down=fov_down, **geometry)
    index_image[b] = torch.from_numpy(proj.index_image).to(index_image.device)
    images[b] = torch.from_numpy(np.ascontiguousarray(proj.images)).to(images.device)
    mask[b] = torch.from_numpy(proj.mask).to(mask.device)
