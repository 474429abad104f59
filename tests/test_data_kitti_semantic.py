"""KITTI semantic segmentation benchmark layout: split, Cityscapes mapping, CameraDataset."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pyfu_registry.data import kitti_semantic
from pyfu_registry.data.config import DataConfig
from pyfu_registry.data.datasets import build_dataset, collate
from pyfu_registry.errors import DataError


def write_fixture(root, indices=(0, 1, 149, 150, 199), hw=(40, 70)):
    images, labels = root / "training" / "image_2", root / "training" / "semantic"
    images.mkdir(parents=True)
    labels.mkdir(parents=True)
    for i in indices:
        cv2.imwrite(str(images / f"{i:06d}_10.png"), np.full((*hw, 3), i % 255, dtype=np.uint8))
        label = np.zeros(hw, dtype=np.uint8)
        label[:, :10] = 7       # road -> 1
        label[:, 10:20] = 26    # car -> 14
        label[:, 20:30] = 9     # parking: not a Cityscapes training class -> 0
        label[:, 30:] = 23      # sky -> 11
        cv2.imwrite(str(labels / f"{i:06d}_10.png"), label)
    return root


def test_split_and_mapping(tmp_path):
    write_fixture(tmp_path)
    train = kitti_semantic.list_pairs(tmp_path, "train")
    valid = kitti_semantic.list_pairs(tmp_path, "valid")
    assert [p[0].name for p in train] == ["000000_10.png", "000001_10.png", "000149_10.png"]
    assert [p[0].name for p in valid] == ["000150_10.png", "000199_10.png"]
    image, labels = kitti_semantic.read_pair(*train[0])
    assert image.shape == (40, 70, 3) and labels.dtype == np.int64
    assert labels[0, [0, 15, 25, 50]].tolist() == [1, 14, 0, 11]


def test_camera_dataset_with_camera_root(tmp_path):
    write_fixture(tmp_path / "kitti")
    config = DataConfig.model_validate({"dataset": "semantic_kitti", "root": str(tmp_path / "none"),
                                        "camera_root": str(tmp_path / "kitti"),
                                        "camera_image": {"height": 48, "width": 64}})
    valid = build_dataset(config, "valid", "camera")
    batch = collate([valid[0], valid[1]])
    assert batch["camera_image"].shape == (2, 3, 48, 64)
    assert batch["camera_labels"].shape == (2, 48, 64)
    assert (batch["camera_labels"][:, 40:] == 0).all()   # padded rows are ignore
    train = build_dataset(config, "train", "camera", {"flip": 0.5, "crop": (32, 32), "rotation_deg": 5, "blur": 0.5})
    sample = train[0]
    assert sample["camera_image"].shape == (3, 32, 32)
    assert set(sample["camera_labels"].unique().tolist()) <= {0, 1, 11, 14}


def test_errors_name_files(tmp_path):
    write_fixture(tmp_path)
    (tmp_path / "training" / "semantic" / "000001_10.png").unlink()
    with pytest.raises(DataError, match="000001_10.png"):
        kitti_semantic.read_pair(tmp_path / "training" / "image_2" / "000001_10.png",
                                 tmp_path / "training" / "semantic" / "000001_10.png")
    config = DataConfig.model_validate({"camera_root": str(tmp_path), "camera_image": {"height": 40, "width": 70}})
    with pytest.raises(DataError, match="semantic/000001_10.png"):
        build_dataset(config, "train", "camera")
    with pytest.raises(DataError, match="image_2"):
        kitti_semantic.list_pairs(tmp_path / "nowhere", "train")
