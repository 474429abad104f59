"""KITTI calibration (``calib.txt``) and odometry poses (``poses.txt``): parse and write.

``calib.txt`` has one ``KEY: v1 ... v12`` line per matrix, each a 3x4 row-major matrix:
``P0``..``P3`` (camera projection matrices of the rectified cameras) and ``Tr`` (velodyne to
camera 0; raw KITTI spells it ``Tr_velo_to_cam``). Unknown keys are ignored so files with
extra entries (``Tr_imu_to_velo``, ``calib_time`` ...) still load.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError

PathLike = str | os.PathLike

_REQUIRED = ("P0", "P1", "P2", "P3", "Tr")
_ALIASES = {"Tr_velo_to_cam": "Tr", "Tr_velo_cam": "Tr"}


def _to_homogeneous(matrix_3x4: np.ndarray) -> np.ndarray:
    out = np.eye(4, dtype=np.float64)
    out[:3, :4] = matrix_3x4
    return out


@dataclass(frozen=True, eq=False)
class KittiCalibration:
    """Calibration of one KITTI sequence: 3x4 projection matrices and the 4x4 velodyne->camera ``Tr``."""

    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    Tr: np.ndarray
    path: str = ""

    @property
    def velo_to_image(self) -> np.ndarray:
        """The 3x4 matrix ``P2 @ Tr`` taking homogeneous lidar points to homogeneous image-2 pixels."""
        return self.P2 @ self.Tr


def _parse_floats(text: str, path: PathLike, lineno: int, key: str) -> np.ndarray:
    parts = text.split()
    if len(parts) != 12:
        raise DataError(f"{path}: line {lineno}: {key} has {len(parts)} values, expected 12 (a 3x4 matrix)")
    try:
        values = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError as error:
        raise DataError(f"{path}: line {lineno}: {key}: unreadable number ({error})") from None
    if not np.all(np.isfinite(values)):
        raise DataError(f"{path}: line {lineno}: {key}: non-finite value")
    return values.reshape(3, 4)


def _read_text(path: PathLike) -> str:
    try:
        return Path(path).read_text()
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as error:
        raise DataError(f"{path}: cannot read ({error})") from None


def parse_kitti_calib_text(text: str, path: PathLike = "<calib>") -> KittiCalibration:
    """Parse the content of a ``calib.txt``; ``path`` is only used in error messages."""
    found: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep:
            raise DataError(f"{path}: line {lineno}: expected 'KEY: values', got {line.strip()[:40]!r}")
        key = _ALIASES.get(key, key)
        if key not in _REQUIRED:
            continue  # extra entries of raw KITTI files are not needed here
        if key in found:
            raise DataError(f"{path}: line {lineno}: duplicate key {key}")
        found[key] = _parse_floats(rest, path, lineno, key)
    missing = [k for k in _REQUIRED if k not in found]
    if missing:
        raise DataError(f"{path}: missing calibration key(s) {', '.join(missing)}")
    check_camera_matrices(found["P2"].reshape(3, 4), found["Tr"].reshape(3, 4), path)
    return KittiCalibration(
        P0=found["P0"], P1=found["P1"], P2=found["P2"], P3=found["P3"],
        Tr=_to_homogeneous(found["Tr"]), path=str(path),
    )


def check_camera_matrices(p2: np.ndarray, tr: np.ndarray, path: PathLike) -> None:
    """Refuse a ``P2`` or ``Tr`` that cannot be a camera: a singular (e.g. all-zero) matrix, a
    non-positive focal length, a ``Tr`` whose 3x3 part is not a rotation."""
    k = p2[:, :3]
    if abs(np.linalg.det(k)) < 1e-9:
        raise DataError(f"{path}: P2 is singular (its left 3x3 block has determinant {np.linalg.det(k):.3g}): "
                        f"{_format_row(p2)}")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise DataError(f"{path}: P2 has a non-positive focal length (fx {k[0, 0]:g}, fy {k[1, 1]:g})")
    rotation = tr[:, :3]
    if abs(np.linalg.det(rotation)) < 1e-9:
        raise DataError(f"{path}: Tr is singular (its rotation block has determinant "
                        f"{np.linalg.det(rotation):.3g}): {_format_row(tr)}")
    error = float(np.abs(rotation @ rotation.T - np.eye(3)).max())
    if error > 1e-2:
        raise DataError(f"{path}: Tr's 3x3 block is not a rotation (R Rᵀ differs from I by up to {error:.3g})")


def load_kitti_calib(path: PathLike) -> KittiCalibration:
    """Read a KITTI ``calib.txt``; any problem raises :class:`DataError` naming the file and line."""
    return parse_kitti_calib_text(_read_text(path), path)


def _format_row(matrix: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(matrix, dtype=np.float64).reshape(-1))


def write_kitti_calib(
    path: PathLike,
    calib: KittiCalibration | None = None,
    *,
    P0: np.ndarray | None = None,
    P1: np.ndarray | None = None,
    P2: np.ndarray | None = None,
    P3: np.ndarray | None = None,
    Tr: np.ndarray | None = None,
) -> None:
    """Write a ``calib.txt`` from a calibration, or from matrices (missing ``P*`` default to ``P2``)."""
    if calib is not None:
        mats = {"P0": calib.P0, "P1": calib.P1, "P2": calib.P2, "P3": calib.P3, "Tr": calib.Tr}
    else:
        if P2 is None or Tr is None:
            raise ValueError("write_kitti_calib needs a calibration or at least P2 and Tr")
        mats = {"P0": P0 if P0 is not None else P2, "P1": P1 if P1 is not None else P2,
                "P2": P2, "P3": P3 if P3 is not None else P2, "Tr": Tr}
    lines = []
    for key in _REQUIRED:
        m = np.asarray(mats[key], dtype=np.float64)
        if m.shape == (4, 4):
            m = m[:3]  # the file stores the top 3 rows of a homogeneous transform
        if m.shape != (3, 4):
            raise ValueError(f"{key} must be 3x4 (or 4x4 for Tr), got {m.shape}")
        lines.append(f"{key}: {_format_row(m)}")
    Path(path).write_text("\n".join(lines) + "\n")


def load_poses(path: PathLike) -> np.ndarray:
    """Read a KITTI ``poses.txt`` (12 floats per line, 3x4 row-major) into ``N x 4 x 4`` float64."""
    text = _read_text(path)
    poses = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        poses.append(_to_homogeneous(_parse_floats(line, path, lineno, "pose")))
    if not poses:
        return np.zeros((0, 4, 4), dtype=np.float64)
    return np.stack(poses)


def write_poses(path: PathLike, poses: Iterable[np.ndarray] | np.ndarray) -> None:
    """Write ``N x 4 x 4`` (or ``N x 3 x 4``) poses as a KITTI ``poses.txt``."""
    lines = [_format_row(np.asarray(p)[:3, :4]) for p in poses]
    Path(path).write_text("".join(line + "\n" for line in lines))
