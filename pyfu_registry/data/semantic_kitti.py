"""SemanticKITTI on disk: ``ROOT/sequences/XX/{velodyne,labels,image_2,calib.txt,poses.txt}``.

Scans are ``float32`` (x, y, z, remission) records of 16 bytes in the sensor frame; labels are
``uint32`` per point, the lower 16 bits the semantic (raw) id, the upper 16 the instance id.
Calibration and poses are parsed by :mod:`pyfu_registry.geometry.calibration`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ._io import read_file_bytes, write_bytes_atomic
from .label_config import LabelConfig, load_label_config

#: The data set's standard split (sequence names).
TRAIN_SEQUENCES = ("00", "01", "02", "03", "04", "05", "06", "07", "09", "10")
VALID_SEQUENCES = ("08",)
TEST_SEQUENCES = tuple(f"{i:02d}" for i in range(11, 22))

POINT_BYTES = 16


@dataclass(frozen=True)
class FramePaths:
    """The files of one frame; ``label`` and ``image`` may not exist (test split, no camera)."""

    sequence: str
    frame: str
    scan: Path
    label: Path
    image: Path
    calib: Path
    camera_label: Path


def sequence_dir(root: str | Path, sequence: str) -> Path:
    """``ROOT/sequences/XX`` (or ``ROOT/dataset/sequences/XX``, the layout of the unpacked
    SemanticKITTI archives, when only that one exists)."""
    root = Path(root)
    if not (root / "sequences").is_dir() and (root / "dataset" / "sequences").is_dir():
        root = root / "dataset"
    return root / "sequences" / str(sequence)


def frame_paths(root: str | Path, sequence: str, frame: str | int) -> FramePaths:
    """Paths of one frame (``frame`` as ``NNNNNN`` or an int)."""
    name = f"{int(frame):06d}" if isinstance(frame, int) or str(frame).isdigit() else str(frame)
    seq = sequence_dir(root, sequence)
    return FramePaths(
        sequence=str(sequence), frame=name, scan=seq / "velodyne" / f"{name}.bin",
        label=seq / "labels" / f"{name}.label", image=seq / "image_2" / f"{name}.png",
        calib=seq / "calib.txt", camera_label=seq / "image_2_labels" / f"{name}.png",
    )


def list_frames(root: str | Path, sequence: str) -> list[FramePaths]:
    """All frames of a sequence that have a scan, in frame order; a missing sequence is a DataError."""
    velodyne = sequence_dir(root, sequence) / "velodyne"
    if not velodyne.is_dir():
        raise DataError(f"{velodyne}: scan folder of sequence {sequence} is missing")
    return [frame_paths(root, sequence, p.stem) for p in sorted(velodyne.glob("*.bin"))]


def read_scan(path: str | Path) -> np.ndarray:
    """Read a ``.bin`` scan as ``N×4`` float32 (x, y, z, remission), sensor frame, metres."""
    data = read_file_bytes(path, "scan file")
    if len(data) % POINT_BYTES:
        raise DataError(f"{path}: size {len(data)} bytes is not a multiple of {POINT_BYTES} (truncated scan?)")
    return np.frombuffer(data, dtype="<f4").reshape(-1, 4).copy()


def non_finite_points(points: np.ndarray, source: str | Path, consequence: str) -> np.ndarray:
    """Rows of ``points`` with a NaN or infinite value (bool ``N``); when there are any, one
    warning names ``source`` and says what happens to them (``consequence``)."""
    finite = np.isfinite(points)
    if finite.all():  # the usual case, one flat pass; a per-row reduction over 4 values is slow
        return np.zeros(len(points), dtype=bool)
    bad = ~finite.all(axis=1)
    if bad.any():
        warnings.warn(f"{source}: {int(bad.sum())} of {len(bad)} point(s) have a NaN or infinite coordinate or "
                      f"remission; {consequence}", stacklevel=3)
    return bad


def write_scan(path: str | Path, points: np.ndarray) -> None:
    """Write ``N×4`` (x, y, z, remission) as a ``.bin`` scan, atomically."""
    points = np.ascontiguousarray(points, dtype="<f4")
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"points must be N×4, got {points.shape}")
    write_bytes_atomic(path, points.tobytes())


def read_label(path: str | Path, expected_count: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``.label`` file: ``(semantic, instance)`` as uint32 arrays (lower / upper 16 bits).

    ``expected_count`` (the scan's point count) is checked; a mismatch names the file.
    """
    data = read_file_bytes(path, "label file")
    if len(data) % 4:
        raise DataError(f"{path}: size {len(data)} bytes is not a multiple of 4 (truncated labels?)")
    values = np.frombuffer(data, dtype="<u4")
    if expected_count is not None and len(values) != expected_count:
        raise DataError(f"{path}: {len(values)} labels for a scan of {expected_count} points")
    return values & 0xFFFF, values >> 16


def write_label(path: str | Path, semantic: np.ndarray, instance: np.ndarray | None = None) -> None:
    """Write raw semantic ids (and instance ids) as a ``.label`` file, atomically."""
    semantic = np.asarray(semantic).astype(np.uint32)
    if semantic.size and semantic.max() > 0xFFFF:
        raise ValueError("semantic ids must fit in 16 bits")
    packed = semantic & 0xFFFF
    if instance is not None:
        packed = packed | (np.asarray(instance).astype(np.uint32) << 16)
    write_bytes_atomic(path, packed.astype("<u4").tobytes())


def write_predictions(
    root: str | Path, sequence: str, frame: str | int, raw_labels: np.ndarray | None = None, *,
    train_ids: np.ndarray | None = None, label_config: LabelConfig | None = None,
) -> Path:
    """Write ``ROOT/sequences/XX/predictions/NNNNNN.label`` atomically and return its path.

    Give ``raw_labels`` (original ids) or ``train_ids``, which are mapped back through the label
    configuration's ``learning_map_inv`` (SemanticKITTI's by default).
    """
    if (raw_labels is None) == (train_ids is None):
        raise ValueError("give exactly one of raw_labels and train_ids")
    if raw_labels is None:
        raw_labels = (label_config or load_label_config("semantic-kitti")).unmap(train_ids)
    paths = frame_paths(root, sequence, frame)
    path = sequence_dir(root, sequence) / "predictions" / f"{paths.frame}.label"
    write_label(path, raw_labels)
    return path
