"""Geometry: spherical projection, calibration, camera projection, projection mapping, resampling."""

from .calibration import (
    KittiCalibration,
    load_kitti_calib,
    load_poses,
    parse_kitti_calib_text,
    write_kitti_calib,
    write_poses,
)
from .camera import (
    normalise_pixels,
    overlap_crop,
    overlap_crop_from_scans,
    project_pinhole,
    project_to_image,
    projection_mapping,
)
from .pandaset_geometry import (
    intrinsics_matrix,
    pose_to_matrix,
    quaternion_to_rotation,
    sensor_to_camera_extrinsic,
    sensor_to_camera_pixels,
    sensor_to_world,
    world_to_camera_pixels,
    world_to_sensor,
)
from .resample import crop_grid, pool_mapping, resample_to_crop, resample_to_size, sample_camera_features
from .spherical import (
    HDL64_FOV_DOWN,
    HDL64_FOV_UP,
    HDL64_HEIGHT,
    HDL64_WIDTH,
    SEMANTIC_KITTI_MEANS,
    SEMANTIC_KITTI_STDS,
    SphericalProjection,
    normalise_range_image,
    spherical_pixels,
    spherical_projection,
)

__all__ = [
    "KittiCalibration", "load_kitti_calib", "load_poses", "parse_kitti_calib_text", "write_kitti_calib",
    "write_poses",
    "normalise_pixels", "overlap_crop", "overlap_crop_from_scans", "project_pinhole", "project_to_image",
    "projection_mapping",
    "intrinsics_matrix", "pose_to_matrix", "quaternion_to_rotation", "sensor_to_camera_extrinsic",
    "sensor_to_camera_pixels", "sensor_to_world", "world_to_camera_pixels", "world_to_sensor",
    "crop_grid", "pool_mapping", "resample_to_crop", "resample_to_size", "sample_camera_features",
    "HDL64_FOV_DOWN", "HDL64_FOV_UP", "HDL64_HEIGHT", "HDL64_WIDTH", "SEMANTIC_KITTI_MEANS",
    "SEMANTIC_KITTI_STDS", "SphericalProjection", "normalise_range_image", "spherical_pixels",
    "spherical_projection",
]
