"""The PandaSet path end to end at toy size: ``pyfu data synth --layout pandaset`` writes the
development kit's layout, the project's PandaSet reader reads it back (sensor frame, classes,
camera pixels), ``pyfu data overlap`` finds the front-camera crop on it, ``demo_pandaset.yaml``
trains and evaluates on it, and a paper PandaSet row runs its fusion stage after the lidar-only
row (the table in order)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pyfu_registry.cli.main import main
from pyfu_registry.data import pandaset
from pyfu_registry.data.label_config import load_label_config
from pyfu_registry.data.synthetic import ScannerConfig
from pyfu_registry.data.synthetic.camera import render
from pyfu_registry.data.synthetic.lidar import scan
from pyfu_registry.data.synthetic.pandaset_layout import (
    SENSOR_FROM_SCANNER, PandaSetSynthConfig, _RAW_TO_PANDASET, _scanner_to_camera, front_camera_intrinsics,
    matrix_to_pose)
from pyfu_registry.data.synthetic.writer import SynthConfig, _sequence_key, sequence_scene
from pyfu_registry.geometry.pandaset_geometry import pose_to_matrix
from pyfu_registry.recipe import load_recipe

REPO = Path(__file__).resolve().parents[1]
BEAMS, COLUMNS, IMAGE = 16, 160, (36, 64)
SYNTH_ARGS = ["--sequences", "1,2", "--scans", "3", "--beams", str(BEAMS), "--columns", str(COLUMNS),
              "--image-size", f"{IMAGE[0]}x{IMAGE[1]}", "--seed", "5"]


@pytest.fixture(scope="session")
def pandaset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pandaset_synth") / "pandaset"
    assert main(["data", "synth", "--layout", "pandaset", "--out", str(root), *SYNTH_ARGS]) == 0
    return root


@pytest.fixture(scope="session")
def toy_overlap(pandaset_root) -> dict:
    return _overlap(pandaset_root)


def _overlap(root: Path) -> dict:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["data", "overlap", "--dataset", str(root), "--sequences", "001", "002", "--centred", "--json"]) == 0
    return json.loads(out.getvalue())


def test_layout_files(pandaset_root) -> None:
    seq = pandaset_root / "001"
    for name in ("lidar/00.pkl.gz", "lidar/02.pkl.gz", "lidar/poses.json", "lidar/timestamps.json",
                 "annotations/semseg/00.pkl.gz", "annotations/semseg/classes.json",
                 "camera/front_camera/00.jpg", "camera/front_camera/intrinsics.json",
                 "camera/front_camera/poses.json", "camera/front_camera/timestamps.json",
                 "meta/gps.json", "meta/timestamps.json"):
        assert (seq / name).is_file(), name
    assert not list(pandaset_root.rglob("*.tmp*"))
    lidar = pd.read_pickle(seq / "lidar" / "01.pkl.gz", compression="gzip")
    assert list(lidar.columns) == ["x", "y", "z", "i", "t", "d"]
    assert set(lidar["d"].unique()) == {0, 1}
    assert lidar["i"].between(0, 255).all()
    semseg = pd.read_pickle(seq / "annotations" / "semseg" / "01.pkl.gz", compression="gzip")
    assert list(semseg.columns) == ["class"] and len(semseg) == len(lidar)
    classes = pandaset.read_classes(seq)
    assert len(classes) == 42 and classes[13] == "Car" and classes[41] == "Building"
    assert len(json.loads((seq / "lidar" / "poses.json").read_text())) == 3
    assert set(json.loads((seq / "camera" / "front_camera" / "intrinsics.json").read_text())) == {"fx", "fy", "cx", "cy"}


# ---------------------------------------------------------------- the dev kit's reading rules
# Written from the dev kit's documented format (github.com/scaleapi/pandaset-devkit, python/pandaset:
# dataset.py, sequence.py, sensors.py, annotations.py, meta.py, geometry.py), not copied from it; the
# dev kit itself runs in scripts/check_pandaset_devkit.py.

def _devkit_subdirectories(directory: Path) -> list[Path]:
    return [p for p in directory.iterdir() if p.is_dir()]


def _devkit_rotation(q: dict) -> np.ndarray:
    """Rotation of a heading quaternion by rotating the unit vectors (q v q*), not by a matrix formula."""
    w, v = q["w"], np.array([q["x"], q["y"], q["z"]])
    norm = np.sqrt(w * w + v @ v)
    w, v = w / norm, v / norm
    return np.stack([e + 2 * w * np.cross(v, e) + 2 * np.cross(v, np.cross(v, e)) for e in np.eye(3)], axis=1)


def _devkit_matrix(pose: dict) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = _devkit_rotation(pose["heading"])
    out[:3, 3] = [pose["position"][k] for k in "xyz"]
    return out


def test_layout_loads_by_the_devkit_reading_rules(pandaset_root) -> None:
    """What ``DataSet(root)[seq].load()`` reads, read by its rules: every sequence folder has the
    ``lidar``, ``camera/*``, ``meta`` and ``annotations/{cuboids,semseg}`` folders it looks for,
    each sensor's sorted data files with ``poses.json`` and ``timestamps.json`` of the same
    length, float64 point times that differ within a sweep, cuboid frames with the documented
    columns; and the dev kit's geometry (``lidar_points_to_ego``, ``projection``) gives the
    reader's points and in-view set."""
    from PIL import Image

    sequences = _devkit_subdirectories(pandaset_root)
    assert sorted(p.name for p in sequences) == ["001", "002"]  # stats.json is a file: not a sequence
    for seq in sequences:
        found = {p.name for p in _devkit_subdirectories(seq)}
        assert {"lidar", "camera", "meta", "annotations"} <= found
        assert {"cuboids", "semseg"} <= {p.name for p in _devkit_subdirectories(seq / "annotations")}
        lidar_files = sorted((seq / "lidar").glob("*.pkl.gz"))
        n = len(lidar_files)
        assert n == 3
        for folder, pattern in (("camera/front_camera", "*.jpg"), ("annotations/semseg", "*.pkl.gz"),
                                ("annotations/cuboids", "*.pkl.gz")):
            assert len(sorted((seq / folder).glob(pattern))) == n, folder
        for sensor in ("lidar", "camera/front_camera"):
            for name in ("poses.json", "timestamps.json"):
                assert len(json.loads((seq / sensor / name).read_text())) == n, (sensor, name)
        for name in ("gps.json", "timestamps.json"):
            assert len(json.loads((seq / "meta" / name).read_text())) == n
        assert {"lat", "long", "height", "xvel", "yvel"} <= set(json.loads((seq / "meta" / "gps.json").read_text())[0])
        intrinsics = json.loads((seq / "camera" / "front_camera" / "intrinsics.json").read_text())
        classes = json.loads((seq / "annotations" / "semseg" / "classes.json").read_text())
        assert classes["13"] == "Car"
        lidar_poses = json.loads((seq / "lidar" / "poses.json").read_text())
        camera_poses = json.loads((seq / "camera" / "front_camera" / "poses.json").read_text())
        for frame, path in enumerate(lidar_files):
            sweep = pd.read_pickle(path)  # the dev kit reads with compression inferred from .gz
            assert sweep["t"].dtype == np.float64 and sweep["x"].dtype == np.float64
            assert sweep["t"].nunique() > len(sweep) // 4  # one time per firing, not one per sweep
            cuboids = pd.read_pickle(seq / "annotations" / "cuboids" / path.name)
            assert {"uuid", "label", "yaw", "stationary", "camera_used", "position.x", "position.y", "position.z",
                    "dimensions.x", "dimensions.y", "dimensions.z", "cuboids.sensor_id"} <= set(cuboids.columns)
            semseg = pd.read_pickle(seq / "annotations" / "semseg" / path.name)
            p64 = sweep.loc[sweep["d"] == 0]
            world = p64[["x", "y", "z"]].to_numpy()
            ego = (np.linalg.inv(_devkit_matrix(lidar_poses[frame])) @ np.c_[world, np.ones(len(world))].T).T[:, :3]
            ours = pandaset.load_frame(seq, frame)
            np.testing.assert_allclose(ours.points[:, :3], ego, atol=1e-4)
            np.testing.assert_array_equal(ours.raw_labels, semseg["class"].to_numpy()[p64.index.to_numpy()])
            image = Image.open(seq / "camera" / "front_camera" / f"{frame:02d}.jpg")
            np.testing.assert_array_equal(np.asarray(image.convert("RGB")), ours.image)
            camera = np.linalg.inv(_devkit_matrix(camera_poses[frame])) @ np.c_[world, np.ones(len(world))].T
            depth = camera[2]
            with np.errstate(divide="ignore", invalid="ignore"):
                u = intrinsics["fx"] * camera[0] / depth + intrinsics["cx"]
                v = intrinsics["fy"] * camera[1] / depth + intrinsics["cy"]
            w, h = image.size
            in_view = (depth > 0) & (u > 0) & (u < w) & (v > 0) & (v < h)
            assert in_view.sum() > 20
            np.testing.assert_array_equal(ours.in_view, in_view)


def test_reader_gets_the_sensor_frame_points_back(pandaset_root) -> None:
    """World frame on disk, the Pandar64's frame after the reader (forward -y, left +x): the
    points the scanner produced (x forward, y left), turned into PandaSet's axes."""
    frame = 2
    config = SynthConfig(scans=3, seed=5)
    scene = sequence_scene(config, "001")
    scanner = ScannerConfig(beams=BEAMS, columns=COLUMNS, elevation_up_deg=15.0, elevation_down_deg=-25.0,
                            mount_height_m=1.9, max_range_m=200.0, beam_table="pandar64")
    rng = np.random.default_rng([5, _sequence_key("001"), frame])
    points, raw = scan(scene, (frame * 1.0, -2.0), scanner, rng)
    loaded = pandaset.load_frame(pandaset_root / "001", frame)
    assert loaded.points.shape == points.shape
    np.testing.assert_allclose(loaded.points[:, 0], points[:, 1], atol=1e-3)    # left
    np.testing.assert_allclose(loaded.points[:, 1], -points[:, 0], atol=1e-3)   # backward
    np.testing.assert_allclose(loaded.points[:, 2], points[:, 2], atol=1e-3)
    np.testing.assert_allclose(loaded.points[:, :3], points[:, :3].astype(np.float64) @ SENSOR_FROM_SCANNER.T, atol=1e-3)
    np.testing.assert_allclose(loaded.points[:, 3], np.round(points[:, 3] * 255) / 255, atol=1e-6)
    expected = np.array([_RAW_TO_PANDASET[int(v)] for v in raw])
    np.testing.assert_array_equal(loaded.raw_labels, expected)
    grouped = load_label_config("pandaset").map_labels(loaded.raw_labels)
    assert grouped.min() >= 1 and grouped.max() <= 14  # every synthetic class has a group


def test_camera_pixels_show_the_points_surface(pandaset_root) -> None:
    """The reader's camera projection (poses + intrinsics on disk) lands points on the pixels that
    render their own surface."""
    frame = 1
    loaded = pandaset.load_frame(pandaset_root / "001", frame)
    scene = sequence_scene(SynthConfig(scans=3, seed=5), "001")
    k = front_camera_intrinsics(IMAGE)
    calib = {"P2": np.array([[k["fx"], 0, k["cx"], 0], [0, k["fy"], k["cy"], 0], [0, 0, 1, 0]], dtype=float),
             "Tr": _scanner_to_camera()}
    _, pixel_raw = render(scene, np.array([frame * 1.0, -2.0, 1.9]), calib, IMAGE)
    pixel_class = np.vectorize(lambda v: _RAW_TO_PANDASET.get(int(v), 0))(pixel_raw)
    uv = np.floor(loaded.pixels_uv[loaded.in_view]).astype(int)
    assert len(uv) > 50
    agree = pixel_class[uv[:, 1], uv[:, 0]] == loaded.raw_labels[loaded.in_view]
    assert agree.mean() > 0.8


def test_pose_round_trip() -> None:
    rng = np.random.default_rng(0)
    for yaw in (0.0, 1.0, np.pi - 1e-3, -2.5):
        matrix = np.eye(4)
        matrix[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        matrix = matrix @ np.linalg.inv(_scanner_to_camera())
        matrix[:3, 3] = rng.normal(size=3)
        np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(matrix)), matrix, atol=1e-9)


def test_overlap_finds_the_front_camera_window(toy_overlap) -> None:
    crop = toy_overlap["overlap"]
    assert toy_overlap["range_image"] == {"height": BEAMS, "width": COLUMNS, "fov_up_deg": 15.0, "fov_down_deg": -25.0,
                                          "beam_table": "pandar64"}
    assert toy_overlap["centred"]
    # The front camera (~52 deg wide) around yaw 0 (column W / 2).
    assert abs(crop["width"] - COLUMNS * 52 / 360) <= 4
    assert crop["left"] + crop["width"] / 2 == COLUMNS / 2


def test_front_camera_points_fall_inside_the_computed_crop(pandaset_root, toy_overlap) -> None:
    """Every Pandar64 point the front camera sees lands, in the recipes' range view (rows per
    laser, yaw 0 on -y), inside the crop `pyfu data overlap` computed; and the camera's axis
    measured from the poses is the dev kit's calibration axis, just right of yaw 0."""
    from pyfu_registry.data.config import DataConfig
    from pyfu_registry.data.datasets import build_dataset

    o = toy_overlap["overlap"]
    assert toy_overlap["forward_axis"] == "-y"
    np.testing.assert_allclose(toy_overlap["camera"]["axis"], [-0.0274, -0.9995, -0.0124], atol=1e-3)
    assert 1.0 < toy_overlap["camera"]["yaw_deg"] < 2.0
    config = DataConfig.model_validate({
        "dataset": "pandaset", "root": str(pandaset_root), "train_sequences": ["001", "002"], "valid_sequences": ["002"],
        "range_image": toy_overlap["range_image"], "camera_image": {"height": IMAGE[0], "width": IMAGE[1]},
        "overlap": o})
    dataset = build_dataset(config, "train", "fusion")
    seen = 0
    for i in range(len(dataset)):
        sample = dataset[i]
        in_view = sample["point_in_fov"].numpy()
        rows, cols = sample["proj_y"].numpy()[in_view], sample["proj_x"].numpy()[in_view]
        seen += int(in_view.sum())
        assert ((rows >= o["top"]) & (rows < o["top"] + o["height"])).all()
        assert ((cols >= o["left"]) & (cols < o["left"] + o["width"])).all()
        # and the crop holds no more than a couple of columns the camera never sees on either side
        assert cols.min() - o["left"] <= 3 and o["left"] + o["width"] - 1 - cols.max() <= 3
    assert seen > 100


def test_flip_negates_the_pandar64s_lateral_axis(pandaset_root, toy_overlap) -> None:
    """The fusion flip of a PandaSet sample mirrors across the forward axis -y: x is negated, y
    kept; flipping the built sample (forward -y) gives the data set's flipped sample."""
    import torch

    from pyfu_registry.data.config import DataConfig
    from pyfu_registry.data.datasets import build_dataset
    from pyfu_registry.data.transforms import flip_fusion_sample

    config = DataConfig.model_validate({
        "dataset": "pandaset", "root": str(pandaset_root), "train_sequences": ["001"], "valid_sequences": ["002"],
        "range_image": toy_overlap["range_image"], "camera_image": {"height": IMAGE[0], "width": IMAGE[1]},
        "overlap": toy_overlap["overlap"]})
    plain_set = build_dataset(config, "train", "fusion")
    plain, flipped = plain_set[1], build_dataset(config, "train", "fusion", {"flip": 1.0})[1]
    again = flip_fusion_sample(plain, config.overlap.crop(), COLUMNS, plain_set.means, plain_set.stds, forward="-y")
    for key in ("range_labels", "camera_image", "mapping"):
        torch.testing.assert_close(again[key], flipped[key], atol=2e-4, rtol=0)
    torch.testing.assert_close(again["range_image"], flipped["range_image"], atol=1e-4, rtol=1e-4)
    wrong_axis = flip_fusion_sample(plain, config.overlap.crop(), COLUMNS, plain_set.means, plain_set.stds)
    assert not torch.allclose(wrong_axis["range_image"], flipped["range_image"], atol=1e-3)


def test_paper_recipes_take_the_computed_crop(tmp_path) -> None:
    """``recipes/paper/pandaset_base.yaml`` holds what `pyfu data overlap` computes in its geometry
    (64 x 1800, one row per laser, yaw 0 on -y) with the command its comment gives."""
    import contextlib
    import io

    root = tmp_path / "ps"
    assert main(["data", "synth", "--layout", "pandaset", "--out", str(root), "--sequences", "001", "--scans", "1",
                 "--image-size", "54x96"]) == 0
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["data", "overlap", "--dataset", str(root), "--sequences", "001", "--centred", "--json"]) == 0
    computed = json.loads(out.getvalue())
    data = load_recipe(REPO / "recipes" / "paper" / "pandaset_base.yaml").data
    assert computed["overlap"] == data.overlap.model_dump()
    ri = data.range_image
    assert computed["range_image"] == {"height": ri.height, "width": ri.width, "fov_up_deg": ri.fov_up_deg,
                                       "fov_down_deg": ri.fov_down_deg, "beam_table": ri.beam_table}


def test_overlap_refuses_a_forward_axis_the_poses_contradict(pandaset_root, capsys) -> None:
    """Assume x forward on PandaSet data and the measured camera axis (from the poses) says no:
    exit 2, naming the axis to use, instead of a crop 90° away from the camera."""
    assert main(["data", "overlap", "--dataset", str(pandaset_root), "--sequences", "001", "--forward-axis", "+x"]) == 2
    err = capsys.readouterr().err
    assert "+91.57° from yaw 0" in err and "--forward-axis -y" in err and "Traceback" not in err


def test_synth_refuses_a_beam_count_the_pandar64_table_cannot_thin_to(tmp_path, capsys) -> None:
    root = tmp_path / "ps"
    assert main(["data", "synth", "--layout", "pandaset", "--out", str(root), "--scans", "1", "--beams", "48"]) == 2
    assert "--beams 48: the Pandar64 fires 64 lasers" in capsys.readouterr().err
    assert not (root / "001").exists()


def test_synth_refuses_stale_frames(pandaset_root, tmp_path) -> None:
    root = tmp_path / "ps"
    args = ["--sequences", "1", "--beams", "4", "--columns", "16", "--image-size", "9x16"]
    assert main(["data", "synth", "--layout", "pandaset", "--out", str(root), "--scans", "2", *args]) == 0
    assert main(["data", "synth", "--layout", "pandaset", "--out", str(root), "--scans", "1", *args]) == 2
    assert (root / "001" / "lidar" / "01.pkl.gz").is_file()  # nothing already written is lost


def _toy_overrides(root: Path, overlap: dict, out_dir: Path) -> list[str]:
    o = overlap["overlap"]
    return [f"data.root={root}", f"train.out_dir={out_dir}", "data.num_workers=0",
            f"data.range_image={{height: {BEAMS}, width: {COLUMNS}, fov_up_deg: 15.0, fov_down_deg: -25.0, "
            "beam_table: pandar64}",
            f"data.camera_image={{height: {IMAGE[0]}, width: {IMAGE[1]}}}",
            f"data.overlap={{top: {o['top']}, left: {o['left']}, height: {o['height']}, width: {o['width']}}}",
            'data.train_sequences=["001"]', 'data.valid_sequences=["002"]', "train.progress=false"]


def _tiny_stages(n: int) -> list[str]:
    out = []
    for i in range(n):
        out += [f"train.stages[{i}].iterations=2", f"train.stages[{i}].epochs=null", f"train.stages[{i}].batch_size=2",
                f"train.stages[{i}].val_every=null"]
    return out


def test_demo_pandaset_trains_and_evaluates(pandaset_root, toy_overlap, tmp_path) -> None:
    from pyfu_registry.evaluate import evaluate
    from pyfu_registry.train.engine import train

    overrides = _toy_overrides(pandaset_root, toy_overlap, tmp_path / "run") + _tiny_stages(2) + [
        "model.fusion.channels=8", "model.head.params.channels=8", "model.late_fusion.channels=8"]
    recipe = load_recipe(REPO / "recipes" / "demo_pandaset.yaml", overrides)
    results = train(recipe)
    assert [r.name for r in results] == ["lidar", "fusion"]
    report = evaluate(recipe, str(tmp_path / "run" / "fusion"), batch_size=2)
    assert report["fused"] is not None and report["scans"] == 3
    assert 0.0 <= report["fused"]["points"]["miou"] <= 1.0


PAPER_TOY = ["model.lidar_backbone.params={width_mult: 0.25, depth_mult: 0.25, fpn_channels: 8, head_channels: 8}",
             "model.fusion.channels=8", "train.precision=fp32", "train.sync_batchnorm=false"]


def test_paper_pandaset_table_in_order(pandaset_root, toy_overlap, tmp_path) -> None:
    """Table III in order at toy size: the lidar-only row, then a fusion row from its checkpoint
    (init_from), the camera backbone (EfficientPS, toy width) trained inside the fusion stage."""
    from pyfu_registry.train.engine import train

    paper = REPO / "recipes" / "paper"
    lidar_run = tmp_path / "lidar_only"
    lidar = load_recipe(paper / "pandaset_lidar_only.yaml",
                        _toy_overrides(pandaset_root, toy_overlap, lidar_run) + _tiny_stages(1) + PAPER_TOY[:1]
                        + ["train.stages[0].crop=null", "train.precision=fp32", "train.sync_batchnorm=false"])
    train(lidar)
    row = load_recipe(paper / "pandaset_pfb_pfh_efficientps.yaml",
                      _toy_overrides(pandaset_root, toy_overlap, tmp_path / "row") + _tiny_stages(1) + PAPER_TOY + [
                          "model.camera_backbone.params={width_mult: 0.25, depth_mult: 0.25, fpn_channels: 8, "
                          "head_channels: 8}", "model.head.params.channels=8",
                          f"train.stages[0].init_from={lidar_run / 'lidar'}"])
    (result,) = train(row)
    assert result.name == "fusion" and result.complete
