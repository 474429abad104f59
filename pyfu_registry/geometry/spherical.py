"""Spherical (range-view) projection of a lidar scan, in the SemanticKITTI / RangeNet++ convention.

Per point: ``yaw = -atan2(y, x)``, ``pitch = asin(z / r)``, column ``0.5 (yaw/pi + 1) W``, row
``(1 - (pitch + |fov_down|) / fov) H``, floored and clamped to the image. Points are written in
order of decreasing range so the closest point of a pixel wins it. Arithmetic runs in the
points' own float dtype (float32 for ``.bin`` scans), as the reference tool does, so that
pixel assignments agree bit for bit near pixel borders.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: RangeNet++ normalisation constants for SemanticKITTI, channels (range, x, y, z, remission).
SEMANTIC_KITTI_MEANS: tuple[float, ...] = (12.12, 10.88, 0.23, -1.04, 0.21)
SEMANTIC_KITTI_STDS: tuple[float, ...] = (12.32, 11.47, 6.91, 0.86, 0.16)

#: HDL-64E range view used for SemanticKITTI.
HDL64_HEIGHT, HDL64_WIDTH, HDL64_FOV_UP, HDL64_FOV_DOWN = 64, 2048, 3.0, -25.0


@dataclass(frozen=True, eq=False)
class SphericalProjection:
    """A scan in range view: per-point pixel and range (input order) and the per-pixel images.

    ``index_image`` holds the index (input order) of the point that won each pixel, -1 where
    empty; ``range_image`` / ``remission_image`` / ``xyz_image`` hold that point's values, -1
    where empty; ``mask`` is ``index_image >= 0``.
    """

    proj_x: np.ndarray           # (N,) int64 column of each point
    proj_y: np.ndarray           # (N,) int64 row of each point
    unproj_range: np.ndarray     # (N,) float32 range of each point
    range_image: np.ndarray      # (H, W) float32
    index_image: np.ndarray      # (H, W) int64
    xyz_image: np.ndarray        # (H, W, 3) float32
    remission_image: np.ndarray  # (H, W) float32
    mask: np.ndarray             # (H, W) bool

    @property
    def height(self) -> int:
        return int(self.range_image.shape[0])

    @property
    def width(self) -> int:
        return int(self.range_image.shape[1])

    @property
    def num_points(self) -> int:
        return int(self.proj_x.shape[0])


def _as_float_points(points: np.ndarray) -> np.ndarray:
    """Keep float32/float64 as given (the reference computes in the input dtype); others -> float32."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be N x 3 (or N x >=3), got shape {points.shape}")
    points = points[:, :3]
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float32)
    return points


def spherical_pixels(
    points: np.ndarray, *, height: int, width: int, fov_up: float, fov_down: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-point (column, row, range) of the spherical projection, without building images."""
    points = _as_float_points(points)
    # The angles below are Python floats, so numpy keeps the points' dtype throughout
    # (float32 for float32 scans) exactly as RangeNet++'s laserscan.py does.
    fov_up_rad = fov_up / 180.0 * np.pi
    fov_down_rad = fov_down / 180.0 * np.pi
    fov_rad = abs(fov_down_rad) + abs(fov_up_rad)

    depth = np.linalg.norm(points, 2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        yaw = -np.arctan2(points[:, 1], points[:, 0])
        pitch = np.arcsin(points[:, 2] / depth)
    col = 0.5 * (yaw / np.pi + 1.0) * width
    row = (1.0 - (pitch + abs(fov_down_rad)) / fov_rad) * height
    # A point at the origin has no direction (NaN pitch); park it at pixel (0, 0) instead of
    # letting a NaN-to-int cast produce an arbitrary index. It is never written to the images.
    col = np.nan_to_num(np.floor(col), nan=0.0)
    row = np.nan_to_num(np.floor(row), nan=0.0)
    proj_x = np.clip(col, 0, width - 1).astype(np.int64)
    proj_y = np.clip(row, 0, height - 1).astype(np.int64)
    return proj_x, proj_y, depth


def spherical_projection(
    points: np.ndarray,
    remission: np.ndarray | None = None,
    *,
    height: int,
    width: int,
    fov_up: float,
    fov_down: float,
) -> SphericalProjection:
    """Project ``points`` (N x 3, sensor frame) to an ``height x width`` range view (fov in degrees)."""
    points = _as_float_points(points)
    n = points.shape[0]
    if remission is None:
        remission = np.zeros(n, dtype=np.float32)
    remission = np.asarray(remission).reshape(-1)
    if remission.shape[0] != n:
        raise ValueError(f"remission has {remission.shape[0]} values for {n} points")

    proj_x, proj_y, depth = spherical_pixels(points, height=height, width=width, fov_up=fov_up, fov_down=fov_down)

    # Decreasing range, with the reference's own argsort so ties resolve the same way; with
    # repeated indices numpy's assignment keeps the last value, i.e. the closest point.
    order = np.argsort(depth)[::-1]
    # Points without a usable direction (zero or non-finite range) never claim a pixel.
    order = order[np.isfinite(depth[order]) & (depth[order] > 0)]
    index_image = np.full((height, width), -1, dtype=np.int64)
    index_image[proj_y[order], proj_x[order]] = order

    # Every other image is read through the winner index, so all of them agree on the winner.
    mask = index_image >= 0
    winners = index_image[mask]
    range_image = np.full((height, width), -1, dtype=np.float32)
    range_image[mask] = depth[winners]
    xyz_image = np.full((height, width, 3), -1, dtype=np.float32)
    xyz_image[mask] = points[winners]
    remission_image = np.full((height, width), -1, dtype=np.float32)
    remission_image[mask] = remission[winners]

    return SphericalProjection(
        proj_x=proj_x,
        proj_y=proj_y,
        unproj_range=depth.astype(np.float32),
        range_image=range_image,
        index_image=index_image,
        xyz_image=xyz_image,
        remission_image=remission_image,
        mask=mask,
    )


def normalise_range_image(
    proj: SphericalProjection,
    means: Sequence[float] = SEMANTIC_KITTI_MEANS,
    stds: Sequence[float] = SEMANTIC_KITTI_STDS,
) -> np.ndarray:
    """The network input ``5 x H x W`` float32: (range, x, y, z, remission) as ``(v - mean) / std``, 0 where empty."""
    means_arr = np.asarray(means, dtype=np.float32).reshape(5, 1, 1)
    stds_arr = np.asarray(stds, dtype=np.float32).reshape(5, 1, 1)
    stacked = np.concatenate(
        [proj.range_image[None], np.moveaxis(proj.xyz_image, -1, 0), proj.remission_image[None]], axis=0
    ).astype(np.float32, copy=False)
    out = (stacked - means_arr) / stds_arr
    # Empty pixels carry -1 placeholders; after normalisation they must read as exactly 0.
    out *= proj.mask[None].astype(np.float32)
    return out
