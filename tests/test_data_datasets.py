"""Data sets and collate: the batch contract of docs/architecture.md, bad samples, loaders."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from pyfu_registry.data import build_dataset, collate
from pyfu_registry.data.datasets import normalisation
from pyfu_registry.geometry.spherical import SEMANTIC_KITTI_MEANS
from pyfu_registry.errors import DataError

from data_fixtures import TINY_BEAMS, TINY_COLUMNS, TINY_IMAGE, tiny_data_config, tiny_root  # noqa: F401


def test_fusion_sample_contract(tiny_root):
    ds = build_dataset(tiny_data_config(tiny_root), "train", "fusion")
    assert len(ds) == 3
    s = ds[0]
    assert s["range_image"].shape == (5, TINY_BEAMS, TINY_COLUMNS) and s["range_image"].dtype == torch.float32
    assert s["range_labels"].shape == (TINY_BEAMS, TINY_COLUMNS) and s["range_labels"].dtype == torch.int64
    assert s["camera_image"].shape == (3, *TINY_IMAGE)
    assert s["mapping"].shape == (3, 10, 28) and s["mapping"].dtype == torch.float32
    n = s["proj_x"].shape[0]
    for key, dtype in (("proj_x", torch.int64), ("proj_y", torch.int64), ("unproj_range", torch.float32),
                       ("point_labels", torch.int64), ("point_in_fov", torch.bool)):
        assert s[key].shape == (n,) and s[key].dtype == dtype, key
    empty = s["range_image"].abs().sum(0) == 0
    assert empty.any() and (s["range_labels"][empty] == 0).all()
    valid = s["mapping"][2] > 0
    assert valid.any() and (s["mapping"][:2].abs() <= 1).all()
    assert (s["mapping"][:2][:, ~valid] == 0).all()
    assert s["point_in_fov"].any() and not s["point_in_fov"].all()
    assert s["meta"]["sequence"] == "00" and s["meta"]["frame"] == "000000"
    # Range labels are the winning points' labels.
    y, x = s["proj_y"], s["proj_x"]
    assert (s["range_labels"][y, x] == s["point_labels"]).float().mean() > 0.5


def test_lidar_and_camera_purposes(tiny_root):
    lidar = build_dataset(tiny_data_config(tiny_root), "valid", "lidar")[0]
    assert "camera_image" not in lidar and "mapping" not in lidar
    assert lidar["point_in_fov"].any()   # still known, for the overlap evaluation
    camera = build_dataset(tiny_data_config(tiny_root), "train", "camera", {"flip": 0.5, "crop": (32, 64)})
    sample = camera[0]
    assert sample["camera_image"].shape == (3, 32, 64) and sample["camera_labels"].dtype == torch.int64
    assert set(sample["camera_labels"].unique().tolist()) <= set(range(20))
    with pytest.raises(ValueError, match="split"):
        build_dataset(tiny_data_config(tiny_root), "test", "lidar")
    with pytest.raises(ValueError, match="purpose"):
        build_dataset(tiny_data_config(tiny_root), "train", "radar")


def test_collate_pads_points(tiny_root):
    ds = build_dataset(tiny_data_config(tiny_root), "train", "fusion")
    samples = [ds[0], ds[1]]
    counts = [s["proj_x"].shape[0] for s in samples]
    batch = collate(samples)
    assert batch["num_points"].tolist() == counts
    longest = max(counts)
    for key in ("proj_x", "proj_y", "unproj_range", "point_labels", "point_in_fov"):
        assert batch[key].shape == (2, longest)
    short = int(np.argmin(counts))
    assert (batch["point_labels"][short, counts[short]:] == 0).all()
    assert not batch["point_in_fov"][short, counts[short]:].any()
    assert batch["range_image"].shape == (2, 5, TINY_BEAMS, TINY_COLUMNS)
    assert batch["mapping"].shape == (2, 3, 10, 28) and len(batch["meta"]) == 2
    with pytest.raises(ValueError, match="keys"):
        collate([ds[0], {"range_image": ds[0]["range_image"]}])


def test_normalisation_sources(tiny_root, tmp_path):
    stats_means, _ = normalisation(tiny_data_config(tiny_root))
    assert stats_means != SEMANTIC_KITTI_MEANS                      # stats.json of the synthetic set
    config = tiny_data_config(tiny_root, range_image={"height": TINY_BEAMS, "width": TINY_COLUMNS,
                                                      "means": [1, 2, 3, 4, 5], "stds": [1, 1, 1, 1, 1]})
    assert normalisation(config) == ((1, 2, 3, 4, 5), (1, 1, 1, 1, 1))
    with pytest.warns(UserWarning, match="stats.json is missing"):
        assert normalisation(tiny_data_config(tmp_path))[0] == SEMANTIC_KITTI_MEANS
    assert normalisation(tiny_data_config(tmp_path, dataset="semantic_kitti"))[0] == SEMANTIC_KITTI_MEANS


@pytest.fixture()
def broken_root(tiny_root, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(tiny_root, root)
    return root


def test_truncated_scan_named_or_skipped(broken_root):
    scan = broken_root / "sequences" / "00" / "velodyne" / "000001.bin"
    scan.write_bytes(scan.read_bytes()[:-5])
    with pytest.raises(DataError, match="000001.bin"):
        build_dataset(tiny_data_config(broken_root), "train", "lidar")
    with pytest.warns(UserWarning, match="skipped 1 bad .*000001.bin"):
        ds = build_dataset(tiny_data_config(broken_root, skip_bad_samples=True), "train", "lidar")
    assert len(ds) == 2 and [ds[i]["meta"]["frame"] for i in range(2)] == ["000000", "000002"]


def test_label_count_mismatch_named(broken_root):
    label = broken_root / "sequences" / "00" / "labels" / "000002.label"
    label.write_bytes(label.read_bytes()[:-8])
    with pytest.raises(DataError, match="000002.label"):
        build_dataset(tiny_data_config(broken_root), "train", "lidar")


def test_missing_image_and_calib_named(broken_root):
    (broken_root / "sequences" / "00" / "image_2" / "000000.png").unlink()
    with pytest.raises(DataError, match="image_2/000000.png"):
        build_dataset(tiny_data_config(broken_root), "train", "fusion")
    assert len(build_dataset(tiny_data_config(broken_root), "train", "lidar")) == 3  # lidar needs no image
    (broken_root / "sequences" / "08" / "calib.txt").unlink()
    with pytest.raises(DataError, match="08/calib.txt"):
        build_dataset(tiny_data_config(broken_root), "valid", "fusion")
    with pytest.raises(DataError, match="image_2/000000.png"):
        build_dataset(tiny_data_config(broken_root), "train", "camera")
    (broken_root / "sequences" / "00" / "image_2_labels" / "000001.png").unlink()
    with pytest.warns(UserWarning, match="skipped 2 bad camera"):
        camera = build_dataset(tiny_data_config(broken_root, skip_bad_samples=True), "train", "camera")
    assert len(camera) == 1


def test_dataloader_two_workers_distributed_sampler(tiny_root):
    ds = build_dataset(tiny_data_config(tiny_root, train_sequences=["00", "08"]), "train", "fusion", {"flip": 0.5})
    sampler = DistributedSampler(ds, num_replicas=2, rank=0, shuffle=True, seed=0)
    loader = DataLoader(ds, batch_size=2, sampler=sampler, num_workers=2, collate_fn=collate)
    batches = list(loader)
    assert sum(b["range_image"].shape[0] for b in batches) == 3
    assert batches[0]["camera_image"].shape[1:] == (3, *TINY_IMAGE)
    assert batches[0]["num_points"].shape == (2,)


def test_workers_forked_after_opencv_ran_in_the_parent_do_not_hang(tiny_root):
    """OpenCV's thread pool alive in the parent made a forked worker hang in its first cv2 call
    (2 workers at full size after a 0-worker pass); the data package keeps OpenCV single-threaded."""
    import cv2

    assert cv2.getNumThreads() == 1
    big = np.random.default_rng(0).integers(0, 255, (1200, 2400, 3), dtype=np.uint8)
    for _ in range(3):  # parallel regions in the parent, as the main process's own loading has
        cv2.GaussianBlur(cv2.resize(big, (1241, 376), interpolation=cv2.INTER_LINEAR), (5, 5), 0)
    ds = build_dataset(tiny_data_config(tiny_root), "train", "fusion", {"flip": 0.5, "blur": 0.5})
    loader = DataLoader(ds, batch_size=1, num_workers=2, collate_fn=collate, timeout=120)
    assert sum(b["range_image"].shape[0] for b in loader) == len(ds)


def test_unknown_label_id_named_when_read(broken_root):
    from pyfu_registry.data.semantic_kitti import read_label, write_label

    label = broken_root / "sequences" / "00" / "labels" / "000000.label"
    semantic, _ = read_label(label)
    semantic[3] = 7   # not a SemanticKITTI id
    write_label(label, semantic)
    ds = build_dataset(tiny_data_config(broken_root), "train", "lidar")
    with pytest.raises(DataError, match=r"000000.label.*\[7\]"):
        ds[0]
