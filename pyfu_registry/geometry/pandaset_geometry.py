"""PandaSet geometry (its development kit's conventions) and PyFu's range-view convention for it.

A pose is ``position`` (x, y, z) + ``heading`` quaternion (w, x, y, z) and maps the sensor's
frame to the world frame (``p_world = R p_sensor + t``); lidar points are stored in the world
frame, so bringing them back to the sensor uses the inverse of the lidar pose (the dev kit's
``geometry.lidar_points_to_ego``), and projecting into a camera uses the inverse of the camera
pose (camera frame x right, y down, z forward; pinhole ``fx, fy, cx, cy``, no distortion, as
the dev kit's ``geometry.projection``).

**The lidar frame and the range view (the one place this is stated).** The dev kit's static
extrinsic calibration (``docs/static_extrinsic_calibration.yaml``; :data:`FRONT_CAMERA_FROM_LIDAR`)
gives the front camera relative to the main Pandar64 as ``p_camera = R(q) p_lidar + t`` with
``q = (w 0.016213, x 0.003058, y 0.711472, z -0.702521)``, ``t = (0.000259, -0.039078, -0.044013)``
m. In the Pandar64's frame the camera's optical axis is therefore ``(-0.027, -1.000, -0.012)``,
its right-hand axis ``(-0.999, 0.027, 0.019)`` and its centre ``(-0.002, -0.043, -0.040)`` m: the
vehicle's forward is **-y**, its left **+x**, up +z (the back camera looks along +y, the left
camera along +x). PyFu's PandaSet range view puts yaw 0 (the centre column ``W / 2``) on -y and
lets yaw grow clockwise seen from above, towards the vehicle's right (-x), as the
SemanticKITTI convention does from +x: ``yaw = -atan2(x, -y)``, column ``0.5 (yaw / pi + 1) W``,
so columns run left to right like the camera image. :data:`PANDASET_FORWARD_AXIS` is that axis;
``data.range_image.forward_axis`` overrides it, and ``pyfu data overlap`` reports the camera's
axis measured from a data set's own poses, so real sequences that disagree show it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .camera import _apply, _pixels_from_camera

Pose = Mapping[str, Any] | np.ndarray

#: The main Pandar64's forward axis (yaw 0 of the PandaSet range view; see the module docstring).
PANDASET_FORWARD_AXIS = "-y"
#: Front camera relative to the main Pandar64, ``p_camera = R(rotation) p_lidar + translation``:
#: the dev kit's docs/static_extrinsic_calibration.yaml (front_camera.extrinsic.transform).
FRONT_CAMERA_FROM_LIDAR = {
    "rotation": {"w": 0.016213200031258722, "x": 0.0030578899383849464, "y": 0.7114721800418571,
                 "z": -0.7025205466606356},
    "translation": {"x": 0.0002585796504896516, "y": -0.03907777167811011, "z": -0.0440125762408362},
}
#: Front camera intrinsics for its 1920 x 1080 images (the same file's front_camera.intrinsic.K;
#: PandaSet's intrinsics.json holds these four values).
FRONT_CAMERA_INTRINSICS = {"fx": 1970.0131, "fy": 1970.0091, "cx": 970.0002, "cy": 483.2988}
FRONT_CAMERA_HW = (1080, 1920)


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


def front_camera_from_lidar() -> np.ndarray:
    """4x4 main-Pandar64 -> front-camera transform of the dev kit's static calibration."""
    return pose_to_matrix(FRONT_CAMERA_FROM_LIDAR["translation"], FRONT_CAMERA_FROM_LIDAR["rotation"])


def camera_axis_in_lidar(lidar_pose: Pose, camera_pose: Pose) -> np.ndarray:
    """The camera's optical axis (unit, 3) in the lidar frame, from the two poses of one frame."""
    return np.linalg.inv(sensor_to_camera_extrinsic(lidar_pose, camera_pose))[:3, 2]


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
