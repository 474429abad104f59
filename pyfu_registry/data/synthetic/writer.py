"""Write a synthetic data set in the SemanticKITTI layout.

``OUT/sequences/XX/`` gets ``velodyne/NNNNNN.bin``, ``labels/NNNNNN.label`` (raw SemanticKITTI
ids), ``image_2/NNNNNN.png`` (RGB camera 2), ``image_2_labels/NNNNNN.png`` (16-bit PNG of the raw
SemanticKITTI id per camera pixel, 0 = sky / unlabelled; the camera-pretraining labels),
``calib.txt`` (KITTI-like ``P0..P3``, ``Tr``), ``poses.txt`` and ``times.txt``. ``OUT/stats.json``
holds the range-image normalisation (per channel mean and std of range, x, y, z, remission over
all points written) and the generator's parameters. Every file is written atomically.

Deterministic: the scene of a sequence depends on ``(seed, sequence)`` only and the sensor noise
of a frame on ``(seed, sequence, frame)``, so the same arguments give byte-identical files, with
any number of worker processes.
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ...errors import DataError
from ...geometry.calibration import write_kitti_calib, write_poses
from .._io import atomic_path, read_file_bytes, write_image_atomic, write_text_atomic
from ..digest import DIGEST_FILE, write_data_digest
from ..semantic_kitti import frame_paths, sequence_dir, write_label, write_scan
from .camera import kitti_like_calibration, render
from .lidar import ScannerConfig, scan
from .scene import Scene, generate_street

STATS_FILE = "stats.json"


@dataclass(frozen=True)
class SynthConfig:
    """What ``pyfu data synth`` generates."""

    sequences: tuple[str, ...] = ("00", "08")
    scans: int = 100
    seed: int = 0
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    image_hw: tuple[int, int] = (376, 1241)
    step_m: float = 1.0     # ego motion between frames (about 10 Hz at 36 km/h)
    ego_lane_y: float = -2.0


def _sequence_key(sequence: str) -> int:
    return zlib.crc32(str(sequence).encode("utf-8"))


def sequence_scene(config: SynthConfig, sequence: str) -> Scene:
    """The street of one sequence (long enough for all its frames plus the view ahead)."""
    rng = np.random.default_rng([config.seed, _sequence_key(sequence)])
    return generate_street(rng, length=config.scans * config.step_m + 130.0)


def _frame_job(args: tuple) -> tuple[int, np.ndarray]:
    config, sequence, frame, scene, root = args
    rng = np.random.default_rng([config.seed, _sequence_key(sequence), frame])
    ego = (frame * config.step_m, config.ego_lane_y)
    points, labels = scan(scene, ego, config.scanner, rng)
    calib = kitti_like_calibration(config.image_hw)
    rgb, cam_labels = render(scene, np.array([ego[0], ego[1], config.scanner.mount_height_m]), calib, config.image_hw)
    paths = frame_paths(root, sequence, frame)
    write_scan(paths.scan, points)
    write_label(paths.label, labels)
    write_image_atomic(paths.image, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    write_image_atomic(paths.camera_label, cam_labels)
    feats = np.concatenate([np.linalg.norm(points[:, :3], axis=1, keepdims=True), points], axis=1).astype(np.float64)
    moments = np.stack([np.full(5, len(points), dtype=np.float64), feats.sum(axis=0), (feats ** 2).sum(axis=0)])
    return frame, moments


def _write_sequence_files(config: SynthConfig, sequence: str, root: Path) -> None:
    seq = sequence_dir(root, sequence)
    seq.mkdir(parents=True, exist_ok=True)
    calib = kitti_like_calibration(config.image_hw)
    with atomic_path(seq / "calib.txt") as tmp:
        write_kitti_calib(tmp, **calib)
    # KITTI poses are camera-0 poses in the first frame's camera-0 frame: Tr · T_lidar · Tr⁻¹.
    tr, tr_inv = calib["Tr"], np.linalg.inv(calib["Tr"])
    poses = []
    for frame in range(config.scans):
        lidar = np.eye(4)
        lidar[0, 3] = frame * config.step_m
        poses.append(tr @ lidar @ tr_inv)
    with atomic_path(seq / "poses.txt") as tmp:
        write_poses(tmp, poses)
    write_text_atomic(seq / "times.txt", "".join(f"{f * 0.1:.6e}\n" for f in range(config.scans)))


_FRAME_FOLDERS = {"velodyne": ".bin", "labels": ".label", "image_2": ".png", "image_2_labels": ".png"}


def channel_statistics(moments: list[np.ndarray]) -> dict:
    """Per-channel means and stds (range, x, y, z, remission) of a data set from each scan's
    ``3 x 5`` moments (count, sum, sum of squares): the normalisation of ``stats.json``."""
    total = np.sum(moments, axis=0) if moments else np.zeros((3, 5))
    count = np.maximum(total[0], 1.0)
    means = total[1] / count
    stds = np.sqrt(np.maximum(total[2] / count - means ** 2, 1e-12))
    return {"channels": ["range", "x", "y", "z", "remission"], "means": [round(float(v), 6) for v in means],
            "stds": [round(float(v), 6) for v in stds], "num_points": int(total[0][0]), "num_scans": len(moments)}


def clear_for_new_run(root: Path, sequence_dirs: list[Path], frame_folders: dict[str, str], scans: int,
                      overwrite: bool) -> None:
    """Make ``root`` ready for a run of ``scans`` frames per sequence: frame files of an earlier,
    longer run (they would mix with the new ones) are an error, or deleted with ``overwrite``;
    ``stats.json`` is removed, so it marks a finished data set only once written again."""
    def beyond(path: Path, suffix: str) -> bool:  # a numbered frame file past this run's last frame
        stem = path.name[: -len(suffix)]
        return stem.isdigit() and int(stem) >= scans

    stale = sorted(path for seq in sequence_dirs for folder, suffix in frame_folders.items()
                   for path in (seq / folder).glob(f"*{suffix}") if beyond(path, suffix))
    if stale and not overwrite:
        raise DataError(f"{stale[0].parent}: holds {len(stale)} frame file(s) beyond --scans {scans} "
                        "from an earlier run; use an empty output folder or --overwrite")
    for path in stale:
        path.unlink()
    (root / STATS_FILE).unlink(missing_ok=True)
    (root / DIGEST_FILE).unlink(missing_ok=True)


def die_with_parent() -> None:
    """In a worker process: be killed when the parent process dies, however it dies (Linux
    ``PR_SET_PDEATHSIG``; elsewhere :func:`stop_workers` on the parent's way out is all there is)."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler: a SIGTERM ends the worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and kill the pool's worker processes now."""
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.kill()
    for process in processes:
        process.join(timeout=5)


def write_dataset(out: str | Path, config: SynthConfig, *, workers: int = 1, overwrite: bool = False,
                  progress: Callable[[int], None] | None = None) -> dict:
    """Generate and write the data set; returns the content of ``stats.json``.

    ``stats.json`` is removed first and written last, so its presence marks a finished data set.
    Frames of an earlier, longer run in the same sequences are an error (they would mix with
    the new ones), or are deleted with ``overwrite``. ``progress`` is called with the number of
    frames just finished (for a progress bar).
    """
    root = Path(out)
    clear_for_new_run(root, [sequence_dir(root, q) for q in config.sequences], _FRAME_FOLDERS, config.scans, overwrite)
    jobs = []
    for sequence in config.sequences:
        _write_sequence_files(config, sequence, root)
        scene = sequence_scene(config, sequence)
        jobs += [(config, sequence, frame, scene, root) for frame in range(config.scans)]
    moments = []
    if workers > 1:
        pool = ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent)
        try:
            for _, m in pool.map(_frame_job, jobs, chunksize=4):
                moments.append(m)
                if progress:
                    progress(1)
        except BaseException:  # SIGTERM, Ctrl-C, a failed frame: no worker goes on writing
            stop_workers(pool)
            for sequence in config.sequences:  # the killed workers' half-written files
                for tmp in sequence_dir(root, sequence).rglob(".*.tmp*"):
                    tmp.unlink(missing_ok=True)
            raise
        pool.shutdown()
    else:
        for job in jobs:
            moments.append(_frame_job(job)[1])
            if progress:
                progress(1)
    stats = {
        **channel_statistics(moments),
        "generator": {
            "sequences": list(config.sequences), "scans": config.scans, "seed": config.seed,
            "scanner": asdict(config.scanner), "image_hw": list(config.image_hw), "step_m": config.step_m,
        },
    }
    write_text_atomic(root / STATS_FILE, json.dumps(stats, indent=2) + "\n")
    write_data_digest(root)  # the content digest, taken over what was just written
    return stats


def read_stats(root: str | Path) -> dict | None:
    """``ROOT/stats.json`` if present (normalisation written by ``pyfu data synth``), else None.

    Checked on load: ``means`` and ``stds`` hold one finite number per channel (range, x, y, z,
    remission) and every std is positive, so a bad file fails here, naming itself, rather than
    as a NaN loss later.
    """
    path = Path(root) / STATS_FILE
    if not path.exists():
        return None
    try:
        stats = json.loads(read_file_bytes(path, "normalisation statistics"))
    except ValueError as error:
        raise DataError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(stats, dict):
        raise DataError(f"{path}: expected an object with means and stds")
    for key in ("means", "stds"):
        values = stats.get(key)
        if not isinstance(values, list) or len(values) != 5:
            raise DataError(f"{path}: {key} must be a list of 5 numbers (range, x, y, z, remission), got {values!r}")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise DataError(f"{path}: {key} must be finite numbers, got {values!r}")
    if min(stats["stds"]) <= 0:
        raise DataError(f"{path}: stds must be positive (a std of 0 divides by zero), got {stats['stds']!r}")
    return stats


def parse_sequences(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"00,08"`` -> ``("00", "08")``; numbers are zero-padded to two digits."""
    items = text.split(",") if isinstance(text, str) else list(text)
    return tuple(f"{int(s):02d}" if s.strip().isdigit() else s.strip() for s in items if s.strip())
