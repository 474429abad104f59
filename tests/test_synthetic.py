"""Synthetic street scenes: layout, determinism, camera/lidar consistency, and fusion mattering."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pyfu_registry.cli import data_cmd
from pyfu_registry.data.semantic_kitti import list_frames, read_label, read_scan
from pyfu_registry.data.synthetic import ScannerConfig, generate_street, kitti_like_calibration, render, scan
from pyfu_registry.data.synthetic.scene import MATERIALS
from pyfu_registry.data.synthetic.writer import write_dataset
from pyfu_registry.geometry.camera import project_to_image

from data_fixtures import tiny_root, tiny_synth_config, write_tiny  # noqa: F401  (fixture)


def _files(root):
    """Every file's bytes; of data_digest.json only the content digest (its listing digest holds mtimes)."""
    files = {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
    files[Path("data_digest.json")] = json.loads(files[Path("data_digest.json")])["content"].encode()
    return files


def test_layout(tiny_root):
    seq = tiny_root / "sequences" / "00"
    for sub in ("velodyne/000000.bin", "labels/000000.label", "image_2/000000.png", "image_2_labels/000000.png",
                "calib.txt", "poses.txt", "times.txt"):
        assert (seq / sub).is_file(), sub
    stats = json.loads((tiny_root / "stats.json").read_text())
    assert len(stats["means"]) == 5 and min(stats["stds"]) > 0
    assert len((seq / "poses.txt").read_text().splitlines()) == 3
    image = cv2.imread(str(seq / "image_2" / "000000.png"))
    labels = cv2.imread(str(seq / "image_2_labels" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert image.shape == (48, 160, 3) and labels.dtype == np.uint16 and labels.shape == (48, 160)
    raw = read_label(seq / "labels" / "000000.label", len(read_scan(seq / "velodyne" / "000000.bin")))[0]
    assert set(raw.tolist()) <= {m.label for m in MATERIALS.values()}


def test_deterministic_per_seed_and_worker_count(tmp_path):
    write_tiny(tmp_path / "a", scans=2)
    write_dataset(tmp_path / "b", tiny_synth_config(scans=2), workers=2)
    write_tiny(tmp_path / "c", scans=2, seed=1)
    a, b, c = _files(tmp_path / "a"), _files(tmp_path / "b"), _files(tmp_path / "c")
    assert a == b
    assert a.keys() == c.keys() and a != c


@pytest.fixture(scope="module")
def street_scan():
    """One scan and camera frame of a random street at moderate resolution."""
    scene = generate_street(np.random.default_rng(5), length=150.0)
    config = ScannerConfig(beams=32, columns=512)
    points, labels = scan(scene, (10.0, -2.0), config, np.random.default_rng(4))
    calib = kitti_like_calibration((96, 320))
    rgb, cam_labels = render(scene, np.array([10.0, -2.0, config.mount_height_m]), calib, (96, 320))
    return points, labels, rgb, cam_labels, calib


def test_camera_and_lidar_agree(street_scan):
    points, labels, rgb, cam_labels, calib = street_scan
    uv, in_view = project_to_image(points[:, :3], calib["P2"], calib["Tr"], (96, 320))
    pix = np.floor(uv[in_view]).astype(int)
    agree = cam_labels[pix[:, 1], pix[:, 0]] == labels[in_view]
    assert in_view.sum() > 500 and agree.mean() > 0.9


@pytest.mark.parametrize("pair", [(40, 44), (48, 49), (10, 20)])
def test_fusion_matters(street_scan, pair):
    """Twin classes: same geometry and remission distribution, different camera colour."""
    points, labels, rgb, cam_labels, calib = street_scan
    a, b = (labels == pair[0]), (labels == pair[1])
    assert a.sum() > 20 and b.sum() > 20
    rem_a, rem_b = points[a, 3], points[b, 3]
    assert abs(rem_a.mean() - rem_b.mean()) < 0.01 and abs(rem_a.std() - rem_b.std()) < 0.01
    z_a, z_b = points[a, 2], points[b, 2]
    if pair[0] in (40, 48):   # flat ground: the same height, no way to tell them apart by shape
        assert abs(np.median(z_a) - np.median(z_b)) < 0.05
    names = {m.label: (name, m) for name, m in MATERIALS.items()}
    assert names[pair[0]][1].remission == names[pair[1]][1].remission
    if pair == (10, 20):
        # Cars take ordinary paint colours (red, blue, greys, green); other vehicles only yellow or
        # orange: a hue rule on the camera pixels separates what the lidar cannot.
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        yellow = (hsv[..., 1] > 80) & (hsv[..., 0] >= 8) & (hsv[..., 0] <= 35)
        assert yellow[cam_labels == 20].mean() > 0.7 and yellow[cam_labels == 10].mean() < 0.05
    else:
        colour_a = rgb[cam_labels == pair[0]].reshape(-1, 3).mean(axis=0)
        colour_b = rgb[cam_labels == pair[1]].reshape(-1, 3).mean(axis=0)
        assert np.abs(colour_a - colour_b).max() > 40


def _cli(*argv):
    parser = argparse.ArgumentParser(prog="pyfu")
    data_cmd.register(parser.add_subparsers())
    args = parser.parse_args(list(argv))
    return args.func(args)


def test_cli_synth_overlap_render(tmp_path, capsys):
    out = tmp_path / "synth"
    assert _cli("data", "synth", "--out", str(out), "--sequences", "3", "--scans", "2", "--beams", "16",
                "--columns", "128", "--image-size", "48x160", "--workers", "1") == 0
    assert [f.frame for f in list_frames(out, "03")] == ["000000", "000001"]
    capsys.readouterr()
    assert _cli("data", "overlap", "--dataset", str(out), "--sequences", "03", "--json", "--centred") == 0
    result = json.loads(capsys.readouterr().out)
    crop = result["overlap"]
    assert result["centred"] and 2 * crop["left"] + crop["width"] == 128
    assert result["range_image"]["height"] == 16 and crop["height"] < 16
    picture = tmp_path / "pic.png"
    assert _cli("data", "render", "--dataset", str(out), "--sequence", "03", "--frame", "1",
                "--out", str(picture), "--overlap", "0,50,10,28") == 0
    image = cv2.imread(str(picture))
    assert image is not None and image.shape[1] >= 160


def test_rerun_with_fewer_scans_refuses_to_mix(tmp_path):
    from pyfu_registry.errors import DataError

    write_tiny(tmp_path, scans=3, sequences=("00",))
    with pytest.raises(DataError, match="beyond --scans 2"):
        write_dataset(tmp_path, tiny_synth_config(scans=2, sequences=("00",)))
    write_dataset(tmp_path, tiny_synth_config(scans=2, sequences=("00",)), overwrite=True)
    assert [f.frame for f in list_frames(tmp_path, "00")] == ["000000", "000001"]
    assert not (tmp_path / "sequences" / "00" / "image_2_labels" / "000002.png").exists()
