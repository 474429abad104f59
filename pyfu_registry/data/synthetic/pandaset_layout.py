"""Write the synthetic street scenes in the PandaSet development kit's layout (``pyfu data synth
--layout pandaset``), so the PandaSet path (reader, overlap, recipes) runs end to end here.

Per sequence ``OUT/SEQ/`` (three digits, as PandaSet names them):

* ``lidar/NN.pkl.gz`` — gzipped pandas DataFrame, columns ``x, y, z`` (world frame, float64),
  ``i`` (intensity 0..255), ``t`` (time of each firing, float64 s), ``d`` (0 = the 360° Pandar64,
  1 = the front PandarGT); ``lidar/poses.json`` (sensor -> world: ``position`` + ``heading``
  quaternion w, x, y, z) and ``lidar/timestamps.json``;
* ``annotations/semseg/NN.pkl.gz`` — DataFrame with one ``class`` column in point order (both
  sensors), PandaSet's class ids; ``annotations/semseg/classes.json`` (id -> name, 42 classes);
* ``annotations/cuboids/NN.pkl.gz`` — DataFrame with the dev kit's cuboid columns and no rows
  (the synthetic set has no cuboid labels; an empty frame is valid in that format);
* ``camera/front_camera/NN.jpg`` with ``intrinsics.json`` (fx, fy, cx, cy: PandaSet's front
  camera scaled to the image size), ``poses.json`` (camera -> world, camera frame x right,
  y down, z forward) and ``timestamps.json``;
* ``meta/gps.json`` and ``meta/timestamps.json``.

The frames are PandaSet's (:mod:`...geometry.pandaset_geometry`): the Pandar64's frame has the
vehicle's forward along -y, its left along +x, z up, and the front camera sits where the dev
kit's static calibration puts it (its rotation and offset relative to the lidar, intrinsics
scaled to the image). The Pandar64 fires at its real laser elevations and horizontal offsets
(``resources/pandar64_beams.csv``; ``--beams 32`` thins the table to every second laser).
``OUT/stats.json`` (not part of PandaSet) holds the range-image normalisation over the Pandar64
points in the sensor frame, as :mod:`.writer` does for the SemanticKITTI layout. Each sequence
places its street in a world frame of its own (a random heading and offset), so a reader that
skips the world -> sensor transform sees wrong ranges. Deterministic in ``(seed, sequence,
frame)``; every file is written atomically.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ...errors import DataError
from ...geometry.pandaset_geometry import (
    FRONT_CAMERA_HW, FRONT_CAMERA_INTRINSICS, front_camera_from_lidar,
)
from .._io import atomic_path, write_image_atomic, write_text_atomic
from ..digest import write_data_digest
from ..label_config import load_label_config
from .camera import render
from .lidar import ScannerConfig, scan
from .scene import MATERIALS, Scene
from .writer import STATS_FILE, SynthConfig, _sequence_key, channel_statistics, clear_for_new_run, sequence_scene

#: PandaSet class id per synthetic material (the scenes carry SemanticKITTI raw ids).
PANDASET_CLASS = {
    "road": 7, "parking": 12, "sidewalk": 11, "other-ground": 6, "terrain": 6, "building": 41,
    "fence": 35, "vegetation": 5, "trunk": 5, "pole": 42, "traffic-sign": 36, "car": 13,
    "other-vehicle": 23, "truck": 15, "person": 30, "bicycle": 26, "bicyclist": 26, "motorcycle": 18,
}
_RAW_TO_PANDASET = {MATERIALS[name].label: cls for name, cls in PANDASET_CLASS.items()}

#: PandaSet front camera (1920 x 1080, ~52° x 31°), the dev kit's calibration.
FRONT_CAMERA = {"hw": FRONT_CAMERA_HW, **FRONT_CAMERA_INTRINSICS}
#: Scanner frame (x forward, y left, z up: the street generator's axes) -> Pandar64 frame
#: (forward -y, left +x, z up). A signed permutation: exact in floating point.
SENSOR_FROM_SCANNER = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: Columns of the dev kit's cuboid DataFrames (annotations.Cuboids).
CUBOID_COLUMNS = (
    "uuid", "label", "yaw", "stationary", "camera_used", "position.x", "position.y", "position.z",
    "dimensions.x", "dimensions.y", "dimensions.z", "attributes.object_motion", "attributes.rider_status",
    "attributes.pedestrian_behavior", "attributes.pedestrian_age", "cuboids.sensor_id", "cuboids.sibling_id",
)
_FRAME_SECONDS = 0.1
_START_TIME = 1_557_540_000.0  # seconds since the epoch, a PandaSet-like recording time


def pandar64() -> ScannerConfig:
    """Pandar64 360° lidar: its 64 lasers (+14.87° ... -24.91°), 1800 firings per turn, roof mount."""
    return ScannerConfig(beams=64, columns=1800, elevation_up_deg=15.0, elevation_down_deg=-25.0,
                         mount_height_m=1.9, max_range_m=200.0, beam_table="pandar64")


def pandar_gt(config: ScannerConfig) -> ScannerConfig:
    """The front PandarGT, coarsely: a sparse forward-looking scan (only its points' presence matters,
    PyFu drops them)."""
    return ScannerConfig(beams=12, columns=360, elevation_up_deg=10.0, elevation_down_deg=-10.0,
                         mount_height_m=config.mount_height_m, max_range_m=config.max_range_m)


@dataclass(frozen=True)
class PandaSetSynthConfig:
    """What ``pyfu data synth --layout pandaset`` generates."""

    sequences: tuple[str, ...] = ("001", "002")
    scans: int = 80                     # PandaSet sequences hold 80 frames
    seed: int = 0
    scanner: ScannerConfig = field(default_factory=pandar64)
    image_hw: tuple[int, int] = FRONT_CAMERA["hw"]
    step_m: float = 1.0
    ego_lane_y: float = -2.0


def parse_pandaset_sequences(text: str) -> tuple[str, ...]:
    """``"1,2"`` or ``"001,002"`` -> ``("001", "002")``."""
    return tuple(f"{int(s):03d}" if s.strip().isdigit() else s.strip() for s in text.split(",") if s.strip())


def front_camera_intrinsics(image_hw: tuple[int, int]) -> dict[str, float]:
    """PandaSet's front-camera intrinsics scaled to ``image_hw`` (the field of view stays PandaSet's)."""
    sy, sx = image_hw[0] / FRONT_CAMERA["hw"][0], image_hw[1] / FRONT_CAMERA["hw"][1]
    return {"fx": FRONT_CAMERA["fx"] * sx, "fy": FRONT_CAMERA["fy"] * sy,
            "cx": FRONT_CAMERA["cx"] * sx, "cy": FRONT_CAMERA["cy"] * sy}


def _homogeneous(rotation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    return out


def _scanner_to_camera() -> np.ndarray:
    """4x4 scanner frame -> front camera: the dev kit's lidar -> camera calibration after the
    scanner -> Pandar64 axes (what the renderer needs: its rays start in the scanner's axes)."""
    return front_camera_from_lidar() @ _homogeneous(SENSOR_FROM_SCANNER)


def matrix_to_pose(matrix: np.ndarray) -> dict:
    """A devkit pose dict (``position``, ``heading`` quaternion w, x, y, z) of a 4x4 rigid transform."""
    r = matrix[:3, :3]
    w = np.sqrt(max(1.0 + np.trace(r), 1e-12)) / 2.0
    q = np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])
    if w < 0.1:  # near a half turn the trace form loses precision: use the largest diagonal instead
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-12)) * 2.0
        q = np.empty(4)
        q[0], q[1 + i] = (r[k, j] - r[j, k]) / s, s / 4.0
        q[1 + j], q[1 + k] = (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
    q /= np.linalg.norm(q)
    x, y, z = (float(v) for v in matrix[:3, 3])
    return {"position": {"x": x, "y": y, "z": z},
            "heading": {"w": float(q[0]), "x": float(q[1]), "y": float(q[2]), "z": float(q[3])}}


def _world_from_scene(config: PandaSetSynthConfig, sequence: str) -> np.ndarray:
    """The sequence's world frame: the street turned by a random heading and moved by a random offset."""
    rng = np.random.default_rng([config.seed, _sequence_key(sequence), 7])
    yaw = rng.uniform(-np.pi, np.pi)
    out = np.eye(4)
    out[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
    out[:3, 3] = rng.uniform(-500.0, 500.0, size=3) * np.array([1.0, 1.0, 0.02])
    return out


def _lidar_pose(config: PandaSetSynthConfig, world: np.ndarray, frame: int) -> np.ndarray:
    """Pandar64 -> world: the scanner's place on the street, in the Pandar64's axes."""
    ego = np.eye(4)
    ego[:3, 3] = (frame * config.step_m, config.ego_lane_y, config.scanner.mount_height_m)
    return world @ ego @ _homogeneous(SENSOR_FROM_SCANNER.T)


def _pickle_atomic(path: Path, frame: pd.DataFrame) -> None:
    with atomic_path(path) as tmp:
        frame.to_pickle(tmp, compression="gzip")


def _frame_job(config: PandaSetSynthConfig, sequence: str, frame: int, scene: Scene, root: Path) -> np.ndarray:
    """Write one frame's lidar, labels and image; returns the range-image moments of its Pandar64 points."""
    rng = np.random.default_rng([config.seed, _sequence_key(sequence), frame])
    ego = (frame * config.step_m, config.ego_lane_y)
    sweeps = []
    for sensor, scanner in ((0, config.scanner), (1, pandar_gt(config.scanner))):
        points, labels = scan(scene, ego, scanner, rng)
        if sensor == 1:  # the PandarGT looks forward, about 60° wide
            keep = (points[:, 0] > 0) & (np.abs(np.arctan2(points[:, 1], points[:, 0])) < np.deg2rad(30))
            points, labels = points[keep], labels[keep]
        sweeps.append((sensor, points, labels))
    world = _world_from_scene(config, sequence)
    pose = _lidar_pose(config, world, frame)
    time = _START_TIME + frame * _FRAME_SECONDS
    columns = {k: [] for k in ("x", "y", "z", "i", "t", "d")}
    classes = []
    for sensor, points, labels in sweeps:
        xyz_sensor = points[:, :3].astype(np.float64) @ SENSOR_FROM_SCANNER.T
        xyz_world = xyz_sensor @ pose[:3, :3].T + pose[:3, 3]
        # Firing time within the sweep (float64: a float32 time of day has 128 s steps).
        azimuth = np.mod(-np.arctan2(points[:, 1], points[:, 0]).astype(np.float64), 2 * np.pi) / (2 * np.pi)
        for k, values in zip("xyz", xyz_world.T):
            columns[k].append(values)
        columns["i"].append(np.round(points[:, 3].astype(np.float64) * 255.0))
        columns["t"].append(time + azimuth * _FRAME_SECONDS)
        columns["d"].append(np.full(len(points), sensor, dtype=np.int64))
        classes.append(np.array([_RAW_TO_PANDASET.get(int(v), 0) for v in labels], dtype=np.int64))
    seq = root / sequence
    name = f"{frame:02d}.pkl.gz"
    _pickle_atomic(seq / "lidar" / name, pd.DataFrame({k: np.concatenate(v) for k, v in columns.items()}))
    _pickle_atomic(seq / "annotations" / "semseg" / name, pd.DataFrame({"class": np.concatenate(classes)}))
    _pickle_atomic(seq / "annotations" / "cuboids" / name, pd.DataFrame({c: [] for c in CUBOID_COLUMNS}))
    k = front_camera_intrinsics(config.image_hw)
    calib = {"P2": np.array([[k["fx"], 0.0, k["cx"], 0.0], [0.0, k["fy"], k["cy"], 0.0], [0.0, 0.0, 1.0, 0.0]]),
             "Tr": _scanner_to_camera()}
    rgb, _ = render(scene, np.array([ego[0], ego[1], config.scanner.mount_height_m]), calib, config.image_hw)
    write_image_atomic(seq / "camera" / "front_camera" / f"{frame:02d}.jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    p64 = sweeps[0][1].astype(np.float64)
    p64[:, :3] = p64[:, :3] @ SENSOR_FROM_SCANNER.T
    feats = np.concatenate([np.linalg.norm(p64[:, :3], axis=1, keepdims=True), p64], axis=1)
    return np.stack([np.full(5, len(p64), dtype=np.float64), feats.sum(axis=0), (feats ** 2).sum(axis=0)])


def _write_json(path: Path, value: object) -> None:
    write_text_atomic(path, json.dumps(value, indent=1) + "\n")


def _write_sequence_files(config: PandaSetSynthConfig, sequence: str, root: Path) -> None:
    """Poses, timestamps, intrinsics, classes and GPS of one sequence."""
    seq = root / sequence
    world = _world_from_scene(config, sequence)
    lidar_poses = [_lidar_pose(config, world, f) for f in range(config.scans)]
    camera_from_lidar = np.linalg.inv(front_camera_from_lidar())
    times = [_START_TIME + f * _FRAME_SECONDS for f in range(config.scans)]
    _write_json(seq / "lidar" / "poses.json", [matrix_to_pose(p) for p in lidar_poses])
    _write_json(seq / "lidar" / "timestamps.json", times)
    cam = seq / "camera" / "front_camera"
    _write_json(cam / "poses.json", [matrix_to_pose(p @ camera_from_lidar) for p in lidar_poses])
    _write_json(cam / "timestamps.json", [t + 0.05 * _FRAME_SECONDS for t in times])
    _write_json(cam / "intrinsics.json", front_camera_intrinsics(config.image_hw))
    names = load_label_config("pandaset").labels
    _write_json(seq / "annotations" / "semseg" / "classes.json", {str(i): names[i] for i in range(1, 43)})
    heading = world[:3, 0]  # the street direction: the vehicle's forward
    speed = config.step_m / _FRAME_SECONDS
    _write_json(seq / "meta" / "timestamps.json", times)
    _write_json(seq / "meta" / "gps.json", [
        {"lat": 37.77 + float(p[1, 3]) / 111_000.0, "long": -122.42 + float(p[0, 3]) / 88_000.0,
         "height": float(p[2, 3]), "xvel": float(heading[0] * speed), "yvel": float(heading[1] * speed)}
        for p in lidar_poses])


#: Per-frame files of a PandaSet sequence folder (folder -> file ending).
_FRAME_FOLDERS = {"lidar": ".pkl.gz", "annotations/semseg": ".pkl.gz", "annotations/cuboids": ".pkl.gz",
                  "camera/front_camera": ".jpg"}


def write_pandaset(out: str | Path, config: PandaSetSynthConfig, *, overwrite: bool = False,
                   progress: Callable[[int], None] | None = None) -> dict:
    """Generate and write the data set in the PandaSet layout; returns the content of ``stats.json``
    (removed first, written last: its presence marks a finished data set)."""
    if config.scans > 100:
        raise DataError(f"--scans {config.scans}: PandaSet frame files are numbered NN (at most 100 per sequence)")
    root = Path(out)
    clear_for_new_run(root, [root / q for q in config.sequences], _FRAME_FOLDERS, config.scans, overwrite)
    moments = []
    for sequence in config.sequences:
        _write_sequence_files(config, sequence, root)
        # The same street generator as the SemanticKITTI layout (same seed and sequence name, same street).
        scene = sequence_scene(SynthConfig(scans=config.scans, seed=config.seed, step_m=config.step_m), sequence)
        for frame in range(config.scans):
            moments.append(_frame_job(config, sequence, frame, scene, root))
            if progress:
                progress(1)
    stats = {
        **channel_statistics(moments),
        "generator": {"layout": "pandaset", "sequences": list(config.sequences), "scans": config.scans,
                      "seed": config.seed, "scanner": asdict(config.scanner), "image_hw": list(config.image_hw),
                      "step_m": config.step_m},
    }
    write_text_atomic(root / STATS_FILE, json.dumps(stats, indent=2) + "\n")
    write_data_digest(root)  # the content digest, taken over what was just written
    return stats
