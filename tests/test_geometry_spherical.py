"""Spherical projection: hand-checked pixels and equivalence with a plain re-implementation."""

from __future__ import annotations

import numpy as np
import pytest

from pyfu_registry.geometry import (
    SEMANTIC_KITTI_MEANS,
    SEMANTIC_KITTI_STDS,
    normalise_range_image,
    spherical_projection,
)

H, W, UP, DOWN = 64, 2048, 3.0, -25.0


def project(points, remission=None, h=H, w=W):
    return spherical_projection(np.asarray(points, dtype=np.float32), remission, height=h, width=w,
                                fov_up=UP, fov_down=DOWN)


def reference(points: np.ndarray, remission: np.ndarray, h: int, w: int, up: float, down: float):
    """Written from the formulas: per-point pixel, then a loop keeping the closest point per pixel."""
    up_r, down_r = up / 180.0 * np.pi, down / 180.0 * np.pi
    fov = abs(up_r) + abs(down_r)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    r = np.sqrt(x * x + y * y + z * z)  # float32 throughout, like the tool
    col = (0.5 * (-np.arctan2(y, x) / np.pi + 1.0)) * w
    row = (1.0 - (np.arcsin(z / r) + abs(down_r)) / fov) * h
    px = np.minimum(np.maximum(np.floor(col), 0), w - 1).astype(int)
    py = np.minimum(np.maximum(np.floor(row), 0), h - 1).astype(int)
    best: dict[tuple[int, int], int] = {}
    for i in range(len(points)):
        key = (py[i], px[i])
        if key not in best or r[i] < r[best[key]]:
            best[key] = i
    index = np.full((h, w), -1)
    rng = np.full((h, w), -1.0, dtype=np.float32)
    rem = np.full((h, w), -1.0, dtype=np.float32)
    for (yy, xx), i in best.items():
        index[yy, xx] = i
        rng[yy, xx] = r[i]
        rem[yy, xx] = remission[i]
    return px, py, r, index, rng, rem


def test_straight_ahead_lands_in_centre_column():
    p = project([[10.0, 0.0, 0.0]])
    assert p.proj_x[0] == W // 2
    # pitch 0: row = (1 - 25/28) * 64 = 6.857 -> 6
    assert p.proj_y[0] == 6
    assert p.range_image[6, W // 2] == pytest.approx(10.0)
    assert p.index_image[6, W // 2] == 0 and p.mask.sum() == 1


def test_yaw_90_left_and_behind():
    # y > 0 is the left: yaw = -90 deg -> column W/4
    p = project([[0.0, 5.0, 0.0], [0.0, -5.0, 0.0], [-5.0, -1e-3, 0.0]])
    assert p.proj_x[0] == W // 4
    assert p.proj_x[1] == 3 * W // 4
    # straight behind (yaw -> +pi) wraps to the last column
    assert p.proj_x[2] == W - 1


def test_top_fov_edge_is_row_0_and_outside_is_clamped():
    up = np.deg2rad(UP) - 1e-6
    p = project([[np.cos(up) * 20, 0.0, np.sin(up) * 20], [10.0, 0.0, 8.0], [10.0, 0.0, -8.0]])
    assert p.proj_y[0] == 0
    assert p.proj_y[1] == 0          # above the fov: clamped to the top row
    assert p.proj_y[2] == H - 1      # below the fov: clamped to the bottom row


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_closest_point_wins_regardless_of_order(order):
    pts = np.array([[20.0, 0.0, 0.0], [10.0, 0.0, 0.0]], dtype=np.float32)[list(order)]
    rem = np.array([0.2, 0.7], dtype=np.float32)[list(order)]
    p = project(pts, rem)
    near = list(order).index(1)
    y, x = p.proj_y[near], p.proj_x[near]
    assert (p.proj_y[0], p.proj_x[0]) == (p.proj_y[1], p.proj_x[1])
    assert p.index_image[y, x] == near
    assert p.range_image[y, x] == pytest.approx(10.0)
    assert p.remission_image[y, x] == pytest.approx(0.7)
    np.testing.assert_allclose(p.xyz_image[y, x], [10.0, 0.0, 0.0])


def test_point_with_index_zero_is_in_mask():
    # laserscan.py builds its mask with idx > 0 and so drops point 0; ours must not
    p = project([[10.0, 0.0, 0.0]])
    assert p.mask[p.proj_y[0], p.proj_x[0]]


def test_matches_plain_reimplementation_on_random_points():
    rng = np.random.default_rng(0)
    n = 3000
    pts = (rng.normal(size=(n, 3)) * [20, 20, 2]).astype(np.float32)
    rem = rng.random(n).astype(np.float32)
    h, w = 16, 64  # small image so many points share pixels
    p = project(pts, rem, h=h, w=w)
    px, py, r, index, rng_img, rem_img = reference(pts, rem, h, w, UP, DOWN)
    np.testing.assert_array_equal(p.proj_x, px)
    np.testing.assert_array_equal(p.proj_y, py)
    np.testing.assert_array_equal(p.unproj_range, r.astype(np.float32))
    np.testing.assert_array_equal(p.index_image, index)
    np.testing.assert_array_equal(p.range_image, rng_img)
    np.testing.assert_array_equal(p.remission_image, rem_img)
    np.testing.assert_array_equal(p.mask, index >= 0)
    assert p.proj_x.dtype == np.int64 and p.proj_y.dtype == np.int64
    assert p.unproj_range.dtype == np.float32 and p.range_image.dtype == np.float32
    np.testing.assert_array_equal(p.xyz_image[p.mask], pts[index[index >= 0]])
    assert (p.xyz_image[~p.mask] == -1).all()


def test_float32_arithmetic_as_the_reference_tool():
    # A point whose column differs between float32 and float64 arithmetic must follow float32.
    rng = np.random.default_rng(1)
    pts = (rng.normal(size=(200_000, 3)) * 10).astype(np.float32)
    p = project(pts)
    yaw32 = -np.arctan2(pts[:, 1], pts[:, 0])
    col32 = np.floor(0.5 * (yaw32 / np.pi + 1.0) * W)
    np.testing.assert_array_equal(p.proj_x, np.clip(col32, 0, W - 1).astype(np.int64))


def test_origin_point_claims_no_pixel():
    p = project([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    assert p.mask.sum() == 1 and p.index_image.max() == 1


def test_normalise_range_image():
    p = project([[10.0, 2.0, -1.0]], np.array([0.5], dtype=np.float32), h=8, w=16)
    img = normalise_range_image(p, SEMANTIC_KITTI_MEANS, SEMANTIC_KITTI_STDS)
    assert img.shape == (5, 8, 16) and img.dtype == np.float32
    y, x = p.proj_y[0], p.proj_x[0]
    r = np.sqrt(105.0)
    expect = (np.array([r, 10.0, 2.0, -1.0, 0.5]) - SEMANTIC_KITTI_MEANS) / SEMANTIC_KITTI_STDS
    np.testing.assert_allclose(img[:, y, x], expect, rtol=1e-5)
    img[:, y, x] = 0
    assert not img.any()
