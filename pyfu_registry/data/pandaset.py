"""PandaSet in its development kit's on-disk layout, reduced to what PyFu uses.

``SEQ/lidar/NN.pkl.gz`` — pandas DataFrame, columns ``x, y, z`` (world frame), ``i`` (intensity
0..255), ``t`` (time), ``d`` (0 = Pandar64 360°, 1 = front PandarGT); ``SEQ/lidar/poses.json``
— one ``{position: {x, y, z}, heading: {w, x, y, z}}`` per frame (sensor -> world);
``SEQ/camera/<camera>/NN.jpg`` with ``intrinsics.json`` (fx, fy, cx, cy) and ``poses.json``;
``SEQ/annotations/semseg/NN.pkl.gz`` — DataFrame with a ``class`` column in point order, and
``classes.json`` (id -> name, 42 classes).

PyFu keeps the Pandar64 points (``d == 0``), brings them back to the lidar frame as the dev kit
defines it (the inverse of the lidar pose, its ``geometry.lidar_points_to_ego``; forward is -y
there, see :mod:`..geometry.pandaset_geometry`) and groups the 42 classes into 14
(``resources/pandaset.yaml``). Remission is the intensity divided by 255. Poses (a ``position``
and a non-zero ``heading`` quaternion of finite numbers) and intrinsics (finite, positive focal
lengths) are checked: a bad one raises :class:`DataError` naming the file, frame and value.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import DataError
from ..geometry.pandaset_geometry import camera_axis_in_lidar, sensor_to_camera_pixels, world_to_sensor
from ._io import read_rgb, require_file

PANDAR64 = 0
PANDAR_GT = 1
#: Pandar64 range view (+15° ... -25°, 64 beams, 0.2° azimuth steps at 10 Hz).
PANDAR64_RANGE_IMAGE = {"height": 64, "width": 1800, "fov_up_deg": 15.0, "fov_down_deg": -25.0}


def _read_pickle(path: Path) -> pd.DataFrame:
    """One of PandaSet's gzipped DataFrame pickles. PandaSet ships its point clouds and labels
    as pickles, and unpickling runs code: read only copies of PandaSet you trust."""
    require_file(path, "file")
    try:
        frame = pd.read_pickle(path, compression="gzip")
    except Exception as error:  # corrupt gzip / pickle: many exception types, all a bad file
        raise DataError(f"{path}: cannot read the pickled DataFrame ({type(error).__name__}: {error})") from None
    if not isinstance(frame, pd.DataFrame):
        raise DataError(f"{path}: expected a pandas DataFrame, found {type(frame).__name__}")
    return frame


def _read_json(path: Path):
    require_file(path, "file")
    try:
        return json.loads(path.read_text())
    except (ValueError, OSError) as error:
        raise DataError(f"{path}: not valid JSON ({error})") from None


def list_frames(sequence_dir: str | Path) -> list[int]:
    """Frame indices of a sequence (from ``lidar/NN.pkl.gz``)."""
    lidar = Path(sequence_dir) / "lidar"
    if not lidar.is_dir():
        raise DataError(f"{lidar}: lidar folder of the PandaSet sequence is missing")
    return sorted(int(p.name.split(".")[0]) for p in lidar.glob("*.pkl.gz"))


def read_classes(root_or_sequence: str | Path) -> dict[int, str]:
    """``classes.json`` of a sequence's annotations (id -> name)."""
    path = Path(root_or_sequence) / "annotations" / "semseg" / "classes.json"
    return {int(k): str(v) for k, v in _read_json(path).items()}


@dataclass(frozen=True)
class PandaSetFrame:
    """One frame in the lidar sensor frame: Pandar64 points (x, y, z, remission), raw class ids,
    and the front camera's pixel position of every point."""

    points: np.ndarray            # N x 4 float32, sensor frame
    raw_labels: np.ndarray | None  # N int64 PandaSet class ids, None without annotations
    image: np.ndarray | None      # H x W x 3 uint8 RGB
    pixels_uv: np.ndarray | None  # N x 2 float64, NaN out of view
    in_view: np.ndarray | None    # N bool
    paths: dict[str, str]
    camera_axis: np.ndarray | None = None  # 3, the camera's optical axis in the lidar frame


def frame_files(sequence_dir: str | Path, frame: int, camera: str = "front_camera") -> dict[str, Path]:
    """Paths of one frame's files."""
    seq = Path(sequence_dir)
    name = f"{int(frame):02d}"
    cam = seq / "camera" / camera
    return {
        "lidar": seq / "lidar" / f"{name}.pkl.gz", "lidar_poses": seq / "lidar" / "poses.json",
        "image": cam / f"{name}.jpg", "intrinsics": cam / "intrinsics.json", "camera_poses": cam / "poses.json",
        "semseg": seq / "annotations" / "semseg" / f"{name}.pkl.gz",
    }


def _numbers(value: Any, keys: tuple[str, ...], where: str) -> dict[str, float]:
    """``value[k]`` for each key as finite floats, or a DataError naming the key and the value."""
    if not isinstance(value, dict):
        raise DataError(f"{where}: expected an object with {', '.join(keys)}, found {type(value).__name__}")
    missing = [k for k in keys if k not in value]
    if missing:
        raise DataError(f"{where}: missing key(s) {', '.join(missing)}")
    out = {}
    for k in keys:
        v = value[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise DataError(f"{where}.{k}: {v!r} is not a finite number")
        out[k] = float(v)
    return out


def check_pose(pose: Any, where: str) -> dict:
    """A dev-kit pose checked: ``position`` x, y, z and a non-zero ``heading`` quaternion w, x, y, z."""
    if not isinstance(pose, dict):
        raise DataError(f"{where}: expected a pose object (position, heading), found {type(pose).__name__}")
    for key in ("position", "heading"):
        if key not in pose:
            raise DataError(f"{where}: missing key {key!r}")
    position = _numbers(pose["position"], ("x", "y", "z"), f"{where}.position")
    heading = _numbers(pose["heading"], ("w", "x", "y", "z"), f"{where}.heading")
    norm = math.sqrt(sum(v * v for v in heading.values()))
    if norm < 1e-6:
        raise DataError(f"{where}.heading: quaternion (w, x, y, z) = ({heading['w']:g}, {heading['x']:g}, "
                        f"{heading['y']:g}, {heading['z']:g}) has norm {norm:g}: not a rotation")
    return {"position": position, "heading": heading}


def check_intrinsics(intrinsics: Any, where: str) -> dict[str, float]:
    """A camera's ``intrinsics.json`` checked: finite fx, fy, cx, cy and positive focal lengths."""
    values = _numbers(intrinsics, ("fx", "fy", "cx", "cy"), where)
    for k in ("fx", "fy"):
        if values[k] <= 0:
            raise DataError(f"{where}.{k}: focal length {values[k]:g} is not positive")
    return values


def read_pose(path: Path, frame: int) -> dict:
    """Pose ``frame`` of a ``poses.json`` (sensor -> world), checked."""
    poses = _read_json(path)
    if not isinstance(poses, list) or frame >= len(poses):
        raise DataError(f"{path}: no pose for frame {frame}")
    return check_pose(poses[frame], f"{path}: frame {frame}")


def read_intrinsics(path: Path) -> dict[str, float]:
    """A camera's ``intrinsics.json`` (fx, fy, cx, cy), checked."""
    return check_intrinsics(_read_json(path), str(path))


def _class_ids(values: np.ndarray, path: Path) -> np.ndarray:
    """The ``class`` column as int64 ids (the dev kit documents numbers, possibly as strings)."""
    try:
        as_float = values.astype(np.float64)
    except (TypeError, ValueError):
        bad = next(v for v in values if not _is_number(v))
        raise DataError(f"{path}: class {bad!r} is not a class id") from None
    wrong = ~np.isfinite(as_float) | (as_float != np.round(as_float))
    if wrong.any():
        raise DataError(f"{path}: class {values[np.flatnonzero(wrong)[0]]!r} is not a class id")
    return as_float.astype(np.int64)


def _is_number(value: Any) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True


def load_frame(sequence_dir: str | Path, frame: int, *, camera: str | None = "front_camera",
               labels: bool = True) -> PandaSetFrame:
    """Read one frame: Pandar64 points in the sensor frame, their class ids, the camera image and
    the points' pixel positions in it (``camera=None`` skips the camera)."""
    files = frame_files(sequence_dir, frame, camera or "front_camera")
    lidar = _read_pickle(files["lidar"])
    missing = [c for c in ("x", "y", "z", "i", "d") if c not in lidar.columns]
    if missing:
        raise DataError(f"{files['lidar']}: missing column(s) {missing}")
    keep = lidar["d"].to_numpy() == PANDAR64
    lidar_pose = read_pose(files["lidar_poses"], frame)
    xyz_sensor = world_to_sensor(lidar[["x", "y", "z"]].to_numpy(dtype=np.float64)[keep], lidar_pose)
    points = np.empty((len(xyz_sensor), 4), dtype=np.float32)
    points[:, :3] = xyz_sensor
    points[:, 3] = lidar["i"].to_numpy(dtype=np.float32)[keep] / 255.0
    raw = None
    if labels:
        semseg = _read_pickle(files["semseg"])
        if "class" not in semseg.columns:
            raise DataError(f"{files['semseg']}: missing column 'class'")
        if len(semseg) != len(lidar):
            raise DataError(f"{files['semseg']}: {len(semseg)} labels for a sweep of {len(lidar)} points")
        raw = _class_ids(semseg["class"].to_numpy(), files["semseg"])[keep]
    image = uv = in_view = axis = None
    if camera is not None:
        image = read_rgb(files["image"])
        intrinsics = read_intrinsics(files["intrinsics"])
        camera_pose = read_pose(files["camera_poses"], frame)
        uv, in_view = sensor_to_camera_pixels(points[:, :3], lidar_pose, camera_pose, intrinsics, image.shape[:2])
        axis = camera_axis_in_lidar(lidar_pose, camera_pose)
    return PandaSetFrame(points, raw, image, uv, in_view, {k: str(v) for k, v in files.items()}, axis)
