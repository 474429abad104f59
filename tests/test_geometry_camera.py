"""Camera projection, overlap crop, projection mapping (and its grid_sample convention), PandaSet poses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pyfu_registry.errors import DataError
from pyfu_registry.geometry import (
    overlap_crop,
    overlap_crop_from_scans,
    pool_mapping,
    pose_to_matrix,
    project_pinhole,
    project_to_image,
    projection_mapping,
    quaternion_to_rotation,
    sample_camera_features,
    sensor_to_camera_pixels,
    spherical_projection,
    world_to_camera_pixels,
    world_to_sensor,
)
from pyfu_registry.specs import Crop

IMG_HW = (100, 200)
K = np.array([[100.0, 0.0, 100.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
# lidar (x fwd, y left, z up) -> camera (x right, y down, z fwd)
VELO_TO_CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])
P = np.hstack([K, np.zeros((3, 1))])


def test_kitti_projection_hand_checked():
    pts = np.array([[10.0, 0.0, 0.0],    # straight ahead: principal point
                    [10.0, -2.0, 1.0],   # right and up
                    [-10.0, 0.0, 0.0],   # behind the camera
                    [10.0, 20.0, 0.0]])  # far left, outside the image
    uv, in_view = project_to_image(pts, P, VELO_TO_CAM, IMG_HW)
    np.testing.assert_allclose(uv[0], [100.0, 50.0])
    np.testing.assert_allclose(uv[1], [120.0, 40.0])
    assert in_view.tolist() == [True, True, False, False]
    assert np.isnan(uv[2]).all()
    uv2, in_view2 = project_pinhole(pts, K, VELO_TO_CAM, IMG_HW)
    np.testing.assert_allclose(uv2[:2], uv[:2])
    assert (in_view2 == in_view).all()


def test_image_bounds_are_half_open():
    # u = 0 is inside, u = W is outside
    pts = np.array([[10.0, 10.0, 0.0], [10.0, -10.0, 0.0]])
    uv, in_view = project_to_image(pts, P, VELO_TO_CAM, IMG_HW)
    assert in_view.tolist() == [True, False]
    assert uv[0, 0] == pytest.approx(0.0)


def scene():
    rng = np.random.default_rng(3)
    n = 4000
    yaw = rng.uniform(-np.pi, np.pi, n)
    pitch = rng.uniform(np.deg2rad(-24), np.deg2rad(2), n)
    r = rng.uniform(3, 40, n)
    pts = np.stack([r * np.cos(pitch) * np.cos(yaw), r * np.cos(pitch) * np.sin(yaw), r * np.sin(pitch)], 1)
    pts = pts.astype(np.float32)
    proj = spherical_projection(pts, height=32, width=256, fov_up=3.0, fov_down=-25.0)
    uv, in_view = project_to_image(pts, P, VELO_TO_CAM, IMG_HW)
    return pts, proj, uv, in_view


def test_overlap_crop_is_bounding_box_of_in_view_points():
    _, proj, _, in_view = scene()
    crop = overlap_crop(proj, in_view)
    rows, cols = proj.proj_y[in_view], proj.proj_x[in_view]
    assert crop == Crop(int(rows.min()), int(cols.min()), int(np.ptp(rows)) + 1, int(np.ptp(cols)) + 1)
    # the camera looks forward: the crop is centred on column W/2
    assert abs(crop.left + crop.width / 2 - 128) <= 2
    wider = overlap_crop(proj, in_view, margin=2)
    assert (wider.top, wider.left) == (max(crop.top - 2, 0), crop.left - 2)
    both = overlap_crop_from_scans([(proj, in_view), (proj, in_view)])
    assert both == crop
    with pytest.raises(DataError):
        overlap_crop(proj, np.zeros_like(in_view))


def test_projection_mapping_contract():
    pts, proj, uv, in_view = scene()
    crop = overlap_crop(proj, in_view, margin=1)
    m = projection_mapping(proj, uv, in_view, crop, IMG_HW)
    assert m.shape == (3, crop.height, crop.width) and m.dtype == np.float32
    idx = proj.index_image[crop.top:crop.top + crop.height, crop.left:crop.left + crop.width]
    valid = m[2] == 1
    assert set(np.unique(m[2]).tolist()) <= {0.0, 1.0}
    assert (m[:2][:, ~valid] == 0).all()
    assert valid.sum() > 50
    # every valid cell is the pixel's winning point, in view, with u_n = 2u/W - 1
    winners = idx[valid]
    assert in_view[winners].all()
    np.testing.assert_allclose(m[0][valid], 2 * uv[winners, 0] / IMG_HW[1] - 1, atol=1e-6)
    np.testing.assert_allclose(m[1][valid], 2 * uv[winners, 1] / IMG_HW[0] - 1, atol=1e-6)
    # and every pixel whose winner is in view is valid
    assert (valid == ((idx >= 0) & in_view[np.maximum(idx, 0)])).all()
    assert (np.abs(m[:2]) <= 1).all()


def test_point_behind_camera_has_no_mapping():
    pts = np.array([[-10.0, 0.0, 0.0], [10.0, 0.0, 0.0]], dtype=np.float32)
    proj = spherical_projection(pts, height=8, width=16, fov_up=3.0, fov_down=-25.0)
    uv, in_view = project_to_image(pts, P, VELO_TO_CAM, IMG_HW)
    m = projection_mapping(proj, uv, in_view, Crop(0, 0, 8, 16), IMG_HW)
    assert m[2].sum() == 1
    assert m[2, proj.proj_y[1], proj.proj_x[1]] == 1
    assert m[2, proj.proj_y[0], proj.proj_x[0]] == 0


@pytest.mark.parametrize("u", [0.5, 37.5, 120.25, 199.5])
def test_sampling_convention_with_column_image(u):
    # image whose value is its column index; pixel i covers [i, i+1), so its centre is i + 0.5
    img = torch.arange(IMG_HW[1], dtype=torch.float32).expand(1, 1, *IMG_HW).contiguous()
    # build a point that projects to column u, row 30.5, through the real pipeline
    x = 10.0
    pts = np.array([[x, -(u - 100.0) * x / 100.0, -(30.5 - 50.0) * x / 100.0]], dtype=np.float64)
    uv, in_view = project_to_image(pts, P, VELO_TO_CAM, IMG_HW)
    np.testing.assert_allclose(uv[0], [u, 30.5], atol=1e-9)
    proj = spherical_projection(pts.astype(np.float32), height=8, width=16, fov_up=3.0, fov_down=-25.0)
    m = torch.from_numpy(projection_mapping(proj, uv, in_view, Crop(0, 0, 8, 16), IMG_HW))[None]
    out = sample_camera_features(img, m, (1, 1), IMG_HW)
    y, c = proj.proj_y[0], proj.proj_x[0]
    # bilinear between centres: the value at continuous position u is u - 0.5 (clamped at the edges
    # only by zero padding, which the interior positions tested here never reach)
    assert out[0, 0, y, c].item() == pytest.approx(u - 0.5, abs=1e-4)
    assert m[0, 2].sum() == 1 and (out[0, 0][m[0, 2] == 0] == 0).all()
    pooled = pool_mapping(m, (2, 4))
    assert pooled[0, 2].sum() == 1


def test_quaternion_and_pandaset_poses():
    # 90 deg about z: x -> y
    q = {"w": np.cos(np.pi / 4), "x": 0.0, "y": 0.0, "z": np.sin(np.pi / 4)}
    np.testing.assert_allclose(quaternion_to_rotation(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    lidar_pose = {"position": {"x": 10.0, "y": 5.0, "z": 1.0}, "heading": q}
    T = pose_to_matrix(lidar_pose)
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [10, 6, 1, 1], atol=1e-12)
    world = np.array([[10.0, 6.0, 1.0]])
    np.testing.assert_allclose(world_to_sensor(world, lidar_pose), [[1, 0, 0]], atol=1e-12)
    # camera at the origin looking along world +x (camera z = world x, camera x = -world y, y = -z)
    R_cw = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera -> world
    cam_T = np.eye(4)
    cam_T[:3, :3] = R_cw
    intr = {"fx": 100.0, "fy": 100.0, "cx": 100.0, "cy": 50.0}
    pts_w = np.array([[10.0, 0.0, 0.0], [10.0, -2.0, 1.0], [-10.0, 0.0, 0.0]])
    uv, iv = world_to_camera_pixels(pts_w, cam_T, intr, IMG_HW)
    np.testing.assert_allclose(uv[:2], [[100, 50], [120, 40]], atol=1e-9)
    assert iv.tolist() == [True, True, False]
    pts_s = world_to_sensor(pts_w, lidar_pose)
    uv2, iv2 = sensor_to_camera_pixels(pts_s, lidar_pose, cam_T, intr, IMG_HW)
    np.testing.assert_allclose(uv2[:2], uv[:2], atol=1e-9)
    assert (iv2 == iv).all()


def test_overlap_crop_union_of_scans():
    pts = np.array([[10.0, 0.0, 0.0], [10.0, 3.0, -2.0], [10.0, -4.0, 0.5]], dtype=np.float32)
    proj = spherical_projection(pts, height=32, width=256, fov_up=3.0, fov_down=-25.0)
    a = np.array([True, True, False])
    b = np.array([True, False, True])
    ca, cb = overlap_crop(proj, a), overlap_crop(proj, b)
    union = overlap_crop_from_scans([(proj, a), (proj, b), (proj, np.zeros(3, bool))])
    assert union.top == min(ca.top, cb.top) and union.left == min(ca.left, cb.left)
    assert union.top + union.height == max(ca.top + ca.height, cb.top + cb.height)
    assert union.left + union.width == max(ca.left + ca.width, cb.left + cb.width)
    assert union == overlap_crop(proj, a | b)
