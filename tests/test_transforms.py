"""Augmentations: flip keeps range view, camera and mapping consistent; camera-pretraining ops."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pyfu_registry.data.datasets import FusionDataset
from pyfu_registry.data.transforms import (
    PAD_COLOUR, augment_camera, augment_options, fit_camera, flip_fusion_sample, random_range_crop,
)
from pyfu_registry.specs import Crop

from data_fixtures import TINY_COLUMNS, tiny_data_config, tiny_root  # noqa: F401  (fixture)


def _sampled(sample):
    """Camera image sampled at the mapping's cells (what the feature transformation reads)."""
    grid = sample["mapping"][None, :2].permute(0, 2, 3, 1)
    feats = F.grid_sample(sample["camera_image"][None], grid, mode="bilinear", align_corners=False)[0]
    return feats * sample["mapping"][2], sample["mapping"][2]


def test_flip_samples_same_camera_content_for_same_point(tiny_root):
    config = tiny_data_config(tiny_root)
    plain = FusionDataset(config, ["00"], "fusion")[1]
    flipped = FusionDataset(config, ["00"], "fusion", {"flip": 1.0})[1]
    W = TINY_COLUMNS
    assert torch.equal(flipped["proj_x"], W - 1 - plain["proj_x"])
    assert torch.equal(flipped["proj_y"], plain["proj_y"])
    assert torch.equal(flipped["range_labels"], plain["range_labels"].flip(-1))
    assert torch.equal(flipped["camera_image"], plain["camera_image"].flip(-1))
    feats0, valid0 = _sampled(plain)
    feats1, valid1 = _sampled(flipped)
    assert valid0.sum() > 20
    # A point in crop column j before the flip sits in column Wc - 1 - j after it (centred crop).
    assert torch.equal(valid1, valid0.flip(-1))
    torch.testing.assert_close(feats1, feats0.flip(-1), atol=2e-4, rtol=0)


def test_flip_with_an_off_centre_crop_stays_consistent(tiny_root):
    config = tiny_data_config(tiny_root, overlap={"top": 0, "left": 44, "height": 10, "width": 28})
    plain = FusionDataset(config, ["00"], "fusion")[0]
    flipped = FusionDataset(config, ["00"], "fusion", {"flip": 1.0})[0]
    feats0, valid0 = _sampled(plain)
    feats1, valid1 = _sampled(flipped)
    left, width, W = 44, 28, TINY_COLUMNS
    checked = 0
    for c1 in range(left, left + width):
        c0 = W - 1 - c1                      # the same points' column before the flip
        if left <= c0 < left + width:
            assert torch.equal(valid1[:, c1 - left], valid0[:, c0 - left])
            torch.testing.assert_close(feats1[:, :, c1 - left], feats0[:, :, c0 - left], atol=2e-4, rtol=0)
            checked += int(valid0[:, c0 - left].sum())
    assert checked > 10


def test_flip_fusion_sample_matches_dataset_flip(tiny_root):
    config = tiny_data_config(tiny_root)
    ds = FusionDataset(config, ["00"], "fusion")
    plain = ds[2]
    flipped = FusionDataset(config, ["00"], "fusion", {"flip": 1.0})[2]
    again = flip_fusion_sample(plain, config.overlap.crop(), TINY_COLUMNS, ds.means, ds.stds)
    for key in ("range_labels", "camera_image", "mapping", "proj_x"):
        torch.testing.assert_close(again[key], flipped[key], atol=2e-4, rtol=0)
    torch.testing.assert_close(again["range_image"], flipped["range_image"], atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="centred"):
        flip_fusion_sample(plain, Crop(0, 40, 10, 28), TINY_COLUMNS, ds.means, ds.stds)


def test_lidar_random_crop(tiny_root):
    ds = FusionDataset(tiny_data_config(tiny_root), ["00"], "lidar", {"flip": 0.5, "crop": (8, 64)})
    torch.manual_seed(0)
    sample = ds[0]
    assert sample["range_image"].shape == (5, 8, 64) and sample["range_labels"].shape == (8, 64)
    assert sample["proj_x"].max() < 64 and sample["proj_y"].max() < 8
    window = random_range_crop(16, 128, (64, 1024), np.random.default_rng(0))
    assert window == Crop(0, 0, 16, 128)
    with pytest.raises(ValueError, match="no random crop in the fusion stage"):
        FusionDataset(tiny_data_config(tiny_root), ["00"], "fusion", {"crop": (8, 64)})


def _camera_pair():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(40, 60, 3), dtype=np.uint8)
    labels = rng.integers(1, 5, size=(40, 60)).astype(np.int64)
    return image, labels


def test_camera_flip_blur_crop_rotation():
    image, labels = _camera_pair()
    rng = np.random.default_rng(1)
    img, lab = augment_camera(image, labels, rng, flip=1.0)
    assert np.array_equal(img, image[:, ::-1]) and np.array_equal(lab, labels[:, ::-1])
    img, lab = augment_camera(image, labels, rng, blur=1.0)
    assert not np.array_equal(img, image) and np.array_equal(lab, labels)
    img, lab = augment_camera(image, labels, rng, crop=(30, 50))
    assert img.shape == (30, 50, 3) and lab.shape == (30, 50)
    img, lab = augment_camera(image, labels, rng, crop=(50, 70))   # larger than the image: padded
    assert img.shape == (50, 70, 3) and (lab[40:] == 0).all()
    img, lab = augment_camera(image, labels, np.random.default_rng(5), rotation_deg=5.0)
    assert set(np.unique(lab).tolist()) <= {0, 1, 2, 3, 4}
    assert lab[0, 0] == 0 or lab[-1, -1] == 0 or lab[0, -1] == 0  # rotated-in corners are ignore
    assert img.shape == image.shape and lab.dtype == np.int64


def test_fit_camera_top_left_anchored():
    image, labels = _camera_pair()
    img, lab = fit_camera(image, labels, (30, 70))
    assert np.array_equal(img[:, :60], image[:30]) and (img[:, 60:] == PAD_COLOUR).all()
    assert (lab[:, 60:] == 0).all() and np.array_equal(lab[:, :60], labels[:30])


def test_augment_options_rejects_unknown_keys():
    assert augment_options(None)["flip"] == 0.0
    with pytest.raises(ValueError, match="fliip"):
        augment_options({"fliip": 0.5})
