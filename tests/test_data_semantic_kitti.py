"""SemanticKITTI files: scans, labels, predictions, calibration; errors name the file."""

from __future__ import annotations

import numpy as np
import pytest

from pyfu_registry.data.label_config import load_label_config
from pyfu_registry.data.semantic_kitti import (
    TEST_SEQUENCES, TRAIN_SEQUENCES, VALID_SEQUENCES, frame_paths, list_frames, read_label, read_scan,
    write_label, write_predictions, write_scan,
)
from pyfu_registry.data.synthetic import kitti_like_calibration
from pyfu_registry.errors import DataError
from pyfu_registry.geometry.calibration import load_kitti_calib

from data_fixtures import tiny_root  # noqa: F401  (fixture)


def test_splits():
    assert TRAIN_SEQUENCES == ("00", "01", "02", "03", "04", "05", "06", "07", "09", "10")
    assert VALID_SEQUENCES == ("08",)
    assert TEST_SEQUENCES[0] == "11" and TEST_SEQUENCES[-1] == "21" and len(TEST_SEQUENCES) == 11


def test_scan_round_trip_and_truncated(tmp_path):
    points = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    path = tmp_path / "000000.bin"
    write_scan(path, points)
    assert np.array_equal(read_scan(path), points)
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(DataError, match="000000.bin.*multiple of 16"):
        read_scan(path)
    with pytest.raises(DataError, match="nothing.bin"):
        read_scan(tmp_path / "nothing.bin")


def test_label_round_trip_and_count_mismatch(tmp_path):
    sem = np.array([10, 40, 252, 0], dtype=np.uint32)
    inst = np.array([1, 0, 7, 65535], dtype=np.uint32)
    path = tmp_path / "000001.label"
    write_label(path, sem, inst)
    got_sem, got_inst = read_label(path, expected_count=4)
    assert got_sem.tolist() == sem.tolist() and got_inst.tolist() == inst.tolist()
    with pytest.raises(DataError, match="000001.label.*4 labels for a scan of 5 points"):
        read_label(path, expected_count=5)


def test_predictions_written_atomically_with_raw_ids(tmp_path):
    train = np.array([0, 1, 9, 19, 5])
    path = write_predictions(tmp_path, "08", 7, train_ids=train)
    assert path == tmp_path / "sequences" / "08" / "predictions" / "000007.label"
    sem, _ = read_label(path, 5)
    assert sem.tolist() == [0, 10, 40, 81, 20]
    assert np.array_equal(load_label_config("semantic-kitti").map_labels(sem), train)
    assert [p.name for p in path.parent.iterdir()] == ["000007.label"]  # no temp file left behind
    path2 = write_predictions(tmp_path, "08", "000008", raw_labels=np.array([44, 48], dtype=np.uint32))
    assert read_label(path2)[0].tolist() == [44, 48]


def test_synthetic_calib_round_trip(tiny_root):
    calib = load_kitti_calib(tiny_root / "sequences" / "00" / "calib.txt")
    expected = kitti_like_calibration((48, 160))
    np.testing.assert_allclose(calib.P2, expected["P2"], rtol=1e-10)
    np.testing.assert_allclose(calib.Tr, expected["Tr"], rtol=1e-10, atol=1e-12)


def test_list_frames(tiny_root, tmp_path):
    frames = list_frames(tiny_root, "00")
    assert [f.frame for f in frames] == ["000000", "000001", "000002"]
    assert frames[1] == frame_paths(tiny_root, "00", 1)
    with pytest.raises(DataError, match="sequences/05/velodyne"):
        list_frames(tmp_path, "05")


def test_unpacked_archive_layout(tiny_root, tmp_path):
    import shutil

    shutil.copytree(tiny_root / "sequences", tmp_path / "dataset" / "sequences")
    assert len(list_frames(tmp_path, "08")) == 3
