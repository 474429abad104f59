"""A forward-looking pinhole camera with KITTI-like calibration, rendering a synthetic scene.

Rays are cast per pixel through the pixel centre ``(j + 0.5, i + 0.5)`` (pixel ``i`` covers
``[i, i + 1)``, the convention of :mod:`pyfu_registry.geometry.camera`), so a lidar point
projected with ``P2 · Tr`` lands on the pixel that shows its surface.
"""

from __future__ import annotations

import numpy as np

from .raycast import Hits, cast
from .scene import MATERIAL_LABELS, MATERIALS, Scene

#: KITTI odometry (sequence 00-like) camera 2 intrinsics for a 376 × 1241 image.
KITTI_HW = (376, 1241)
KITTI_FOCAL = 718.856
KITTI_CENTRE = (607.1928, 185.2157)
KITTI_BASELINE_M = 0.06   # camera 2 sits 6 cm to the left of camera 0 (rectified)

_SUN = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])
_TEXTURES = np.array([m.texture for m in MATERIALS.values()])


def kitti_like_calibration(image_hw: tuple[int, int]) -> dict[str, np.ndarray]:
    """``P0..P3`` (3 × 4) and ``Tr`` (4 × 4, velodyne -> camera 0) for an image of ``image_hw``.

    Intrinsics are KITTI's scaled to the image size, so the field of view (about 82° × 28°)
    stays KITTI's at any resolution. ``Tr`` turns the lidar frame (x forward, y left, z up) into
    the camera frame (x right, y down, z forward) with KITTI's small offsets.
    """
    sy, sx = image_hw[0] / KITTI_HW[0], image_hw[1] / KITTI_HW[1]
    fx, fy = KITTI_FOCAL * sx, KITTI_FOCAL * sy
    cx, cy = KITTI_CENTRE[0] * sx, KITTI_CENTRE[1] * sy
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    mats = {}
    for i, offset in enumerate((0.0, -0.54, KITTI_BASELINE_M, -0.47)):
        P = np.zeros((3, 4))
        P[:, :3] = K
        P[0, 3] = fx * offset
        mats[f"P{i}"] = P
    Tr = np.eye(4)
    Tr[:3, :3] = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
    Tr[:3, 3] = [-0.004, -0.076, -0.272]
    mats["Tr"] = Tr
    return mats


def pixel_rays(P: np.ndarray, Tr: np.ndarray, image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre (3,) and unit ray directions (H·W × 3, row-major) in the lidar frame."""
    M = P @ Tr
    A_inv = np.linalg.inv(M[:, :3])
    centre = -A_inv @ M[:, 3]
    v, u = np.meshgrid(np.arange(image_hw[0]) + 0.5, np.arange(image_hw[1]) + 0.5, indexing="ij")
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    dirs = pix @ A_inv.T
    return centre, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def _hash_noise(points: np.ndarray, scale: float) -> np.ndarray:
    q = np.floor(points / scale)
    return np.modf(np.abs(np.sin(q @ np.array([12.9898, 78.233, 37.719])) * 43758.5453))[0]


def _texture(hits: Hits, points: np.ndarray) -> np.ndarray:
    """Multiplicative brightness per hit from its material's procedural texture."""
    out = np.ones(len(points))
    tex = np.where(hits.material >= 0, _TEXTURES[np.clip(hits.material, 0, None)], "")
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    noise = _hash_noise(points, 0.05)
    out *= 0.92 + 0.16 * noise
    leaves = tex == "leaves"
    out[leaves] *= 0.65 + 0.7 * _hash_noise(points[leaves], 0.15)
    road = (tex == "road") & (np.abs(y) < 0.08) & (np.mod(x, 6.0) < 3.0)
    out[road] = 3.0
    parking = (tex == "parking") & (np.mod(x, 2.6) < 0.12)
    out[parking] = 2.6
    paving = (tex == "paving") & ((np.mod(x, 0.6) < 0.04) | (np.mod(y, 0.6) < 0.04))
    out[paving] *= 0.75
    facade = tex == "facade"
    along = x + y  # facades are axis-aligned: along a facade only one of x, y varies
    window = facade & (np.mod(along, 3.0) > 1.0) & (np.mod(z, 3.0) > 1.0) & (z > 1.0)
    out[window] *= 0.35
    stripes = (tex == "stripes") & (np.mod(x + y, 0.3) < 0.1)
    out[stripes] *= 0.6
    return out


def render(scene: Scene, lidar_origin_world: np.ndarray, calib: dict[str, np.ndarray],
           image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Render camera 2 for a lidar at ``lidar_origin_world`` (axes = world axes).

    Returns the RGB image (H × W × 3 uint8) and the raw SemanticKITTI label per pixel
    (H × W uint16, 0 for sky).
    """
    centre, dirs = pixel_rays(calib["P2"], calib["Tr"], image_hw)
    origin = np.asarray(lidar_origin_world, dtype=np.float64) + centre
    forward = np.linalg.inv(calib["Tr"])[:3, 2]
    hits = cast(scene, origin, dirs, max_range=150.0, forward=forward, normals=True)
    hit = hits.hit
    t = np.where(hit, hits.t, 0.0)
    points = origin + dirs * t[:, None]
    shade = 0.45 + 0.55 * np.clip(hits.normal @ _SUN, 0.0, 1.0)
    colour = hits.colour * (shade * _texture(hits, points))[:, None]
    horizon = np.array([0.72, 0.80, 0.90])
    sky = horizon + np.clip(dirs[:, 2:3], 0, 1) * (np.array([0.30, 0.50, 0.85]) - horizon) * 3.0
    fog = (1.0 - np.exp(-t / 220.0))[:, None]
    colour = np.where(hit[:, None], colour * (1 - fog) + horizon * fog, sky)
    rgb = (np.clip(colour, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).reshape(*image_hw, 3)
    labels = np.where(hit, MATERIAL_LABELS[np.clip(hits.material, 0, None)], 0).astype(np.uint16)
    return rgb, labels.reshape(image_hw)
