"""PandaSet reader on a tiny fixture written in the development kit's on-disk layout."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pandas as pd
import pytest

from pyfu_registry.data import pandaset
from pyfu_registry.data.config import DataConfig
from pyfu_registry.data.datasets import build_dataset, collate
from pyfu_registry.errors import DataError

YAW = np.deg2rad(30.0)
LIDAR_POSITION = np.array([100.0, -20.0, 1.5])
# Camera axes (x right, y down, z forward) in the Pandar64's frame as PandaSet has it (forward -y,
# left +x, z up): the columns are the camera's right (-x), down (-z) and forward (-y).
R_LIDAR_CAMERA = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
CAMERA_OFFSET = np.array([0.0, -0.3, -0.2])  # 0.3 m ahead of and 0.2 m below the lidar
INTRINSICS = {"fx": 50.0, "fy": 50.0, "cx": 48.0, "cy": 32.0}
IMAGE_HW = (64, 96)


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quaternion(r: np.ndarray) -> dict:
    """(w, x, y, z) of a rotation matrix (trace method; fine for the rotations used here)."""
    w = np.sqrt(max(1.0 + np.trace(r), 1e-12)) / 2.0
    return {"w": w, "x": (r[2, 1] - r[1, 2]) / (4 * w), "y": (r[0, 2] - r[2, 0]) / (4 * w),
            "z": (r[1, 0] - r[0, 1]) / (4 * w)}


def _pose(r: np.ndarray, t: np.ndarray) -> dict:
    return {"position": dict(zip("xyz", map(float, t))), "heading": _quaternion(r)}


def sensor_points(frame: int) -> tuple[np.ndarray, np.ndarray]:
    """Pandar64 points in the sensor frame (forward -y) and their PandaSet class ids."""
    rng = np.random.default_rng(frame)
    n = 300
    ahead = rng.uniform(4, 30, n)
    ahead[:100] *= -1  # behind
    pts = np.c_[rng.uniform(-8, 8, n), -ahead, rng.uniform(-1.7, 2.0, n)]
    classes = rng.choice([7, 8, 13, 30, 36, 41, 5, 1], size=n)
    return pts, classes


def write_fixture(root, sequence="001", frames=2):
    seq = root / sequence
    for sub in ("lidar", "camera/front_camera", "annotations/semseg"):
        (seq / sub).mkdir(parents=True, exist_ok=True)
    lidar_r = _yaw_matrix(YAW)
    camera_r = lidar_r @ R_LIDAR_CAMERA
    camera_t = LIDAR_POSITION + lidar_r @ CAMERA_OFFSET
    lidar_poses, camera_poses = [], []
    for f in range(frames):
        t = LIDAR_POSITION + np.array([f * 2.0, 0.0, 0.0])
        pts, classes = sensor_points(f)
        gt = pts[:40] * 0.5  # a few PandarGT points, dropped by the reader
        world = np.r_[pts, gt] @ lidar_r.T + t
        d = np.r_[np.zeros(len(pts), dtype=int), np.ones(len(gt), dtype=int)]
        df = pd.DataFrame({"x": world[:, 0], "y": world[:, 1], "z": world[:, 2],
                           "i": np.r_[np.full(len(pts), 51.0), np.full(len(gt), 255.0)],
                           "t": np.full(len(world), 1.5e9 + f * 0.1), "d": d})
        df.to_pickle(seq / "lidar" / f"{f:02d}.pkl.gz", compression="gzip")
        pd.DataFrame({"class": np.r_[classes, np.full(len(gt), 13)]}).to_pickle(
            seq / "annotations" / "semseg" / f"{f:02d}.pkl.gz", compression="gzip")
        image = np.full((*IMAGE_HW, 3), 40 * (f + 1), dtype=np.uint8)
        cv2.imwrite(str(seq / "camera" / "front_camera" / f"{f:02d}.jpg"), image)
        lidar_poses.append(_pose(lidar_r, t))
        camera_poses.append(_pose(camera_r, camera_t + np.array([f * 2.0, 0.0, 0.0])))
    (seq / "lidar" / "poses.json").write_text(json.dumps(lidar_poses))
    (seq / "camera" / "front_camera" / "poses.json").write_text(json.dumps(camera_poses))
    (seq / "camera" / "front_camera" / "intrinsics.json").write_text(json.dumps(INTRINSICS))
    (seq / "annotations" / "semseg" / "classes.json").write_text(json.dumps({"1": "Smoke", "7": "Road", "13": "Car"}))
    return seq


def test_load_frame_sensor_frame_and_pandar64_only(tmp_path):
    seq = write_fixture(tmp_path)
    assert pandaset.list_frames(seq) == [0, 1]
    assert pandaset.read_classes(seq)[7] == "Road"
    frame = pandaset.load_frame(seq, 1)
    pts, classes = sensor_points(1)
    np.testing.assert_allclose(frame.points[:, :3], pts, atol=1e-4)
    np.testing.assert_allclose(frame.points[:, 3], 0.2, atol=1e-6)
    assert frame.raw_labels.tolist() == classes.tolist()
    assert frame.image.shape == (*IMAGE_HW, 3)
    # points behind the sensor are never in view; a point straight ahead lands on the principal point
    assert not frame.in_view[:100].any() and frame.in_view[100:].any()


def test_pixels_match_the_pinhole_model(tmp_path):
    seq = write_fixture(tmp_path)
    frame = pandaset.load_frame(seq, 0)
    pts, _ = sensor_points(0)
    # The camera sits 0.3 m ahead and 0.2 m below the lidar, looking along the lidar's -y axis
    # (its right is the lidar's -x).
    rel = pts[100:] - CAMERA_OFFSET
    u = INTRINSICS["cx"] + INTRINSICS["fx"] * (-rel[:, 0]) / (-rel[:, 1])
    v = INTRINSICS["cy"] + INTRINSICS["fy"] * (-rel[:, 2]) / (-rel[:, 1])
    seen = frame.in_view[100:]
    np.testing.assert_allclose(frame.pixels_uv[100:][seen], np.c_[u, v][seen], atol=1e-4)  # float32 points


def _config(root) -> DataConfig:
    return DataConfig.model_validate({
        "dataset": "pandaset", "root": str(root), "train_sequences": ["001"], "valid_sequences": ["001"],
        "range_image": {**pandaset.PANDAR64_RANGE_IMAGE, "height": 16, "width": 180},
        "camera_image": {"height": IMAGE_HW[0], "width": IMAGE_HW[1]},
        "overlap": {"top": 0, "left": 60, "height": 16, "width": 60},
    })


def test_fusion_dataset_over_pandaset(tmp_path):
    write_fixture(tmp_path)
    ds = build_dataset(_config(tmp_path), "train", "fusion", {"flip": 0.5})
    assert len(ds) == 2
    batch = collate([ds[0], ds[1]])
    assert batch["range_image"].shape == (2, 5, 16, 180)
    assert batch["camera_image"].shape == (2, 3, *IMAGE_HW)
    assert batch["mapping"].shape == (2, 3, 16, 60)
    assert batch["mapping"][:, 2].sum() > 0
    assert batch["num_points"].tolist() == [300, 300]
    # Training batches carry no per-point arrays (issue 10); an unaugmented sample of the split does.
    labels = build_dataset(_config(tmp_path), "train", "fusion")[0]["point_labels"].numpy()
    _, classes = sensor_points(0)
    expected = {7: 7, 8: 7, 13: 1, 30: 6, 36: 14, 41: 10, 5: 11, 1: 0}
    assert labels.tolist() == [expected[c] for c in classes]
    lidar = build_dataset(_config(tmp_path), "valid", "lidar")[0]
    assert "camera_image" not in lidar and lidar["point_in_fov"].any()


def test_missing_and_bad_files_named(tmp_path):
    seq = write_fixture(tmp_path)
    (seq / "camera" / "front_camera" / "01.jpg").unlink()
    with pytest.raises(DataError, match="01.jpg"):
        build_dataset(_config(tmp_path), "train", "fusion")
    (seq / "annotations" / "semseg" / "00.pkl.gz").write_bytes(b"not a pickle")
    with pytest.raises(DataError, match="semseg/00.pkl.gz"):
        pandaset.load_frame(seq, 0)
    with pytest.raises(DataError, match="lidar"):
        pandaset.list_frames(tmp_path / "002")


def _edit_json(path, change) -> None:
    value = json.loads(path.read_text())
    change(value)
    path.write_text(json.dumps(value))


def _zero_heading(poses) -> None:
    poses[1]["heading"] = {"w": 0.0, "x": 0.0, "y": 0.0, "z": 0.0}


def _drop_position(poses) -> None:
    del poses[0]["position"]


def _drop_heading_key(poses) -> None:
    del poses[0]["heading"]["w"]


def _string_position(poses) -> None:
    poses[0]["position"]["x"] = "12"


BAD_POSES = [  # (file, frame, change, words the message must hold)
    ("lidar", 1, _zero_heading, ["frame 1.heading", "(0, 0, 0, 0)", "not a rotation"]),
    ("camera/front_camera", 1, _zero_heading, ["frame 1.heading", "not a rotation"]),
    ("lidar", 0, _drop_position, ["frame 0", "missing key 'position'"]),
    ("camera/front_camera", 0, _drop_heading_key, ["frame 0.heading", "missing key(s) w"]),
    ("lidar", 0, _string_position, ["frame 0.position.x", "'12' is not a finite number"]),
]


@pytest.mark.parametrize("folder, frame, change, words", BAD_POSES)
def test_malformed_poses_refused_naming_file_and_value(tmp_path, folder, frame, change, words):
    seq = write_fixture(tmp_path)
    path = seq / folder / "poses.json"
    _edit_json(path, change)
    with pytest.raises(DataError) as error:
        pandaset.load_frame(seq, frame)
    message = str(error.value)
    assert message.startswith(f"{path}: frame {frame}")
    for word in words:
        assert word in message


BAD_INTRINSICS = [
    ({"fx": 50.0, "fy": 50.0, "cx": 48.0}, "missing key(s) cy"),
    ({"fx": float("nan"), "fy": 50.0, "cx": 48.0, "cy": 32.0}, ".fx: nan is not a finite number"),
    ({"fx": 50.0, "fy": 0.0, "cx": 48.0, "cy": 32.0}, ".fy: focal length 0 is not positive"),
    ({"fx": -50.0, "fy": 50.0, "cx": 48.0, "cy": 32.0}, ".fx: focal length -50 is not positive"),
    ([50.0, 50.0, 48.0, 32.0], "expected an object with fx, fy, cx, cy, found list"),
]


@pytest.mark.parametrize("intrinsics, words", BAD_INTRINSICS)
def test_malformed_intrinsics_refused_naming_file_and_value(tmp_path, intrinsics, words):
    seq = write_fixture(tmp_path)
    path = seq / "camera" / "front_camera" / "intrinsics.json"
    path.write_text(json.dumps(intrinsics))
    with pytest.raises(DataError) as error:
        pandaset.load_frame(seq, 0)
    assert str(error.value).startswith(str(path)) and words in str(error.value)
    pandaset.load_frame(seq, 0, camera=None)  # the lidar alone does not need them


def test_cli_refuses_a_zero_quaternion_with_exit_2(tmp_path, capsys):
    from pyfu_registry.cli.main import main

    seq = write_fixture(tmp_path)
    path = seq / "lidar" / "poses.json"
    _edit_json(path, _zero_heading)
    assert main(["data", "overlap", "--dataset", str(tmp_path), "--sequences", "001", "--height", "16",
                 "--width", "180"]) == 2
    err = capsys.readouterr().err
    assert f"{path}: frame 1.heading" in err and "Traceback" not in err


@pytest.mark.parametrize("bad, shown", [("road", "'road'"), (float("nan"), "nan"), (7.5, "7.5")])
def test_class_column_that_is_not_ids_refused(tmp_path, bad, shown):
    seq = write_fixture(tmp_path)
    path = seq / "annotations" / "semseg" / "00.pkl.gz"
    semseg = pd.read_pickle(path, compression="gzip")
    semseg["class"] = semseg["class"].astype(object)
    semseg.loc[3, "class"] = bad
    semseg.to_pickle(path, compression="gzip")
    with pytest.raises(DataError, match=f"semseg/00.pkl.gz: class {re.escape(shown)} is not a class id"):
        pandaset.load_frame(seq, 0)


def test_class_ids_written_as_strings_read(tmp_path):
    """The dev kit documents the class column as numbers in string format: read them as ids."""
    seq = write_fixture(tmp_path)
    path = seq / "annotations" / "semseg" / "00.pkl.gz"
    semseg = pd.read_pickle(path, compression="gzip")
    expected = semseg["class"].to_numpy()[:300]
    semseg["class"] = semseg["class"].astype(str)
    semseg.to_pickle(path, compression="gzip")
    assert pandaset.load_frame(seq, 0, camera=None).raw_labels.tolist() == expected.tolist()
