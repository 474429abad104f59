"""Spherical (range-view) projection of a lidar scan, in the SemanticKITTI / RangeNet++ convention.

Per point: ``yaw = -atan2(y, x)``, ``pitch = asin(z / r)``, column ``0.5 (yaw/pi + 1) W``, row
``(1 - (pitch + |fov_down|) / fov) H``, floored and clamped to the image. Points are written in
order of decreasing range so the closest point of a pixel wins it. Arithmetic runs in the
points' own float dtype (float32 for ``.bin`` scans), as the reference tool does, so that
pixel assignments agree bit for bit near pixel borders.

Two options leave that default untouched: ``forward`` names the sensor axis that is yaw 0 (the
centre column; yaw grows clockwise seen from above, towards the sensor's right), for sensors
whose frame is not x-forward (PandaSet's Pandar64: ``"-y"``, see
:mod:`.pandaset_geometry`); ``row_elevations_deg`` (one elevation per row, top row first) maps
each point to the row of the nearest beam elevation instead of the uniform pitch, so a lidar
with unevenly spaced beams fills one row per laser.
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
    empty; ``images`` holds that point's (range, x, y, z, remission) channel-first, -1 where
    empty — the network input's channel order, so normalisation needs no stacking;
    ``range_image`` / ``xyz_image`` / ``remission_image`` are views of it; ``mask`` is
    ``index_image >= 0``.
    """

    proj_x: np.ndarray           # (N,) int64 column of each point
    proj_y: np.ndarray           # (N,) int64 row of each point
    unproj_range: np.ndarray     # (N,) float32 range of each point
    index_image: np.ndarray      # (H, W) int64
    images: np.ndarray           # (5, H, W) float32: range, x, y, z, remission
    mask: np.ndarray             # (H, W) bool

    @property
    def range_image(self) -> np.ndarray:
        """(H, W) float32 range of each pixel's point, -1 where empty."""
        return self.images[0]

    @property
    def xyz_image(self) -> np.ndarray:
        """(H, W, 3) float32 view: x, y, z of each pixel's point, -1 where empty."""
        return np.moveaxis(self.images[1:4], 0, -1)

    @property
    def remission_image(self) -> np.ndarray:
        """(H, W) float32 remission of each pixel's point, -1 where empty."""
        return self.images[4]

    @property
    def height(self) -> int:
        return int(self.index_image.shape[0])

    @property
    def width(self) -> int:
        return int(self.index_image.shape[1])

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


def _range(points: np.ndarray) -> np.ndarray:
    """Per-point Euclidean range, bit-identical to ``np.linalg.norm(points, 2, axis=1)`` (the same
    ``(x*x + y*y) + z*z`` sum in the points' dtype) without its slow reduction over a 3-long axis."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    depth = x * x
    depth += y * y
    depth += z * z
    return np.sqrt(depth, out=depth)


#: Sensor axis at yaw 0 -> (index, sign) of the forward and the left coordinate (z up).
_FORWARD_AXES: dict[str, tuple[tuple[int, float], tuple[int, float]]] = {
    "+x": ((0, 1.0), (1, 1.0)), "-x": ((0, -1.0), (1, -1.0)),
    "+y": ((1, 1.0), (0, -1.0)), "-y": ((1, -1.0), (0, 1.0)),
}
FORWARD_AXES: tuple[str, ...] = tuple(_FORWARD_AXES)


def forward_left(points: np.ndarray, forward: str = "+x") -> tuple[np.ndarray, np.ndarray]:
    """The points' forward and left coordinates for a sensor whose yaw-0 axis is ``forward``
    (an exact sign and swap of x, y: no rounding)."""
    if forward not in _FORWARD_AXES:
        raise ValueError(f"forward must be one of {', '.join(FORWARD_AXES)}, got {forward!r}")
    (fi, fs), (li, ls) = _FORWARD_AXES[forward]
    ahead = points[:, fi] if fs > 0 else -points[:, fi]
    left = points[:, li] if ls > 0 else -points[:, li]
    return ahead, left


def lateral_axis(forward: str = "+x") -> int:
    """Index (0 = x, 1 = y) of the sensor axis across the yaw-0 direction (what a left-right mirror negates)."""
    if forward not in _FORWARD_AXES:
        raise ValueError(f"forward must be one of {', '.join(FORWARD_AXES)}, got {forward!r}")
    return _FORWARD_AXES[forward][1][0]


def check_row_elevations(row_elevations_deg: Sequence[float], height: int) -> np.ndarray:
    """The per-row beam elevations as float64, checked: one per row, strictly decreasing, finite."""
    elevations = np.asarray(row_elevations_deg, dtype=np.float64).reshape(-1)
    if elevations.shape[0] != height:
        raise ValueError(f"row_elevations_deg has {elevations.shape[0]} values for {height} rows")
    if not np.all(np.isfinite(elevations)) or not np.all(np.diff(elevations) < 0):
        raise ValueError("row_elevations_deg must be finite and strictly decreasing (top row first)")
    return elevations


def beam_rows(pitch_rad: np.ndarray, row_elevations_deg: Sequence[float]) -> np.ndarray:
    """Row of the nearest beam elevation for each pitch (radians); NaN goes to row 0."""
    elevations = np.deg2rad(np.asarray(row_elevations_deg, dtype=np.float64))
    # Borders half way between neighbouring beams; a point's row counts the borders above it.
    borders = -(elevations[:-1] + elevations[1:]) / 2.0
    pitch = np.asarray(pitch_rad, dtype=np.float64)
    rows = np.searchsorted(borders, -pitch, side="left").astype(np.int64)
    rows[np.isnan(pitch)] = 0
    return rows


def spherical_pixels(
    points: np.ndarray, *, height: int, width: int, fov_up: float, fov_down: float,
    forward: str = "+x", row_elevations_deg: Sequence[float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-point (column, row, range) of the spherical projection, without building images.

    A NaN column or row is replaced by 0 before clamping. A point at the origin has
    ``yaw = -atan2(0, 0) = 0`` and a NaN pitch, so it parks at row 0, column ``W / 2``;
    it never claims a pixel (see :func:`spherical_projection`). ``forward`` and
    ``row_elevations_deg``: see the module docstring (``fov_up`` / ``fov_down`` are then unused
    for rows).
    """
    points = _as_float_points(points)
    if forward != "+x" or row_elevations_deg is not None:
        return _pixels_with_geometry(points, height, width, forward, row_elevations_deg,
                                     fov_up=fov_up, fov_down=fov_down)
    # The angles below are Python floats, so numpy keeps the points' dtype throughout
    # (float32 for float32 scans) exactly as RangeNet++'s laserscan.py does; the in-place
    # steps keep its operation order, so every rounding is the same.
    fov_up_rad = fov_up / 180.0 * np.pi
    fov_down_rad = fov_down / 180.0 * np.pi
    fov_rad = abs(fov_down_rad) + abs(fov_up_rad)

    depth = _range(points)
    with np.errstate(invalid="ignore", divide="ignore"):
        col = np.arctan2(points[:, 1], points[:, 0])
        np.negative(col, out=col)                # yaw = -atan2(y, x)
        col /= np.pi
        col += 1.0
        col *= 0.5
        col *= width                             # 0.5 (yaw / pi + 1) W
        row = np.divide(points[:, 2], depth)
        np.arcsin(row, out=row)                  # pitch = asin(z / r)
        row += abs(fov_down_rad)
        row /= fov_rad
        np.subtract(1.0, row, out=row)
        row *= height                            # (1 - (pitch + |fov_down|) / fov) H
    proj_x = _pixel_index(col, width)
    proj_y = _pixel_index(row, height)
    return proj_x, proj_y, depth


def _pixels_with_geometry(points: np.ndarray, height: int, width: int, forward: str,
                          row_elevations_deg: Sequence[float] | None, *, fov_up: float, fov_down: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`spherical_pixels` for another yaw-0 axis and / or per-beam rows."""
    ahead, left = forward_left(points, forward)
    depth = _range(points)
    with np.errstate(invalid="ignore", divide="ignore"):
        col = np.arctan2(left, ahead)
        np.negative(col, out=col)
        col /= np.pi
        col += 1.0
        col *= 0.5
        col *= width
        pitch = np.arcsin(np.divide(points[:, 2], depth))
    if row_elevations_deg is None:
        fov_rad = abs(fov_down / 180.0 * np.pi) + abs(fov_up / 180.0 * np.pi)
        with np.errstate(invalid="ignore"):
            row = (1.0 - (pitch + abs(fov_down / 180.0 * np.pi)) / fov_rad) * height
        proj_y = _pixel_index(row, height)
    else:
        proj_y = beam_rows(pitch, check_row_elevations(row_elevations_deg, height))
    return _pixel_index(col, width), proj_y, depth


def _pixel_index(coordinate: np.ndarray, size: int) -> np.ndarray:
    """Floor, NaN to 0, clamp to ``[0, size - 1]``, as int64 (``coordinate`` is overwritten)."""
    np.floor(coordinate, out=coordinate)
    # A NaN (no direction) must not reach the int cast, which would give an arbitrary index.
    np.nan_to_num(coordinate, copy=False, nan=0.0)
    np.clip(coordinate, 0, size - 1, out=coordinate)
    return coordinate.astype(np.int64)


def _claims_pixel(depth: np.ndarray) -> np.ndarray | None:
    """Which points may win a pixel (finite, positive range), or None when all of them may."""
    usable = np.isfinite(depth)
    usable &= depth > 0
    return None if usable.all() else usable


def _winners_by_argsort(depth: np.ndarray, pixel: np.ndarray, usable: np.ndarray | None, size: int) -> np.ndarray:
    """The reference's winner selection (RangeNet++): write points in order of decreasing range
    (numpy's default argsort, so ties resolve as there) and let the last write of a pixel win."""
    order = np.argsort(depth)[::-1]
    if usable is not None:
        order = order[usable[order]]
    index_flat = np.full(size, -1, dtype=np.int64)
    index_flat[pixel[order]] = order
    return index_flat


def _winners_by_minimum(depth: np.ndarray, pixel: np.ndarray, usable: np.ndarray | None, size: int) -> np.ndarray | None:
    """Winner of each pixel in O(N): the per-pixel minimum range, then the point that has it.

    Returns None when some pixel's minimum is shared by several points (an exact tie), whose
    winner only the reference's argsort order defines.
    """
    if usable is not None:
        depth_usable, pixel_usable = depth[usable], pixel[usable]
    else:
        depth_usable, pixel_usable = depth, pixel
    closest = np.full(size, np.inf, dtype=depth.dtype)
    np.minimum.at(closest, pixel_usable, depth_usable)
    is_winner = depth == closest[pixel]
    if usable is not None:
        is_winner &= usable  # an infinite range equals the inf of an empty pixel
    winners = np.flatnonzero(is_winner)
    index_flat = np.full(size, -1, dtype=np.int64)
    index_flat[pixel[winners]] = winners
    if np.count_nonzero(index_flat >= 0) != winners.shape[0]:
        return None
    return index_flat


def spherical_projection(
    points: np.ndarray,
    remission: np.ndarray | None = None,
    *,
    height: int,
    width: int,
    fov_up: float,
    fov_down: float,
    winner_selection: str = "minimum",
    forward: str = "+x",
    row_elevations_deg: Sequence[float] | None = None,
) -> SphericalProjection:
    """Project ``points`` (N x 3, sensor frame) to an ``height x width`` range view (fov in degrees).

    The closest point of a pixel wins it; points without a usable range (zero or non-finite)
    never claim a pixel. ``winner_selection`` ``"minimum"`` (default) finds winners by a
    per-pixel minimum in O(N) and falls back to the reference's argsort for a scan with an exact
    range tie inside a pixel, so its output always equals ``"argsort"``, the RangeNet++ algorithm
    (argsort by range, then scatter), kept as the agreement oracle. ``forward`` and
    ``row_elevations_deg``: see the module docstring.
    """
    if winner_selection not in ("minimum", "argsort"):
        raise ValueError(f"winner_selection must be 'minimum' or 'argsort', got {winner_selection!r}")
    points = _as_float_points(points)
    n = points.shape[0]
    if remission is None:
        remission = np.zeros(n, dtype=np.float32)
    remission = np.asarray(remission).reshape(-1)
    if remission.shape[0] != n:
        raise ValueError(f"remission has {remission.shape[0]} values for {n} points")

    default_geometry = forward == "+x" and row_elevations_deg is None
    if winner_selection == "argsort" and default_geometry:
        proj_x, proj_y, depth = _reference_pixels(points, height, width, fov_up, fov_down)
    else:
        proj_x, proj_y, depth = spherical_pixels(points, height=height, width=width, fov_up=fov_up,
                                                 fov_down=fov_down, forward=forward,
                                                 row_elevations_deg=row_elevations_deg)
    pixel = proj_y * width + proj_x
    usable = _claims_pixel(depth)
    size = height * width
    index_flat = None
    if winner_selection == "minimum":
        index_flat = _winners_by_minimum(depth, pixel, usable, size)
    if index_flat is None:
        index_flat = _winners_by_argsort(depth, pixel, usable, size)

    # Every image is read through the winner index, so all of them agree on the winner. One
    # gather fills all five channels: the per-point values get a trailing -1 column, which
    # is exactly what an empty pixel's index -1 reads.
    mask_flat = index_flat >= 0
    per_point = np.empty((5, n + 1), dtype=np.float32)
    per_point[:, n] = -1.0
    per_point[0, :n] = depth
    per_point[1:4, :n] = points.T
    per_point[4, :n] = remission
    images = per_point.take(index_flat, axis=1)

    return SphericalProjection(
        proj_x=proj_x,
        proj_y=proj_y,
        unproj_range=depth.astype(np.float32, copy=False),
        index_image=index_flat.reshape(height, width),
        images=images.reshape(5, height, width),
        mask=mask_flat.reshape(height, width),
    )


def _reference_pixels(points: np.ndarray, height: int, width: int, fov_up: float, fov_down: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-point pixels written as RangeNet++'s laserscan.py writes them (the oracle's half)."""
    fov_up_rad = fov_up / 180.0 * np.pi
    fov_down_rad = fov_down / 180.0 * np.pi
    fov_rad = abs(fov_down_rad) + abs(fov_up_rad)
    depth = np.linalg.norm(points, 2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        yaw = -np.arctan2(points[:, 1], points[:, 0])
        pitch = np.arcsin(points[:, 2] / depth)
    col = 0.5 * (yaw / np.pi + 1.0) * width
    row = (1.0 - (pitch + abs(fov_down_rad)) / fov_rad) * height
    col = np.nan_to_num(np.floor(col), nan=0.0)
    row = np.nan_to_num(np.floor(row), nan=0.0)
    return (np.clip(col, 0, width - 1).astype(np.int64), np.clip(row, 0, height - 1).astype(np.int64), depth)


def normalise_range_image(
    proj: SphericalProjection,
    means: Sequence[float] = SEMANTIC_KITTI_MEANS,
    stds: Sequence[float] = SEMANTIC_KITTI_STDS,
) -> np.ndarray:
    """The network input ``5 x H x W`` float32: (range, x, y, z, remission) as ``(v - mean) / std``, 0 where empty."""
    means_arr = np.asarray(means, dtype=np.float32).reshape(5, 1, 1)
    stds_arr = np.asarray(stds, dtype=np.float32).reshape(5, 1, 1)
    out = proj.images - means_arr
    out /= stds_arr
    # Empty pixels carry -1 placeholders; after normalisation they must read as exactly 0.
    out *= proj.mask
    return out
