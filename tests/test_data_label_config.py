"""Label configurations: SemanticKITTI dev-kit facts, PandaSet grouping, Cityscapes, errors."""

from __future__ import annotations

import numpy as np
import pytest

from pyfu_registry.data.label_config import load_label_config
from pyfu_registry.errors import DataError

KITTI_NAMES = ("unlabeled", "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist",
               "motorcyclist", "road", "parking", "sidewalk", "other-ground", "building", "fence", "vegetation",
               "trunk", "terrain", "pole", "traffic-sign")


def test_semantic_kitti_facts():
    cfg = load_label_config("semantic-kitti")
    assert cfg.class_names == KITTI_NAMES and cfg.num_classes == 20
    raw = np.array([0, 1, 10, 11, 13, 15, 16, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 52, 60, 70, 71, 72,
                    80, 81, 99, 252, 253, 254, 255, 256, 257, 258, 259])
    expected = [0, 0, 1, 2, 5, 3, 5, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 0, 9, 15, 16, 17, 18, 19, 0,
                1, 7, 6, 8, 5, 5, 4, 5]
    assert cfg.map_labels(raw).tolist() == expected
    assert cfg.unmap(np.arange(20)).tolist() == [0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51,
                                                 70, 71, 72, 80, 81]
    assert cfg.ignore[0] and not any(cfg.ignore[1:])
    # colours are RGB (the dev kit stores BGR): car is BGR (245, 150, 100)
    assert tuple(cfg.colours_rgb[1]) == (100, 150, 245)


def test_dataset_names_resolve_and_round_trip():
    cfg = load_label_config("semantic_kitti")
    train = np.arange(20)
    assert np.array_equal(cfg.map_labels(cfg.unmap(train)), train)


def test_unknown_raw_id_strict_names_file(tmp_path):
    cfg = load_label_config("semantic-kitti")
    assert cfg.map_labels(np.array([7, 1000])).tolist() == [0, 0]
    with pytest.raises(DataError, match=r"scan\.label.*\[7, 1000\]"):
        cfg.map_labels(np.array([10, 7, 1000]), source=tmp_path / "scan.label", strict=True)


def test_pandaset_grouping_covers_all_42_classes():
    cfg = load_label_config("pandaset")
    assert cfg.num_classes == 15
    assert cfg.class_names[1:] == ("car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "road",
                                   "road-barriers", "sidewalk", "building", "vegetation", "terrain", "background",
                                   "traffic-sign")
    mapped = cfg.map_labels(np.arange(1, 43), strict=True)
    assert set(mapped.tolist()) == set(range(15))  # every grouped class is reached, plus ignore
    assert cfg.map_labels(np.array([7, 8, 13, 30, 35, 36, 41, 1])).tolist() == [7, 7, 1, 6, 8, 14, 10, 0]
    assert np.array_equal(cfg.map_labels(cfg.unmap(np.arange(15))), np.arange(15))


def test_cityscapes_train_ids_shifted_by_one():
    cfg = load_label_config("cityscapes")
    assert cfg.num_classes == 20
    assert cfg.map_labels(np.array([7, 8, 26, 33, 0, 9])).tolist() == [1, 2, 14, 19, 0, 0]


def test_bad_config_file_names_it(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("labels: {0: a}\nlearning_map: {0: 0}\n")
    with pytest.raises(DataError, match="broken.yaml"):
        load_label_config(path)
    with pytest.raises(DataError, match="missing.yaml"):
        load_label_config(tmp_path / "missing.yaml")
