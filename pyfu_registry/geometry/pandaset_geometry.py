"""PandaSet geometry (its development kit's conventions).

A pose is ``position`` (x, y, z) + ``heading`` quaternion (w, x, y, z) and maps the sensor's
frame to the world frame (``p_world = R p_sensor + t``); lidar points are stored in the world
frame, so bringing them back to the sensor uses the inverse of the lidar pose, and
projecting into a camera uses the inverse of the camera pose (camera frame z forward).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .camera import _apply, _pixels_from_camera

Pose = Mapping[str, Any] | np.ndarray


def _vector(value: Any, keys: Sequence[str]) -> np.ndarray:
    if isinstance(value, Mapping):
        return np.array([float(value[k]) for k in keys], dtype=np.float64)
    return np.asarray(value, dtype=np.float64).reshape(len(keys))


def quaternion_to_rotation(quaternion: Any) -> np.ndarray:
    """3x3 rotation of a quaternion given as (w, x, y, z) or a mapping with those keys (normalised first)."""
    w, x, y, z = _vector(quaternion, ("w", "x", "y", "z"))
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    if norm == 0:
        raise ValueError("zero quaternion")
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def pose_to_matrix(pose: Pose, heading: Any = None) -> np.ndarray:
    """4x4 sensor->world transform from a devkit pose dict (``position``, ``heading``) or (position, heading)."""
    if isinstance(pose, np.ndarray) and pose.shape == (4, 4):
        return pose.astype(np.float64)
    if heading is None:
        position, heading = pose["position"], pose["heading"]
    else:
        position = pose
    out = np.eye(4)
    out[:3, :3] = quaternion_to_rotation(heading)
    out[:3, 3] = _vector(position, ("x", "y", "z"))
    return out


def _transform(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return _apply(matrix[:3], points)


def world_to_sensor(points_world: np.ndarray, sensor_pose: Pose) -> np.ndarray:
    """World-frame points (N x 3) into the frame of the sensor whose pose (sensor->world) is given."""
    return _transform(points_world, np.linalg.inv(pose_to_matrix(sensor_pose)))


def sensor_to_world(points_sensor: np.ndarray, sensor_pose: Pose) -> np.ndarray:
    """Sensor-frame points (N x 3) into the world frame."""
    return _transform(points_sensor, pose_to_matrix(sensor_pose))


def intrinsics_matrix(intrinsics: Mapping[str, float] | Sequence[float]) -> np.ndarray:
    """3x3 K from ``{fx, fy, cx, cy}`` (the devkit's ``intrinsics.json``) or a (fx, fy, cx, cy) sequence."""
    fx, fy, cx, cy = _vector(intrinsics, ("fx", "fy", "cx", "cy"))
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def world_to_camera_pixels(
    points_world: np.ndarray, camera_pose: Pose, intrinsics: Any, image_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """World-frame points to camera pixels; returns ``uv`` (N x 2, NaN out of view) and ``in_view``."""
    world_to_camera = np.linalg.inv(pose_to_matrix(camera_pose))
    return _pixels_from_camera(_apply(intrinsics_matrix(intrinsics) @ world_to_camera[:3], points_world), image_hw)


def sensor_to_camera_extrinsic(lidar_pose: Pose, camera_pose: Pose) -> np.ndarray:
    """4x4 lidar-sensor -> camera transform: world->camera after sensor->world."""
    return np.linalg.inv(pose_to_matrix(camera_pose)) @ pose_to_matrix(lidar_pose)


def sensor_to_camera_pixels(
    points_sensor: np.ndarray, lidar_pose: Pose, camera_pose: Pose, intrinsics: Any, image_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Lidar-sensor-frame points to camera pixels (same result as going through the world frame)."""
    extrinsic = sensor_to_camera_extrinsic(lidar_pose, camera_pose)
    return _pixels_from_camera(_apply(intrinsics_matrix(intrinsics) @ extrinsic[:3], points_sensor), image_hw)
