"""Torch data sets producing the per-sample dicts of docs/architecture.md, and their ``collate``.

* :class:`FusionDataset` — lidar (+ camera and projection mapping) samples from a SemanticKITTI
  layout root (SemanticKITTI itself and the synthetic set) or a PandaSet root. ``purpose``
  ``"lidar"`` leaves the camera out; ``"fusion"`` adds ``camera_image`` and ``mapping``.
* :class:`CameraDataset` — camera image + camera labels: the synthetic set's rendered labels
  (``image_2_labels``) or the KITTI semantic benchmark (``data.camera_root``).
* :func:`collate` — stacks fixed-size tensors and pads per-point arrays to the batch maximum.
* :func:`build_dataset` — the factory the training engine calls.

Camera images are brought to ``data.camera_image`` by :func:`~.transforms.fit_camera` (top-left
anchored crop / pad), so pixel coordinates, calibration and projected points are unchanged.
Augmentation randomness is drawn from torch's RNG, so ``torch.manual_seed`` and DataLoader
worker seeding make it reproducible and different per worker.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import DataError
from ..geometry.calibration import load_kitti_calib
from ..geometry.camera import project_to_image, projection_mapping
from ..geometry.spherical import (
    SEMANTIC_KITTI_MEANS, SEMANTIC_KITTI_STDS, SphericalProjection, normalise_range_image, spherical_projection,
)
from ..specs import Crop
from . import kitti_semantic, pandaset
from ._io import file_problem, read_image, read_rgb, require_file
from .config import DataConfig, range_view_geometry
from .label_config import DATASET_LABEL_CONFIG, LabelConfig, load_label_config
from .semantic_kitti import (
    POINT_BYTES, FramePaths, list_frames, non_finite_points, read_label, read_scan, sequence_dir,
)
from .synthetic.writer import read_stats
from .transforms import (
    augment_camera, augment_options, check_camera_size, fit_camera, flip_pixels, flip_projection, normalise_camera,
    random_range_crop,
)

PURPOSES = ("fusion", "lidar", "camera")
#: Per-point keys padded by :func:`collate`, with their padding value.
POINT_KEYS = {"proj_x": 0, "proj_y": 0, "unproj_range": 0.0, "point_labels": 0, "point_in_fov": False}


_stage_times: dict[str, float] | None = None


@contextmanager
def record_stage_times() -> Iterator[dict[str, float]]:
    """Within the block, the fusion data set adds the seconds each stage of a sample takes (read,
    image decode, projection, camera + mapping, augmentation, normalisation) and :func:`collate`
    its own, in this process, into the yielded dict; for ``benchmarks/bench_data.py``."""
    global _stage_times
    _stage_times = times = {}
    try:
        yield times
    finally:
        _stage_times = None


@contextmanager
def _stage(name: str) -> Iterator[None]:
    if _stage_times is None:
        yield
        return
    start = time.perf_counter()
    yield
    _stage_times[name] = _stage_times.get(name, 0.0) + time.perf_counter() - start


def _rng() -> np.random.Generator:
    """A numpy generator seeded from torch's RNG (per DataLoader worker, reproducible)."""
    return np.random.default_rng(int(torch.randint(0, 2**62, (1,)).item()))


def normalisation(config: DataConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Range-image means / stds: the recipe's, else ``ROOT/stats.json``, else SemanticKITTI's."""
    if config.range_image.means is not None:
        return tuple(config.range_image.means), tuple(config.range_image.stds)
    stats = read_stats(config.root)
    if stats is not None:
        return tuple(stats["means"]), tuple(stats["stds"])
    if config.dataset == "synthetic":
        warnings.warn(f"{Path(config.root) / 'stats.json'} is missing (an interrupted `pyfu data synth`?); "
                      "normalising with the SemanticKITTI constants", stacklevel=2)
    return SEMANTIC_KITTI_MEANS, SEMANTIC_KITTI_STDS


#: ``camera_view(indices)`` -> ``(pixels_uv, in_view)`` of the points at ``indices`` (all when None):
#: continuous pixel positions (NaN out of view) in the camera image at its original size.
CameraView = Callable[[np.ndarray | None], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class _Frame:
    """One loaded frame, before projection: points in the sensor frame and what the camera sees.

    The camera projection is a function, so a sample projects only the points it needs: every
    point when per-point arrays are wanted, else only the range pixels' winners in the overlap.
    """

    points: np.ndarray
    labels: np.ndarray                # training ids per point
    image: np.ndarray | None          # RGB uint8, original size
    camera_view: CameraView | None    # None: no camera geometry
    meta: dict[str, Any]


def _kitti_camera_view(points: np.ndarray, calib: Any, image_hw: tuple[int, int]) -> CameraView:
    def view(indices: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        chosen = points[:, :3] if indices is None else points[indices, :3]
        return project_to_image(chosen, calib.P2, calib.Tr, image_hw)
    return view


def _precomputed_camera_view(uv: np.ndarray, in_view: np.ndarray) -> CameraView:
    def view(indices: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        return (uv, in_view) if indices is None else (uv[indices], in_view[indices])
    return view


class _KittiLayoutSource:
    """Frames of a SemanticKITTI-layout root (SemanticKITTI and synthetic).

    ``require_labels`` (training splits) refuses a sequence without its ``labels/`` folder and
    a frame without its label file; otherwise a frame without labels reads as unlabelled (0).
    """

    def __init__(self, root: Path, sequences: Sequence[str], labels: LabelConfig, camera: bool,
                 require_labels: bool = False) -> None:
        self.root, self.labels, self.camera, self.require_labels = root, labels, camera, require_labels
        self.frames: list[FramePaths] = []
        self._calib: dict[str, Any] = {}
        empty = []
        for seq in sequences:
            found = list_frames(root, seq)
            if not found:
                empty.append(str(sequence_dir(root, seq) / "velodyne"))
            if require_labels and not (sequence_dir(root, seq) / "labels").is_dir():
                raise DataError(f"{sequence_dir(root, seq) / 'labels'}: label folder of training sequence {seq} "
                                "is missing; training needs labels (without them every loss would be 0)")
            self.frames += found
        _report_empty_folders(empty, "*.bin scans", bool(self.frames))

    def problem(self, frame: FramePaths) -> str | None:
        """Cheap checks from file sizes and existence; a message naming the file, or None."""
        message = file_problem(frame.scan, "scan file")
        if message:
            return message
        size = frame.scan.stat().st_size
        if size % POINT_BYTES:
            return f"{frame.scan}: size {size} bytes is not a multiple of {POINT_BYTES} (truncated scan?)"
        if frame.label.exists() or self.require_labels:
            message = file_problem(frame.label, "label file")
            if message:
                return message
            if frame.label.stat().st_size != size // POINT_BYTES * 4:
                return f"{frame.label}: {frame.label.stat().st_size // 4} labels for a scan of {size // POINT_BYTES} points"
        # The camera's files are needed for fusion samples; lidar samples use them when present.
        for path, what in ((frame.calib, "calibration file"), (frame.image, "camera image")):
            if self.camera or path.exists():
                message = file_problem(path, what)
                if message:
                    return message
        return None

    def is_empty(self, frame: FramePaths) -> bool:
        """A scan of zero points (valid in the KITTI layout)."""
        return frame.scan.stat().st_size == 0

    def calib(self, frame: FramePaths):
        if frame.sequence not in self._calib:
            self._calib[frame.sequence] = load_kitti_calib(frame.calib)
        return self._calib[frame.sequence]

    def load(self, index: int, *, image: bool, geometry: bool) -> _Frame:
        """Frame ``index``; ``image`` decodes the camera image, ``geometry`` (or ``image``) gives
        the camera projection when calibration and image are there (lidar samples read the image
        size from the PNG header, without decoding it)."""
        frame = self.frames[index]
        with _stage("read scan + labels"):
            points = read_scan(frame.scan)
            if frame.label.exists():
                semantic, _ = read_label(frame.label, len(points))
                labels = self.labels.map_labels(semantic, source=frame.label, strict=True)
            else:
                labels = np.zeros(len(points), dtype=np.int64)
        rgb = view = None
        if image:
            with _stage("image decode"):
                rgb = read_rgb(frame.image)
            view = _kitti_camera_view(points, self.calib(frame), rgb.shape[:2])
        elif geometry and frame.calib.is_file() and frame.image.is_file():
            view = _kitti_camera_view(points, self.calib(frame), _png_size(frame.image))
        meta = {"sequence": frame.sequence, "frame": frame.frame, "scan": str(frame.scan),
                "label": str(frame.label), "image": str(frame.image)}
        return _Frame(points, labels, rgb, view, meta)


def _png_size(path: Path) -> tuple[int, int]:
    """``(height, width)`` from a PNG's header."""
    with open(require_file(path, "camera image"), "rb") as handle:
        header = handle.read(24)
    if len(header) < 24 or header[:8] != b"\x89PNG\r\n\x1a\n":
        raise DataError(f"{path}: not a PNG image")
    return int.from_bytes(header[20:24], "big"), int.from_bytes(header[16:20], "big")


class _PandaSetSource:
    """Frames of a PandaSet root (``ROOT/SEQ/...``)."""

    def __init__(self, root: Path, sequences: Sequence[str], labels: LabelConfig, camera: bool, camera_name: str) -> None:
        self.root, self.labels, self.camera, self.camera_name = root, labels, camera, camera_name
        self.frames: list[tuple[str, int]] = []
        empty = []
        for seq in sequences:
            found = [(str(seq), i) for i in pandaset.list_frames(root / str(seq))]
            if not found:
                empty.append(str(root / str(seq) / "lidar"))
            self.frames += found
        _report_empty_folders(empty, "*.pkl.gz sweeps", bool(self.frames))

    def problem(self, frame: tuple[str, int]) -> str | None:
        files = pandaset.frame_files(self.root / frame[0], frame[1], self.camera_name)
        needed = ["lidar", "lidar_poses", "semseg"] + (["image", "intrinsics", "camera_poses"] if self.camera else [])
        for key in needed:
            message = file_problem(files[key], "file")
            if message:
                return message
        return None

    def is_empty(self, frame: tuple[str, int]) -> bool:
        """PandaSet sweeps are never read empty from their sizes (gzip); an empty one loads as 0 points."""
        return False

    def load(self, index: int, *, image: bool, geometry: bool) -> _Frame:
        """Frame ``index`` (see :meth:`_KittiLayoutSource.load`); lidar samples with ``geometry``
        load the camera too when it is there: point_in_fov needs its geometry."""
        seq, i = self.frames[index]
        files = pandaset.frame_files(self.root / seq, i, self.camera_name)
        camera = image or (geometry and files["image"].is_file() and files["camera_poses"].is_file())
        data = pandaset.load_frame(self.root / seq, i, camera=self.camera_name if camera else None)
        labels = self.labels.map_labels(data.raw_labels, source=data.paths["semseg"], strict=True)
        meta = {"sequence": seq, "frame": f"{i:02d}", "scan": data.paths["lidar"],
                "label": data.paths["semseg"], "image": data.paths["image"]}
        view = None if data.pixels_uv is None else _precomputed_camera_view(data.pixels_uv, data.in_view)
        return _Frame(data.points, labels, data.image if image else None, view, meta)


def _report_empty_folders(empty: list[str], what: str, any_found: bool) -> None:
    """No scans at all is a :class:`DataError` naming the folders; some empty folders, a warning."""
    if not empty:
        return
    message = f"no {what} in {', '.join(empty)}"
    if not any_found:
        raise DataError(message)
    warnings.warn(message, stacklevel=3)


def _checked(items: list, problem, skip: bool, what: str) -> list:
    """Keep the items without a problem; raise on the first problem unless ``skip``."""
    kept, bad = [], []
    for item in items:
        message = problem(item)
        if message is None:
            kept.append(item)
        elif skip:
            bad.append(message)
        else:
            raise DataError(message)
    if bad:
        if not kept:
            raise DataError(f"all {len(items)} {what} sample(s) are bad (data.skip_bad_samples); first: {bad[0]}")
        warnings.warn(f"skipped {len(bad)} bad {what} sample(s) of {len(items)}; first: {bad[0]}", stacklevel=3)
    return kept


def _without_empty_scans(frames: list, is_empty, what: str) -> list:
    """Training batches skip zero-point scans (valid data, but nothing to learn), with one warning."""
    kept = [f for f in frames if not is_empty(f)]
    if len(kept) < len(frames):
        first = next(f for f in frames if is_empty(f))
        name = getattr(first, "scan", first)
        if not kept:
            raise DataError(f"every scan of the {what} training split has 0 points (first: {name})")
        warnings.warn(f"skipped {len(frames) - len(kept)} empty scan(s) (0 points) of the {what} training split; "
                      f"first: {name}", stacklevel=3)
    return kept


def _usable(frame: _Frame) -> _Frame:
    """The read-time rule for points with a NaN or infinite coordinate or remission: they move to
    the origin (so, like any point without a range, they claim no range-view pixel), get label 0
    (not trained on, not counted in metrics) and are out of the camera's view; one warning per
    scan names the file. Predictions give every point without a range label 0."""
    bad = non_finite_points(frame.points, frame.meta["scan"], "they claim no range-view pixel, are ignored in "
                            "training and metrics, and are predicted as unlabeled (0)")
    if not bad.any():
        return frame
    points = frame.points.copy()
    points[bad] = 0.0
    labels = np.where(bad, 0, frame.labels)
    original_view = frame.camera_view
    view_of_usable = None
    if original_view is not None:
        def view_of_usable(indices: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
            uv, in_view = original_view(indices)
            hidden = bad if indices is None else bad[indices]
            return np.where(hidden[:, None], np.nan, uv), in_view & ~hidden
    return replace(frame, points=points, labels=labels, camera_view=view_of_usable)


class FusionDataset(Dataset):
    """Range-view samples (``purpose="lidar"``) or fusion samples (``"fusion"``) of one split.

    ``augment``: ``flip`` (probability; range view, camera and mapping together) and, for the
    lidar purpose only, ``crop`` (random range-view window ``(h, w)``).

    Bad files found from sizes and existence at construction (truncated scan, label count
    mismatch, missing image or calibration, a directory in place of a file) raise
    :class:`DataError` naming the file, or, with ``data.skip_bad_samples``, are skipped with one
    counted warning; so are scan folders without scans and (``training``) a sequence without
    labels. Faults only visible when a sample is read (an undecodable image, a label id outside
    the learning map) raise :class:`DataError` naming the file from ``__getitem__``.
    ``training`` also skips zero-point scans with a warning; NaN / inf points follow
    :func:`_usable`. ``per_point`` False leaves out the per-point arrays (training batches).
    """

    def __init__(self, config: DataConfig, sequences: Sequence[str], purpose: str = "fusion",
                 augment: Mapping | None = None, root: str | Path | None = None, training: bool = False,
                 per_point: bool = True) -> None:
        if purpose not in ("fusion", "lidar"):
            raise ValueError(f"FusionDataset purpose must be 'fusion' or 'lidar', got {purpose!r}")
        self.config, self.purpose, self.per_point = config, purpose, per_point
        self.augment = augment_options(augment)
        if purpose == "fusion" and self.augment["crop"] is not None:
            raise ValueError("no random crop in the fusion stage: the overlap crop is fixed (data.overlap)")
        self.root = Path(root if root is not None else config.root)
        self.labels = load_label_config(config.label_config or DATASET_LABEL_CONFIG[config.dataset])
        camera = purpose == "fusion"
        if not self.root.is_dir():
            raise DataError(f"{self.root}: data set root is missing")
        if config.dataset == "pandaset":
            self.source: Any = _PandaSetSource(self.root, sequences, self.labels, camera, config.camera_name)
        else:
            self.source = _KittiLayoutSource(self.root, sequences, self.labels, camera, require_labels=training)
        self.source.frames = _checked(self.source.frames, self.source.problem, config.skip_bad_samples, config.dataset)
        if training:
            self.source.frames = _without_empty_scans(self.source.frames, self.source.is_empty, config.dataset)
        self.means, self.stds = normalisation(config)
        self.crop: Crop = config.overlap.crop()
        self.geometry = range_view_geometry(config)
        ri = config.range_image
        if not self.crop.fits((ri.height, ri.width)):
            raise DataError(f"data.overlap {self.crop} does not fit the {ri.height}x{ri.width} range image")

    def __len__(self) -> int:
        return len(self.source.frames)

    def project(self, points: np.ndarray) -> SphericalProjection:
        """Spherical projection with the configured range view."""
        ri = self.config.range_image
        return spherical_projection(points[:, :3], points[:, 3], height=ri.height, width=ri.width,
                                    fov_up=ri.fov_up_deg, fov_down=ri.fov_down_deg, **self.geometry)

    def __getitem__(self, index: int) -> dict[str, Any]:
        fusion = self.purpose == "fusion"
        frame = _usable(self.source.load(index, image=fusion, geometry=self.per_point))
        rng = _rng() if (self.augment["flip"] or self.augment["crop"]) else None
        with _stage("spherical projection"):
            proj = self.project(frame.points)
        hw = (self.config.camera_image.height, self.config.camera_image.width)
        with _stage("augmentation (flip, crop)"):
            if frame.image is not None:
                check_camera_size(frame.image.shape, hw, frame.meta.get("image", "camera image"))
            image = None if frame.image is None else fit_camera(frame.image, None, hw)[0]
            flipped = bool(rng is not None and self.augment["flip"] and rng.random() < self.augment["flip"])
            if flipped:
                proj = flip_projection(proj, self.geometry["forward"])
                if image is not None:
                    image = np.ascontiguousarray(image[:, ::-1])
        with _stage("labels + normalisation"):
            # Empty pixels (index -1) read the appended 0: no special case for a scan of 0 points.
            range_labels = np.append(frame.labels, 0)[proj.index_image]
            range_image = normalise_range_image(proj, self.means, self.stds)
            camera_image = None if image is None else normalise_camera(image)
        window = None
        if self.purpose == "lidar" and self.augment["crop"] is not None:
            window = random_range_crop(proj.height, proj.width, self.augment["crop"], rng)
            rows = slice(window.top, window.top + window.height)
            cols = slice(window.left, window.left + window.width)
            range_image, range_labels = range_image[:, rows, cols], range_labels[rows, cols]
        sample: dict[str, Any] = {
            "range_image": torch.from_numpy(np.ascontiguousarray(range_image)),
            "range_labels": torch.from_numpy(np.ascontiguousarray(range_labels, dtype=np.int64)),
            "meta": frame.meta,
        }
        with _stage("camera projection + mapping"):
            uv = in_view = None
            if self.per_point:
                if frame.camera_view is not None:
                    uv, in_view = _camera_pixels(frame.camera_view, None, hw, flipped)
                sample.update(_per_point(proj, frame.labels, in_view, window))
            else:
                sample["num_points"] = torch.tensor(proj.num_points)  # collate stacks it to the batch's (B,)
            if fusion:
                if uv is None:
                    # Only the pixels' winners inside the overlap crop reach the mapping.
                    crop_index = proj.index_image[self.crop.top:self.crop.top + self.crop.height,
                                                  self.crop.left:self.crop.left + self.crop.width]
                    winners = crop_index[crop_index >= 0]
                    uv = np.full((proj.num_points, 2), np.nan)
                    in_view = np.zeros(proj.num_points, dtype=bool)
                    uv[winners], in_view[winners] = _camera_pixels(frame.camera_view, winners, hw, flipped)
                sample["camera_image"] = camera_image
                sample["mapping"] = torch.from_numpy(projection_mapping(proj, uv, in_view, self.crop, hw))
        return sample


def _camera_pixels(view: CameraView, indices: np.ndarray | None, hw: tuple[int, int], flipped: bool
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions and in-view flags in the camera image brought to ``hw`` (and mirrored)."""
    uv, in_view = view(indices)
    # Points beyond the configured image size fall on cut-off pixels: not in view.
    inside = np.nan_to_num(uv, nan=-1.0)
    in_view = in_view & (inside[:, 0] < hw[1]) & (inside[:, 1] < hw[0])
    if flipped:
        uv = flip_pixels(uv, hw[1])
    return uv, in_view


def _per_point(proj: SphericalProjection, labels: np.ndarray, in_view: np.ndarray | None,
               window: Crop | None) -> dict[str, torch.Tensor]:
    """The per-point arrays of evaluation and prediction samples (``POINT_KEYS``)."""
    proj_x, proj_y, point_labels = proj.proj_x, proj.proj_y, labels
    if window is not None:
        inside = ((proj_x >= window.left) & (proj_x < window.left + window.width)
                  & (proj_y >= window.top) & (proj_y < window.top + window.height))
        proj_x = np.clip(proj_x - window.left, 0, window.width - 1)
        proj_y = np.clip(proj_y - window.top, 0, window.height - 1)
        point_labels = np.where(inside, point_labels, 0)
    return {
        "proj_x": torch.from_numpy(proj_x.astype(np.int64, copy=False)),
        "proj_y": torch.from_numpy(proj_y.astype(np.int64, copy=False)),
        "unproj_range": torch.from_numpy(proj.unproj_range.astype(np.float32, copy=False)),
        "point_labels": torch.from_numpy(point_labels.astype(np.int64, copy=False)),
        "point_in_fov": torch.from_numpy(in_view) if in_view is not None
        else torch.zeros(proj.num_points, dtype=torch.bool),
    }


class CameraDataset(Dataset):
    """Camera images and camera training ids of one split.

    With ``data.camera_root`` set: the KITTI semantic benchmark (Cityscapes classes + ignore,
    images 0-149 train / 150-199 valid). Otherwise the data set's own camera labels: the synthetic
    set's ``image_2_labels/*.png`` (raw SemanticKITTI ids, mapped by its label configuration).
    ``augment``: ``flip``, ``blur``, ``crop`` (output size ``(h, w)``), ``rotation_deg``.
    Without a crop the image is brought to ``data.camera_image``.
    """

    def __init__(self, config: DataConfig, split: str, augment: Mapping | None = None) -> None:
        self.config = config
        self.augment = augment_options(augment)
        if config.camera_root:
            self.items = kitti_semantic.list_pairs(config.camera_root, split)
            self.labels = load_label_config("cityscapes")
            self.kind = "kitti_semantic"
        else:
            if config.dataset != "synthetic":
                raise DataError(f"{config.root}: the {config.dataset} data set has no camera labels; set "
                                "data.camera_root to a KITTI semantic segmentation folder for the camera stage")
            self.labels = load_label_config(config.label_config or DATASET_LABEL_CONFIG[config.dataset])
            sequences = config.train_sequences if split == "train" else config.valid_sequences
            frames = [f for seq in sequences for f in list_frames(config.root, seq)]
            self.items = [(f.image, f.camera_label) for f in frames]
            self.kind = "kitti_layout"
        self.items = _checked(self.items, self._problem, config.skip_bad_samples, "camera")

    @staticmethod
    def _problem(item: tuple[Path, Path]) -> str | None:
        for path in item:
            if not Path(path).is_file():
                return f"{path}: {'camera image' if path == item[0] else 'camera label image'} is missing"
        return None

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict[str, Any]:
        image_path, label_path = self.items[index]
        if self.kind == "kitti_semantic":
            image, labels = kitti_semantic.read_pair(image_path, label_path)
        else:
            image = read_rgb(image_path)
            raw = read_image(label_path, cv2.IMREAD_UNCHANGED)
            if raw.shape != image.shape[:2]:
                raise DataError(f"{label_path}: label size {raw.shape} differs from image size {image.shape[:2]}")
            labels = self.labels.map_labels(raw, source=label_path, strict=True)
        if self.kind != "kitti_semantic":  # the benchmark's images differ in size and are padded (documented)
            check_camera_size(image.shape, (self.config.camera_image.height, self.config.camera_image.width),
                              image_path)
        a = self.augment
        if a["flip"] or a["blur"] or a["crop"] is not None or a["rotation_deg"]:
            image, labels = augment_camera(image, labels, _rng(), flip=a["flip"], blur=a["blur"],
                                           crop=a["crop"], rotation_deg=a["rotation_deg"])
        if a["crop"] is None:
            image, labels = fit_camera(image, labels, (self.config.camera_image.height, self.config.camera_image.width))
        return {
            "camera_image": normalise_camera(image),
            "camera_labels": torch.from_numpy(np.ascontiguousarray(labels, dtype=np.int64)),
            "meta": {"image": str(image_path), "label": str(label_path)},
        }


def collate(samples: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Batch samples: stack tensors, pad per-point arrays to the longest scan, add ``num_points``."""
    with _stage("collate"):
        return _collate(samples)


def _collate(samples: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    if not samples:
        raise ValueError("collate needs at least one sample")
    keys = set(samples[0])
    for sample in samples[1:]:
        if set(sample) != keys:
            raise ValueError(f"samples disagree on their keys: {sorted(keys ^ set(sample))}")
    batch: dict[str, Any] = {}
    point_keys = [k for k in POINT_KEYS if k in keys]
    if point_keys:
        counts = [int(s[point_keys[0]].shape[0]) for s in samples]
        longest = max(counts)
        for key in point_keys:
            out = _batch_tensor((len(samples), longest), samples[0][key].dtype)
            out.fill_(POINT_KEYS[key])
            for i, sample in enumerate(samples):
                out[i, :counts[i]] = sample[key]
            batch[key] = out
        batch["num_points"] = torch.tensor(counts, dtype=torch.int64)
    for key in sorted(keys - set(point_keys) - {"meta"}):
        first = samples[0][key]
        out = _batch_tensor((len(samples), *first.shape), first.dtype)
        batch[key] = torch.stack([s[key] for s in samples], out=out)
    batch["meta"] = [s.get("meta", {}) for s in samples]
    return batch


def _batch_tensor(shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    """An uninitialised batch tensor; in a DataLoader worker it is allocated in shared memory,
    so sending it to the main process moves no data (torch would otherwise copy it there)."""
    if torch.utils.data.get_worker_info() is None:
        return torch.empty(shape, dtype=dtype)
    numel = math.prod(shape)
    storage = torch.UntypedStorage._new_shared(numel * torch.empty((), dtype=dtype).element_size())
    return torch.empty(0, dtype=dtype).set_(storage, 0, shape)


def build_dataset(data_config: DataConfig, split: str, purpose: str, augment: Mapping | None = None) -> Dataset:
    """The data set of ``split`` (``train`` / ``valid``) for a stage's ``purpose``
    (``fusion`` / ``lidar`` / ``camera``), with the stage's augmentations (None for evaluation)."""
    if split not in ("train", "valid"):
        raise ValueError(f"split must be 'train' or 'valid', got {split!r}")
    if purpose not in PURPOSES:
        raise ValueError(f"purpose must be one of {PURPOSES}, got {purpose!r}")
    if purpose == "camera":
        return CameraDataset(data_config, split, augment)
    sequences = data_config.train_sequences if split == "train" else data_config.valid_sequences
    # Training batches (the train split with a stage's augmentation) are trained on range-view
    # pixels only: their samples leave out the per-point arrays, which evaluation needs.
    batches_for_training = split == "train" and augment is not None
    return FusionDataset(data_config, sequences, purpose, augment, training=split == "train",
                         per_point=not batches_for_training)
