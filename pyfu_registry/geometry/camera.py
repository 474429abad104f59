"""Lidar points into the camera image, the overlap crop of the range view, and the projection mapping.

Pixel convention used throughout: a projected position ``(u, v)`` is continuous, pixel ``i``
covers ``[i, i + 1)`` (so ``floor(u)`` is the pixel's column), and a point is in view when its
camera depth is positive and ``0 <= u < W``, ``0 <= v < H``. In ``grid_sample`` terms
(``align_corners=False``: -1 / +1 are the outer edges of pixels 0 / W-1) that is
``u_n = 2 u / W - 1``; see :func:`projection_mapping`.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..errors import DataError
from ..specs import Crop
from .spherical import SphericalProjection


def _apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(matrix @ [p; 1])`` for every point (N x 3 -> N x rows), for a rows x 4 matrix, in float64.

    Written as multiply-adds on contiguous coordinate columns rather than a matrix product on
    purpose: a BLAS product wakes OpenBLAS worker threads whose spinning then slows the next
    torch ops tenfold on small machines, and an N x 4 by 4 x 3 product gains nothing from BLAS.
    Each output is ``((x m0 + y m1) + z m2) + m3`` in that order, whatever the layout.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be N x 3, got shape {points.shape}")
    m = np.asarray(matrix, dtype=np.float64)
    x, y, z = (points[:, i].astype(np.float64) for i in range(3))
    out = np.empty((points.shape[0], m.shape[0]), dtype=np.float64)
    term = np.empty(points.shape[0], dtype=np.float64)
    for row in range(m.shape[0]):
        acc = np.multiply(x, m[row, 0])
        acc += np.multiply(y, m[row, 1], out=term)
        acc += np.multiply(z, m[row, 2], out=term)
        acc += m[row, 3]
        out[:, row] = acc
    return out


def _pixels_from_camera(cam: np.ndarray, image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Divide homogeneous image coordinates (N x 3, third = depth) and test the image bounds."""
    depth = cam[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = cam[:, 0] / depth
        v = cam[:, 1] / depth
    h, w = image_hw
    # Only points in front of the camera (positive depth) can be in view.
    in_view = depth > 0
    in_view &= u >= 0
    in_view &= u < w
    in_view &= v >= 0
    in_view &= v < h
    uv = np.stack([u, v], axis=1)
    uv[~in_view] = np.nan
    return uv, in_view


def project_to_image(
    points: np.ndarray, P: np.ndarray, Tr: np.ndarray, image_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """KITTI: sensor-frame points (N x 3) through ``P @ Tr`` to pixels; returns ``uv`` (N x 2) and ``in_view``.

    The depth tested is the third homogeneous coordinate (depth in the rectified camera of
    ``P``). ``uv`` is NaN for points out of view.
    """
    P = np.asarray(P, dtype=np.float64).reshape(3, 4)
    Tr = np.asarray(Tr, dtype=np.float64)
    if Tr.shape == (3, 4):
        Tr = np.vstack([Tr, [0.0, 0.0, 0.0, 1.0]])
    cam = _apply(P @ Tr, points)
    return _pixels_from_camera(cam, image_hw)


def project_pinhole(
    points: np.ndarray, K: np.ndarray, extrinsic: np.ndarray, image_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Generic pinhole: points (N x 3) through a 4x4 sensor->camera ``extrinsic`` and a 3x3 ``K`` (z forward)."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    extrinsic = np.asarray(extrinsic, dtype=np.float64).reshape(4, 4)
    cam = _apply(K @ extrinsic[:3], points)
    return _pixels_from_camera(cam, image_hw)


def _crop_from_box(rows: np.ndarray, cols: np.ndarray, hw: tuple[int, int], margin: int) -> Crop:
    top = max(int(rows.min()) - margin, 0)
    left = max(int(cols.min()) - margin, 0)
    bottom = min(int(rows.max()) + margin, hw[0] - 1)
    right = min(int(cols.max()) + margin, hw[1] - 1)
    return Crop(top=top, left=left, height=bottom - top + 1, width=right - left + 1)


def overlap_crop(proj: SphericalProjection, in_view: np.ndarray, margin: int = 0) -> Crop:
    """Bounding box (plus ``margin``, clipped) of the range-view pixels of the in-view points."""
    in_view = np.asarray(in_view, dtype=bool).reshape(-1)
    if in_view.shape[0] != proj.num_points:
        raise ValueError(f"in_view has {in_view.shape[0]} entries for {proj.num_points} points")
    if not in_view.any():
        raise DataError("no point of the scan projects into the camera image: no overlap crop")
    return _crop_from_box(proj.proj_y[in_view], proj.proj_x[in_view], (proj.height, proj.width), margin)


def overlap_crop_from_scans(
    scans: Iterable[tuple[SphericalProjection, np.ndarray]], margin: int = 0
) -> Crop:
    """Union of the overlap crops of several scans: one fixed crop for a whole data set."""
    boxes = []
    hw = None
    for proj, in_view in scans:
        if in_view.any():
            c = overlap_crop(proj, in_view, 0)
            boxes.append((c.top, c.left, c.top + c.height - 1, c.left + c.width - 1))
            hw = (proj.height, proj.width)
    if not boxes:
        raise DataError("no point of any scan projects into the camera image: no overlap crop")
    b = np.asarray(boxes)
    return _crop_from_box(np.array([b[:, 0].min(), b[:, 2].max()]), np.array([b[:, 1].min(), b[:, 3].max()]), hw, margin)


def normalise_pixels(uv: np.ndarray, camera_hw: tuple[int, int]) -> np.ndarray:
    """Continuous pixel positions to ``grid_sample`` coordinates (``align_corners=False``): ``2 u / W - 1``."""
    h, w = camera_hw
    uv = np.asarray(uv, dtype=np.float64)  # in float64, whatever the input
    return np.stack([2.0 * uv[..., 0] / w - 1.0, 2.0 * uv[..., 1] / h - 1.0], axis=-1)


def projection_mapping(
    proj: SphericalProjection,
    pixels_uv: np.ndarray,
    in_view: np.ndarray,
    crop: Crop,
    camera_hw: tuple[int, int],
) -> np.ndarray:
    """The stride-(1,1) projection mapping ``3 x Hc x Wc`` float32 over ``crop`` (docs/architecture.md).

    For each range pixel of the crop, the point that won it (``index_image``), if in view, gives
    channels 0, 1 = ``(2 u / W_img - 1, 2 v / H_img - 1)`` — the ``grid_sample``
    (``align_corners=False``) position of its continuous pixel position ``(u, v)``, pixel ``i``
    covering ``[i, i + 1)`` — and channel 2 = 1; other pixels are ``(0, 0, 0)``.
    """
    if not crop.fits((proj.height, proj.width)):
        raise ValueError(f"{crop} does not fit a {proj.height}x{proj.width} range view")
    in_view = np.asarray(in_view, dtype=bool).reshape(-1)
    pixels_uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
    if in_view.shape[0] != proj.num_points or pixels_uv.shape[0] != proj.num_points:
        raise ValueError("pixels_uv and in_view need one entry per point of the projection")
    idx = proj.index_image[crop.top:crop.top + crop.height, crop.left:crop.left + crop.width]
    has_point = idx >= 0
    safe_idx = np.where(has_point, idx, 0)
    valid = has_point & in_view[safe_idx] if proj.num_points else np.zeros_like(has_point)
    out = np.zeros((3, crop.height, crop.width), dtype=np.float32)
    if proj.num_points:
        coords = normalise_pixels(pixels_uv[safe_idx[valid]], camera_hw)
        out[0][valid] = coords[:, 0]
        out[1][valid] = coords[:, 1]
        out[2][valid] = 1.0
    return out
