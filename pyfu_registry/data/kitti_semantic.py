"""KITTI semantic segmentation benchmark (camera pretraining): ``training/image_2/*.png`` and
``training/semantic/*.png`` (uint8 Cityscapes label ids), mapped to the 19 Cityscapes training
classes shifted by one (0 = ignore, 1..19 = train id + 1; ``resources/cityscapes.yaml``).

The paper's split of the 200 training images: 0-149 train, 150-199 valid.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ._io import read_image, read_rgb
from .label_config import load_label_config

TRAIN_IMAGES = range(0, 150)
VALID_IMAGES = range(150, 200)


def list_pairs(root: str | Path, split: str) -> list[tuple[Path, Path]]:
    """``(image, label)`` paths of ``split`` (``train`` / ``valid``) that exist on disk, in order."""
    training = Path(root) / "training"
    images = training / "image_2"
    if not images.is_dir():
        raise DataError(f"{images}: KITTI semantic image folder is missing")
    ids = {"train": TRAIN_IMAGES, "valid": VALID_IMAGES}.get(split)
    if ids is None:
        raise ValueError(f"split must be 'train' or 'valid', got {split!r}")
    pairs = []
    for path in sorted(images.glob("*.png")):
        index = int(path.stem.split("_")[0])
        if index in ids:
            pairs.append((path, training / "semantic" / path.name))
    return pairs


def read_pair(image_path: str | Path, label_path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """RGB image (H x W x 3 uint8) and training ids (H x W int64, 0 = ignore)."""
    image = read_rgb(image_path)
    raw = read_image(label_path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2:
        raise DataError(f"{label_path}: expected a single-channel label image, got shape {raw.shape}")
    if raw.shape != image.shape[:2]:
        raise DataError(f"{label_path}: label size {raw.shape} differs from image size {image.shape[:2]}")
    labels = load_label_config("cityscapes").map_labels(raw, source=label_path)
    return image, labels
