"""The data sets' samples value by value, recomputed here from the files with the geometry
functions: the range view and its labels, the per-point arrays, the camera image and mapping, a
flip and a random crop drawn from torch's seed, points that cannot be used, the camera data set,
the checks on a frame's files (KITTI layout and PandaSet) and batches built in a worker."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from pyfu_registry.data import datasets
from pyfu_registry.data._io import read_image, read_rgb
from pyfu_registry.data.config import DataConfig, range_view_geometry
from pyfu_registry.data.datasets import CameraDataset, FusionDataset, build_dataset, collate
from pyfu_registry.data.label_config import load_label_config
from pyfu_registry.data.semantic_kitti import frame_paths, read_label, read_scan, write_scan
from pyfu_registry.errors import DataError
from pyfu_registry.geometry.calibration import load_kitti_calib
from pyfu_registry.geometry.camera import project_to_image, projection_mapping
from pyfu_registry.geometry.spherical import normalise_range_image, spherical_projection
from pyfu_registry.data.transforms import (
    augment_camera, fit_camera, flip_pixels, flip_projection, normalise_camera, random_range_crop,
)

from data_fixtures import TINY_IMAGE, tiny_data_config, tiny_root, write_tiny  # noqa: F401
from test_data_pandaset import _config as pandaset_config, write_fixture as write_pandaset


def _expected(config: DataConfig, sequence: str = "08", frame: int = 0, flip: bool = False) -> dict:
    """A sample of the tiny synthetic set computed here from its files."""
    paths = frame_paths(config.root, sequence, frame)
    points = read_scan(paths.scan)
    labels = load_label_config("semantic-kitti").map_labels(read_label(paths.label, len(points))[0])
    ri = config.range_image
    proj = spherical_projection(points[:, :3], points[:, 3], height=ri.height, width=ri.width,
                                fov_up=ri.fov_up_deg, fov_down=ri.fov_down_deg, **range_view_geometry(config))
    hw = (config.camera_image.height, config.camera_image.width)
    rgb = read_rgb(paths.image)
    calib = load_kitti_calib(paths.calib)
    uv, in_view = project_to_image(points[:, :3], calib.P2, calib.Tr, rgb.shape[:2])
    inside = np.nan_to_num(uv, nan=-1.0)
    in_view = in_view & (inside[:, 0] < hw[1]) & (inside[:, 1] < hw[0])
    image = fit_camera(rgb, None, hw)[0]
    if flip:
        proj = flip_projection(proj, range_view_geometry(config)["forward"])
        uv, image = flip_pixels(uv, hw[1]), image[:, ::-1]
    means, stds = datasets.normalisation(config)
    return {"points": points, "labels": labels, "proj": proj, "uv": uv, "in_view": in_view, "paths": paths,
            "range_image": normalise_range_image(proj, means, stds),
            "range_labels": np.append(labels, 0)[proj.index_image],
            "camera_image": normalise_camera(np.ascontiguousarray(image)),
            "mapping": projection_mapping(proj, uv, in_view, config.overlap.crop(), hw)}


def test_a_fusion_sample_is_the_frames_range_view_labels_camera_and_mapping(tiny_root) -> None:
    config = tiny_data_config(tiny_root)
    sample = build_dataset(config, "valid", "fusion")[0]
    want = _expected(config)
    proj = want["proj"]
    assert set(sample) == {"range_image", "range_labels", "meta", "camera_image", "mapping", *datasets.POINT_KEYS}
    assert np.array_equal(sample["range_image"].numpy(), want["range_image"])
    assert np.array_equal(sample["range_labels"].numpy(), want["range_labels"])
    assert sample["range_labels"].dtype == torch.int64
    assert np.array_equal(sample["proj_x"].numpy(), proj.proj_x) and np.array_equal(sample["proj_y"].numpy(), proj.proj_y)
    assert np.array_equal(sample["unproj_range"].numpy(), proj.unproj_range)
    assert np.array_equal(sample["point_labels"].numpy(), want["labels"])
    assert np.array_equal(sample["point_in_fov"].numpy(), want["in_view"]) and want["in_view"].any()
    assert torch.equal(sample["camera_image"], want["camera_image"])
    assert np.array_equal(sample["mapping"].numpy(), want["mapping"]) and want["mapping"][2].any()
    paths = want["paths"]
    assert sample["meta"] == {"sequence": "08", "frame": "000000", "scan": str(paths.scan), "label": str(paths.label),
                              "image": str(paths.image)}


def test_a_training_batch_sample_counts_its_points_and_maps_only_the_winners_the_same(tiny_root) -> None:
    config = tiny_data_config(tiny_root)
    batch = build_dataset(config, "train", "fusion", {"flip": 0.0})
    full = build_dataset(config, "train", "fusion")
    assert not batch.per_point and full.per_point
    sample, reference = batch[1], full[1]
    assert not set(datasets.POINT_KEYS) & set(sample)
    assert sample["num_points"].dtype == torch.int64 and sample["num_points"].item() == len(reference["proj_x"])
    assert torch.equal(sample["mapping"], reference["mapping"]) and sample["mapping"][2].any()
    assert torch.equal(sample["range_image"], reference["range_image"])
    assert torch.equal(sample["camera_image"], reference["camera_image"])
    lidar = build_dataset(config, "train", "lidar", {})
    assert set(lidar[0]) == {"range_image", "range_labels", "meta", "num_points"}


def test_a_flipped_sample_mirrors_range_view_camera_and_mapping_together(tiny_root) -> None:
    config = tiny_data_config(tiny_root, overlap={"top": 0, "left": 50, "height": 10, "width": 28})
    flipped = FusionDataset(config, ["08"], "fusion", {"flip": 1.0})[0]
    want = _expected(config, flip=True)
    assert np.array_equal(flipped["range_image"].numpy(), want["range_image"])
    assert np.array_equal(flipped["range_labels"].numpy(), want["range_labels"])
    assert np.array_equal(flipped["proj_x"].numpy(), want["proj"].proj_x)
    assert torch.equal(flipped["camera_image"], want["camera_image"])
    assert np.array_equal(flipped["mapping"].numpy(), want["mapping"])
    # Flip probability 0.5: both outcomes occur over seeds, each one exactly the flipped or unflipped sample.
    plain = FusionDataset(config, ["08"], "fusion")[0]["range_image"]
    seen = set()
    for seed in range(12):
        torch.manual_seed(seed)
        image = FusionDataset(config, ["08"], "fusion", {"flip": 0.5})[0]["range_image"]
        seen.add("flipped" if torch.equal(image, flipped["range_image"]) else
                 "plain" if torch.equal(image, plain) else "other")
    assert seen == {"flipped", "plain"}


def test_a_random_crop_is_the_window_torchs_seed_draws_and_points_outside_it_are_unlabelled(tiny_root) -> None:
    config = tiny_data_config(tiny_root)
    full = FusionDataset(config, ["08"], "lidar")[0]
    torch.manual_seed(7)
    cropped = FusionDataset(config, ["08"], "lidar", {"crop": (6, 40)})[0]
    torch.manual_seed(7)
    window = random_range_crop(config.range_image.height, config.range_image.width, (6, 40), datasets._rng())
    rows, cols = slice(window.top, window.top + 6), slice(window.left, window.left + 40)
    assert window.left > 0 and window.top > 0
    assert torch.equal(cropped["range_image"], full["range_image"][:, rows, cols])
    assert torch.equal(cropped["range_labels"], full["range_labels"][rows, cols])
    x, y = full["proj_x"], full["proj_y"]
    inside = (x >= window.left) & (x < window.left + 40) & (y >= window.top) & (y < window.top + 6)
    assert inside.any() and not inside.all()
    assert torch.equal(cropped["proj_x"], (x - window.left).clamp(0, 39))
    assert torch.equal(cropped["proj_y"], (y - window.top).clamp(0, 5))
    assert torch.equal(cropped["point_labels"], torch.where(inside, full["point_labels"], 0))
    assert torch.equal(cropped["unproj_range"], full["unproj_range"])
    assert torch.equal(cropped["point_in_fov"], full["point_in_fov"])


def test_per_point_arrays_by_hand() -> None:
    proj = spherical_projection(np.array([[5.0, 0.0, 0.0], [0.0, 5.0, 0.0], [-5.0, 0.0, 0.0]]), np.ones(3),
                                height=4, width=8, fov_up=10.0, fov_down=-10.0)
    arrays = datasets._per_point(proj, np.array([3, 4, 5]), None, None)
    assert arrays["proj_x"].tolist() == proj.proj_x.tolist() and arrays["proj_x"].dtype == torch.int64
    assert arrays["proj_y"].dtype == torch.int64 and arrays["unproj_range"].dtype == torch.float32
    assert arrays["point_labels"].tolist() == [3, 4, 5] and arrays["point_in_fov"].tolist() == [False] * 3
    x = proj.proj_x.tolist()
    window = datasets.Crop(0, min(x) + 1, 4, max(x) - min(x))  # leaves the leftmost column out
    cut = datasets._per_point(proj, np.array([3, 4, 5]), np.array([True, False, True]), window)
    assert cut["point_in_fov"].tolist() == [True, False, True]
    assert cut["proj_x"].tolist() == [max(0, min(c - window.left, window.width - 1)) for c in x]
    assert cut["point_labels"].tolist() == [0 if c == min(x) else label for c, label in zip(x, [3, 4, 5])]
    bottom = datasets._per_point(proj, np.array([3, 4, 5]), None, datasets.Crop(1, 0, 2, 8))
    assert bottom["proj_y"].tolist() == [max(0, min(r - 1, 1)) for r in proj.proj_y.tolist()]
    assert bottom["point_labels"].tolist() == [label if 1 <= r < 3 else 0 for r, label in zip(proj.proj_y.tolist(), [3, 4, 5])]


def test_camera_pixels_beyond_the_configured_image_are_out_of_view_and_a_flip_mirrors_them() -> None:
    uv = np.array([[1.0, 1.0], [9.5, 1.0], [1.0, 4.5], [np.nan, np.nan], [9.0, 3.0]])
    seen = np.array([True, True, True, False, True])
    asked = []

    def view(indices):
        asked.append(indices)
        return (uv, seen) if indices is None else (uv[indices], seen[indices])

    pixels, in_view = datasets._camera_pixels(view, None, (4, 10), False)
    assert in_view.tolist() == [True, True, False, False, True] and pixels is uv
    pixels, in_view = datasets._camera_pixels(view, np.array([1, 2]), (4, 10), True)
    assert in_view.tolist() == [True, False] and np.array_equal(pixels, flip_pixels(uv[[1, 2]], 10))
    assert asked[0] is None and asked[1].tolist() == [1, 2]


def test_points_that_cannot_be_used_move_to_the_origin_unlabelled_and_out_of_view() -> None:
    points = np.array([[1.0, 2.0, 3.0, 0.5], [np.nan, 1.0, 1.0, 0.1], [4.0, 5.0, 6.0, np.inf]], dtype=np.float32)
    uv = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])

    def view(indices):
        return (uv, np.ones(3, bool)) if indices is None else (uv[indices], np.ones(len(indices), bool))

    frame = datasets._Frame(points, np.array([7, 8, 9]), None, view, {"scan": "seq/000001.bin"})
    with pytest.warns(UserWarning, match=r"seq/000001.bin") as caught:
        usable = datasets._usable(frame)
    assert len(caught) == 1
    assert usable.points.tolist()[0] == [1.0, 2.0, 3.0, 0.5] and not usable.points[1:].any()
    assert usable.labels.tolist() == [7, 0, 0] and frame.labels.tolist() == [7, 8, 9]
    all_uv, all_in = usable.camera_view(None)
    assert all_in.tolist() == [True, False, False] and all_uv[0].tolist() == [1.0, 2.0] and np.isnan(all_uv[1:]).all()
    some_uv, some_in = usable.camera_view(np.array([2, 0]))
    assert some_in.tolist() == [False, True] and np.isnan(some_uv[0]).all() and some_uv[1].tolist() == [1.0, 2.0]
    with pytest.warns(UserWarning):
        no_view = datasets._usable(datasets._Frame(points, np.array([7, 8, 9]), None, None, {"scan": "s"}))
    assert no_view.camera_view is None
    good = datasets._Frame(points[:1], np.array([7]), None, view, {"scan": "s"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert datasets._usable(good) is good


def test_a_fusion_sample_with_unusable_points_keeps_them_out_of_the_range_view_and_the_camera(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=1, sequences=("08",))
    paths = frame_paths(root, "08", 0)
    points = read_scan(paths.scan)
    points[:5, 0] = np.nan
    write_scan(paths.scan, points)
    config = tiny_data_config(root)
    with pytest.warns(UserWarning, match="000000.bin"):
        sample = FusionDataset(config, ["08"], "fusion")[0]
    assert sample["point_labels"][:5].eq(0).all() and sample["unproj_range"][:5].eq(0).all()
    assert not sample["point_in_fov"][:5].any() and sample["point_in_fov"][5:].any()
    index = np.arange(len(points))
    moved = np.where(index[:, None] < 5, 0.0, points)
    proj = spherical_projection(moved[:, :3], moved[:, 3], height=16, width=128,
                                fov_up=2.0, fov_down=-24.8, **range_view_geometry(config))
    assert not np.isin(proj.index_image, index[:5]).any()  # no pixel is won by an unusable point
    assert np.array_equal(sample["range_labels"].numpy(), np.append(np.where(index < 5, 0, sample["point_labels"]), 0)[proj.index_image])


def test_the_camera_data_set_maps_the_rendered_labels_of_its_splits_sequences(tiny_root) -> None:
    config = tiny_data_config(tiny_root)
    train, valid = CameraDataset(config, "train"), CameraDataset(config, "valid")
    assert train.kind == "kitti_layout" and len(train) == 3 and len(valid) == 3
    assert [Path(image).parent.parent.name for image, _ in train.items] == ["00"] * 3
    assert [Path(image).parent.parent.name for image, _ in valid.items] == ["08"] * 3
    paths = frame_paths(tiny_root, "08", 1)
    sample = valid[1]
    raw = read_image(paths.camera_label, -1)
    labels = load_label_config("semantic-kitti").map_labels(raw)
    image, labels = fit_camera(read_rgb(paths.image), labels, TINY_IMAGE)
    assert torch.equal(sample["camera_image"], normalise_camera(image))
    assert np.array_equal(sample["camera_labels"].numpy(), labels) and sample["camera_labels"].dtype == torch.int64
    assert (labels > 0).any()
    assert sample["meta"] == {"image": str(paths.image), "label": str(paths.camera_label)}
    torch.manual_seed(3)
    augmented = CameraDataset(config, "valid", {"flip": 1.0, "rotation_deg": 5.0})[1]
    torch.manual_seed(3)
    image, labels = augment_camera(read_rgb(paths.image), load_label_config("semantic-kitti").map_labels(raw),
                                   datasets._rng(), flip=1.0, rotation_deg=5.0)
    image, labels = fit_camera(image, labels, TINY_IMAGE)
    assert torch.equal(augmented["camera_image"], normalise_camera(image))
    assert np.array_equal(augmented["camera_labels"].numpy(), labels)
    cropped = CameraDataset(config, "valid", {"crop": (20, 30)})[0]
    assert cropped["camera_image"].shape == (3, 20, 30) and cropped["camera_labels"].shape == (20, 30)


def test_the_camera_data_set_names_a_missing_file_a_label_of_another_size_and_a_set_without_camera_labels(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=2, sequences=("00", "08"))
    config = tiny_data_config(root)
    first, second = frame_paths(root, "00", 0), frame_paths(root, "00", 1)
    assert CameraDataset._problem((first.image, first.camera_label)) is None
    second.camera_label.unlink()
    assert CameraDataset._problem((second.image, second.camera_label)) == f"{second.camera_label}: camera label image is missing"
    with pytest.raises(DataError, match=f"^{second.camera_label}: camera label image is missing$"):
        CameraDataset(config, "train")
    skipping = config.model_copy(update={"skip_bad_samples": True})
    with pytest.warns(UserWarning, match="skipped 1 bad camera sample"):
        assert len(CameraDataset(skipping, "train")) == 1
    first.image.unlink()
    assert CameraDataset._problem((first.image, first.camera_label)) == f"{first.image}: camera image is missing"
    valid = frame_paths(root, "08", 0)
    import cv2
    cv2.imwrite(str(valid.camera_label), np.zeros((5, 7), np.uint8))
    with pytest.raises(DataError) as refused:
        CameraDataset(config, "valid")[0]
    assert str(refused.value) == f"{valid.camera_label}: label size (5, 7) differs from image size {TINY_IMAGE}"
    kitti = config.model_copy(update={"dataset": "semantic_kitti"})
    with pytest.raises(DataError) as refused:
        CameraDataset(kitti, "train")
    assert str(refused.value) == (f"{root}: the semantic_kitti data set has no camera labels; set data.camera_root to a "
                                  "KITTI semantic segmentation folder for the camera stage")


def test_the_kitti_layout_checks_name_each_file_at_fault(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=2, sequences=("00",))
    labels = load_label_config("semantic-kitti")
    lidar = datasets._KittiLayoutSource(root, ["00"], labels, camera=False)
    fusion = datasets._KittiLayoutSource(root, ["00"], labels, camera=True)
    frame = lidar.frames[0]
    assert [f.frame for f in lidar.frames] == ["000000", "000001"] and lidar.problem(frame) is None
    size = frame.scan.stat().st_size
    assert not lidar.is_empty(frame)
    frame.image.unlink()
    assert lidar.problem(frame) is None  # a lidar sample does without the camera
    assert fusion.problem(frame) == f"{frame.image}: camera image is missing"
    frame.calib.rename(frame.calib.with_suffix(".bak"))
    assert fusion.problem(frame) == f"{frame.calib}: calibration file is missing"
    frame.calib.mkdir()
    assert lidar.problem(frame) == f"{frame.calib}: calibration file is a directory, not a file"
    frame.calib.rmdir()
    frame.calib.with_suffix(".bak").rename(frame.calib)
    label = frame.label.read_bytes()
    frame.label.write_bytes(label[:-4])
    assert lidar.problem(frame) == f"{frame.label}: {size // 16 - 1} labels for a scan of {size // 16} points"
    frame.label.unlink()
    assert lidar.problem(frame) is None  # an unlabelled frame reads as 0
    loaded = lidar.load(0, image=False, geometry=False)
    assert not loaded.labels.any() and len(loaded.labels) == size // 16 and loaded.camera_view is None
    strict = datasets._KittiLayoutSource(root, ["00"], labels, camera=False, require_labels=True)
    assert strict.problem(frame) == f"{frame.label}: label file is missing"
    frame.scan.write_bytes(frame.scan.read_bytes()[:-3])
    assert lidar.problem(frame) == f"{frame.scan}: size {size - 3} bytes is not a multiple of 16 (truncated scan?)"
    frame.scan.unlink()
    assert lidar.problem(frame) == f"{frame.scan}: scan file is missing"
    frame.scan.write_bytes(b"")
    assert lidar.is_empty(frame)
    shutil.rmtree(root / "sequences" / "00" / "labels")
    with pytest.raises(DataError) as refused:
        datasets._KittiLayoutSource(root, ["00"], labels, camera=False, require_labels=True)
    assert str(refused.value).startswith(f"{root / 'sequences' / '00' / 'labels'}: label folder of training sequence 00 is missing")
    (root / "sequences" / "05" / "velodyne").mkdir(parents=True)
    with pytest.warns(UserWarning, match=f"^no \\*.bin scans in {root / 'sequences' / '05' / 'velodyne'}$"):
        assert len(datasets._KittiLayoutSource(root, ["00", "05"], labels, camera=False).frames) == 2
    with pytest.raises(DataError, match="^no \\*.bin scans in "):
        datasets._KittiLayoutSource(root, ["05"], labels, camera=False)


def test_a_lidar_sample_takes_the_camera_geometry_from_the_png_header_without_decoding(tiny_root, monkeypatch) -> None:
    config = tiny_data_config(tiny_root)
    fusion = FusionDataset(config, ["08"], "fusion")[2]
    source = FusionDataset(config, ["08"], "lidar").source
    monkeypatch.setattr(datasets, "read_rgb", lambda path: pytest.fail(f"decoded {path}"))
    frame = source.load(2, image=False, geometry=True)
    assert frame.image is None and frame.camera_view is not None
    uv, in_view = frame.camera_view(None)
    assert np.array_equal(in_view, project_to_image(frame.points[:, :3], source.calib(source.frames[2]).P2,
                                                    source.calib(source.frames[2]).Tr, TINY_IMAGE)[1])
    assert source.calib(source.frames[0]) is source.calib(source.frames[2])  # one calibration read per sequence
    assert source.load(2, image=False, geometry=False).camera_view is None
    lidar = FusionDataset(config, ["08"], "lidar")[2]
    assert torch.equal(lidar["point_in_fov"], fusion["point_in_fov"]) and lidar["point_in_fov"].any()


def test_the_pandaset_checks_name_each_missing_file_and_its_samples_carry_its_paths(tmp_path) -> None:
    seq = write_pandaset(tmp_path)
    labels = load_label_config("pandaset")
    lidar = datasets._PandaSetSource(tmp_path, ["001"], labels, camera=False, camera_name="front_camera")
    fusion = datasets._PandaSetSource(tmp_path, ["001"], labels, camera=True, camera_name="front_camera")
    assert lidar.frames == [("001", 0), ("001", 1)] and not lidar.is_empty(("001", 0))
    assert lidar.problem(("001", 1)) is None and fusion.problem(("001", 1)) is None
    camera = seq / "camera" / "front_camera"
    for path in (camera / "01.jpg", camera / "intrinsics.json", camera / "poses.json"):
        moved = path.rename(path.with_suffix(".bak"))
        assert lidar.problem(("001", 1)) is None
        assert fusion.problem(("001", 1)) == f"{path}: file is missing"
        moved.rename(path)
    for path in (seq / "lidar" / "01.pkl.gz", seq / "lidar" / "poses.json", seq / "annotations" / "semseg" / "01.pkl.gz"):
        moved = path.rename(path.with_suffix(".bak"))
        assert lidar.problem(("001", 1)) == f"{path}: file is missing"
        moved.rename(path)
    frame = fusion.load(1, image=True, geometry=True)
    assert frame.image is not None and frame.camera_view is not None
    assert frame.meta == {"sequence": "001", "frame": "01", "scan": str(seq / "lidar" / "01.pkl.gz"),
                          "label": str(seq / "annotations" / "semseg" / "01.pkl.gz"), "image": str(camera / "01.jpg")}
    geometry = lidar.load(1, image=False, geometry=True)
    assert geometry.image is None and geometry.camera_view is not None
    uv, in_view = geometry.camera_view(None)
    assert np.array_equal(in_view, frame.camera_view(None)[1]) and in_view.any()
    assert lidar.load(1, image=False, geometry=False).camera_view is None
    (camera / "01.jpg").unlink()
    assert lidar.load(1, image=False, geometry=True).camera_view is None  # no image: no camera geometry
    (seq.parent / "002" / "lidar").mkdir(parents=True)
    with pytest.warns(UserWarning, match=r"^no \*.pkl.gz sweeps in .*002/lidar$"):
        assert len(datasets._PandaSetSource(tmp_path, ["001", "002"], labels, False, "front_camera").frames) == 2
    with pytest.raises(DataError, match=r"^no \*.pkl.gz sweeps in "):
        datasets._PandaSetSource(tmp_path, ["002"], labels, False, "front_camera")


def test_a_pandaset_fusion_sample_is_its_frames_projection_and_mapping(tmp_path) -> None:
    write_pandaset(tmp_path)
    config = pandaset_config(tmp_path)
    dataset = FusionDataset(config, ["001"], "fusion")
    assert isinstance(dataset.source, datasets._PandaSetSource)
    sample = dataset[0]
    frame = dataset.source.load(0, image=True, geometry=True)
    ri = config.range_image
    proj = spherical_projection(frame.points[:, :3], frame.points[:, 3], height=ri.height, width=ri.width,
                                fov_up=ri.fov_up_deg, fov_down=ri.fov_down_deg, **range_view_geometry(config))
    hw = (config.camera_image.height, config.camera_image.width)
    uv, in_view = datasets._camera_pixels(frame.camera_view, None, hw, False)
    assert np.array_equal(sample["point_in_fov"].numpy(), in_view) and in_view.any()
    assert np.array_equal(sample["mapping"].numpy(), projection_mapping(proj, uv, in_view, config.overlap.crop(), hw))
    assert np.array_equal(sample["range_labels"].numpy(), np.append(frame.labels, 0)[proj.index_image])
    assert torch.equal(sample["camera_image"], normalise_camera(frame.image))


def test_the_fusion_data_set_refuses_what_it_cannot_build_naming_it(tiny_root, tmp_path) -> None:
    config = tiny_data_config(tiny_root)
    with pytest.raises(ValueError, match="^FusionDataset purpose must be 'fusion' or 'lidar', got 'camera'$"):
        FusionDataset(config, ["08"], "camera")
    with pytest.raises(ValueError, match="^no random crop in the fusion stage"):
        FusionDataset(config, ["08"], "fusion", {"crop": (8, 8)})
    assert len(FusionDataset(config, ["08"], "lidar", {"crop": (8, 8)})) == 3
    with pytest.raises(DataError, match=f"^{tmp_path / 'nowhere'}: data set root is missing$"):
        FusionDataset(config, ["08"], root=tmp_path / "nowhere")
    wide = tiny_data_config(tiny_root, overlap={"top": 0, "left": 120, "height": 10, "width": 28})
    with pytest.raises(DataError, match="does not fit the 16x128 range image"):
        FusionDataset(wide, ["08"], "lidar")
    assert len(FusionDataset(config, ["00", "08"], "lidar", root=tiny_root)) == 6


def test_training_leaves_out_empty_scans_and_evaluation_keeps_them(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=3, sequences=("00",))
    paths = frame_paths(root, "00", 1)
    paths.scan.write_bytes(b"")
    paths.label.write_bytes(b"")
    config = tiny_data_config(root, valid_sequences=["00"])
    with pytest.warns(UserWarning, match=f"skipped 1 empty scan.*first: {paths.scan}$"):
        training = build_dataset(config, "train", "lidar", {})
    assert [f.frame for f in training.source.frames] == ["000000", "000002"]
    evaluation = build_dataset(config, "valid", "lidar")
    assert len(evaluation) == 3 and evaluation[1]["proj_x"].numel() == 0
    assert evaluation[1]["range_labels"].eq(0).all()


def test_build_dataset_gives_each_split_its_sequences_and_per_point_arrays_only_outside_training(tiny_root) -> None:
    config = tiny_data_config(tiny_root)
    assert isinstance(build_dataset(config, "valid", "camera"), CameraDataset)
    for split, augment, sequence, per_point in (("train", {}, "00", False), ("train", None, "00", True),
                                                 ("valid", {"flip": 0.5}, "08", True), ("valid", None, "08", True)):
        dataset = build_dataset(config, split, "lidar", augment)
        assert {f.sequence for f in dataset.source.frames} == {sequence}
        assert dataset.per_point is per_point and dataset.augment["flip"] == (augment or {}).get("flip", 0.0)
        assert dataset.source.require_labels is (split == "train")


def test_the_sample_stages_are_timed_only_when_asked(tiny_root) -> None:
    config = tiny_data_config(tiny_root)
    dataset = FusionDataset(config, ["08"], "fusion", {"flip": 1.0})
    dataset[0]
    with datasets.record_stage_times() as times:
        collate([dataset[0], dataset[1]])
    assert set(times) == {"read scan + labels", "image decode", "spherical projection", "augmentation (flip, crop)",
                          "labels + normalisation", "camera projection + mapping", "collate"}
    assert all(seconds > 0 for seconds in times.values())
    assert datasets._stage_times is None


def test_the_augmentation_generator_follows_torchs_seed() -> None:
    torch.manual_seed(5)
    first = datasets._rng().integers(0, 2**32, 4)
    torch.manual_seed(5)
    again = datasets._rng().integers(0, 2**32, 4)
    torch.manual_seed(6)
    other = datasets._rng().integers(0, 2**32, 4)
    assert first.tolist() == again.tolist() and first.tolist() != other.tolist()


class _Samples(torch.utils.data.Dataset):
    def __len__(self) -> int:
        return 4

    def __getitem__(self, index: int) -> dict:
        return {"range_image": torch.full((2, 3), float(index)), "proj_x": torch.arange(index + 1)}


def test_a_batch_built_in_a_worker_is_in_shared_memory_with_its_values() -> None:
    loader = DataLoader(_Samples(), batch_size=2, num_workers=1, collate_fn=collate)
    batches = list(loader)
    assert [b["num_points"].tolist() for b in batches] == [[1, 2], [3, 4]]
    assert batches[1]["proj_x"].tolist() == [[0, 1, 2, 0], [0, 1, 2, 3]]
    assert batches[1]["range_image"][:, 0, 0].tolist() == [2.0, 3.0]
    assert all(b[k].is_shared() for b in batches for k in ("proj_x", "range_image"))
    here = datasets._batch_tensor((2, 3), torch.int16)
    assert here.shape == (2, 3) and here.dtype == torch.int16 and not here.is_shared()


def test_a_camera_label_outside_the_learning_map_is_named_and_the_benchmarks_own_ids_are_not_strict(tmp_path) -> None:
    import cv2

    root = write_tiny(tmp_path / "root", scans=1, sequences=("08",))
    paths = frame_paths(root, "08", 0)
    raw = read_image(paths.camera_label, -1).astype(np.uint16)
    raw[0, 0] = 5000
    cv2.imwrite(str(paths.camera_label), raw)
    with pytest.raises(DataError) as refused:
        CameraDataset(tiny_data_config(root), "valid")[0]
    assert str(refused.value).startswith(f"{paths.camera_label}: label id(s) [5000] are not in the semantic-kitti learning map")
    from test_data_kitti_semantic import write_fixture as write_kitti_semantic

    kitti = write_kitti_semantic(tmp_path / "kitti", indices=(150,), hw=(40, 70))
    label_path = kitti / "training" / "semantic" / "000150_10.png"
    label = read_image(label_path, -1)
    label[0, 0] = 200  # no Cityscapes id: ignored (0) as the benchmark's tools do, not refused
    cv2.imwrite(str(label_path), label)
    config = DataConfig.model_validate({"dataset": "semantic_kitti", "root": str(tmp_path / "none"),
                                        "camera_root": str(kitti), "camera_image": {"height": 48, "width": 64}})
    dataset = CameraDataset(config, "valid")
    assert dataset.kind == "kitti_semantic" and dataset.labels.name == "cityscapes"
    sample = dataset[0]
    assert sample["camera_labels"][0, :3].tolist() == [0, 1, 1] and sample["camera_labels"][40:].eq(0).all()
    assert sample["camera_image"].shape == (3, 48, 64)  # 40 x 70 is cut and padded, not refused as too small


def test_a_camera_sample_with_blur_alone_is_augmented(tiny_root) -> None:
    config = tiny_data_config(tiny_root)
    paths = frame_paths(tiny_root, "08", 0)
    torch.manual_seed(4)
    blurred = CameraDataset(config, "valid", {"blur": 1.0})[0]
    torch.manual_seed(4)
    labels = load_label_config("semantic-kitti").map_labels(read_image(paths.camera_label, -1))
    image, labels = augment_camera(read_rgb(paths.image), labels, datasets._rng(), blur=1.0)
    assert torch.equal(blurred["camera_image"], normalise_camera(fit_camera(image, labels, TINY_IMAGE)[0]))
    assert not torch.equal(blurred["camera_image"], CameraDataset(config, "valid")[0]["camera_image"])


def test_a_pngs_size_is_read_from_all_four_bytes_of_each_side_and_a_missing_one_is_named(tmp_path) -> None:
    header = b"\x89PNG\r\n\x1a\n" + bytes([0, 0, 0, 13]) + b"IHDR"
    (tmp_path / "huge.png").write_bytes(header + (2**24 + 5).to_bytes(4, "big") + (2**24 + 7).to_bytes(4, "big") + bytes(8))
    assert datasets._png_size(tmp_path / "huge.png") == (2**24 + 7, 2**24 + 5)
    with pytest.raises(DataError, match=f"^{tmp_path / 'none.png'}: camera image is missing$"):
        datasets._png_size(tmp_path / "none.png")


def test_camera_pixels_on_the_far_edges_are_out_of_view() -> None:
    uv = np.array([[10.5, 1.0], [10.0, 1.0], [1.0, 4.0], [9.99, 3.99]])

    def view(indices):
        return uv, np.ones(len(uv), bool)

    assert datasets._camera_pixels(view, None, (4, 10), False)[1].tolist() == [False, False, False, True]


def test_points_without_a_camera_are_flagged_out_of_view_as_booleans() -> None:
    proj = spherical_projection(np.array([[5.0, 0.0, 0.0]]), np.ones(1), height=4, width=8, fov_up=10.0, fov_down=-10.0)
    assert datasets._per_point(proj, np.array([1]), None, None)["point_in_fov"].dtype == torch.bool


def test_the_unusable_points_warning_says_what_becomes_of_them() -> None:
    points = np.array([[np.nan, 1.0, 1.0, 0.1]], dtype=np.float32)
    with pytest.warns(UserWarning) as caught:
        datasets._usable(datasets._Frame(points, np.array([3]), None, None, {"scan": "a/b.bin"}))
    assert str(caught[0].message) == ("a/b.bin: 1 of 1 point(s) have a NaN or infinite coordinate or remission; they "
                                      "claim no range-view pixel, are ignored in training and metrics, and are "
                                      "predicted as unlabeled (0)")


def test_a_sample_without_augmentation_draws_nothing_from_torchs_generator(tiny_root) -> None:
    dataset = FusionDataset(tiny_data_config(tiny_root), ["08"], "fusion")
    torch.manual_seed(11)
    expected = torch.rand(3)
    torch.manual_seed(11)
    dataset[0]
    assert torch.equal(torch.rand(3), expected)


def test_each_augmentation_generator_has_its_own_seed() -> None:
    torch.manual_seed(0)
    assert len({int(datasets._rng().integers(0, 2**62)) for _ in range(300)}) == 300


def test_empty_scans_without_a_scan_path_are_named_by_themselves() -> None:
    with pytest.warns(UserWarning, match="first: b$"):
        assert datasets._without_empty_scans(["a", "b"], lambda f: f == "b", "pandaset") == ["a"]
    with pytest.raises(DataError, match=r"\(first: a\)$"):
        datasets._without_empty_scans(["a"], lambda f: True, "pandaset")


def test_a_batch_built_in_a_worker_keeps_each_arrays_dtype() -> None:
    class Typed(torch.utils.data.Dataset):
        def __len__(self) -> int:
            return 2

        def __getitem__(self, index: int) -> dict:
            return {"proj_x": torch.arange(index + 1), "point_in_fov": torch.ones(index + 1, dtype=torch.bool),
                    "range_labels": torch.full((2, 2), index, dtype=torch.int64)}

    (batch,) = list(DataLoader(Typed(), batch_size=2, num_workers=1, collate_fn=collate))
    assert batch["proj_x"].dtype == torch.int64 and batch["point_in_fov"].dtype == torch.bool
    assert batch["range_labels"].dtype == torch.int64 and batch["point_in_fov"].tolist() == [[True, False], [True, True]]


def test_another_pandaset_camera_is_read_and_a_class_outside_the_map_is_named(tmp_path) -> None:
    import pandas as pd

    seq = write_pandaset(tmp_path)
    (seq / "camera" / "front_camera").rename(seq / "camera" / "left_camera")
    labels = load_label_config("pandaset")
    fusion = datasets._PandaSetSource(tmp_path, ["001"], labels, camera=True, camera_name="left_camera")
    assert fusion.problem(("001", 0)) is None
    assert fusion.load(0, image=True, geometry=True).image is not None
    assert fusion.load(0, image=False, geometry=True).camera_view is not None
    semseg = seq / "annotations" / "semseg" / "01.pkl.gz"
    classes = pd.read_pickle(semseg, compression="gzip")
    classes.loc[0, "class"] = 99
    classes.to_pickle(semseg, compression="gzip")
    with pytest.raises(DataError, match=f"^{semseg}: label id\\(s\\) \\[99\\] are not in the pandaset learning map"):
        fusion.load(1, image=False, geometry=False)


def test_a_flipped_pandaset_sample_mirrors_about_its_own_forward_axis(tmp_path) -> None:
    write_pandaset(tmp_path)
    config = pandaset_config(tmp_path)
    flipped = FusionDataset(config, ["001"], "lidar", {"flip": 1.0})[0]
    frame = FusionDataset(config, ["001"], "lidar").source.load(0, image=False, geometry=True)
    ri, geometry = config.range_image, range_view_geometry(config)
    assert geometry["forward"] != "+x"
    proj = flip_projection(spherical_projection(frame.points[:, :3], frame.points[:, 3], height=ri.height, width=ri.width,
                                                fov_up=ri.fov_up_deg, fov_down=ri.fov_down_deg, **geometry),
                           geometry["forward"])
    assert np.array_equal(flipped["range_image"].numpy(), normalise_range_image(proj, *datasets.normalisation(config)))


def test_a_training_batch_maps_the_winners_of_the_crop_from_the_first_point_on_and_mirrored(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=1, sequences=("08",))
    config = tiny_data_config(root)
    reference = FusionDataset(config, ["08"], "fusion")[0]
    crop = config.overlap.crop()
    x, y = reference["proj_x"].numpy(), reference["proj_y"].numpy()
    in_crop = (x >= crop.left) & (x < crop.left + crop.width) & (y >= crop.top) & (y < crop.top + crop.height)
    # Point 0 becomes a point that wins a crop pixel in view: the winners' selection must keep index 0.
    proj = _expected(config)["proj"]
    winners = proj.index_image[crop.top:crop.top + crop.height, crop.left:crop.left + crop.width]
    first = int(next(i for i in winners[winners >= 0] if reference["point_in_fov"][i] and in_crop[i]))
    paths = frame_paths(root, "08", 0)
    points, labels = read_scan(paths.scan), np.fromfile(paths.label, dtype=np.uint32)
    order = np.r_[first, np.delete(np.arange(len(points)), first)]
    write_scan(paths.scan, points[order])
    labels[order].tofile(paths.label)
    full = FusionDataset(config, ["08"], "fusion")[0]
    batch = FusionDataset(config, ["08"], "fusion", per_point=False)[0]
    assert full["point_in_fov"][0] and torch.equal(batch["mapping"], full["mapping"])
    flipped_full = FusionDataset(config, ["08"], "fusion", {"flip": 1.0})[0]
    flipped_batch = FusionDataset(config, ["08"], "fusion", {"flip": 1.0}, per_point=False)[0]
    assert torch.equal(flipped_batch["mapping"], flipped_full["mapping"])
    assert not torch.equal(flipped_batch["mapping"], batch["mapping"])


def test_outside_training_a_sequence_needs_no_labels_and_keeps_its_empty_scans(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=2, sequences=("00",))
    frame_paths(root, "00", 1).scan.write_bytes(b"")
    shutil.rmtree(root / "sequences" / "00" / "labels")
    dataset = FusionDataset(tiny_data_config(root), ["00"], "lidar")
    assert len(dataset) == 2 and not dataset.source.require_labels


def test_the_data_sets_warnings_name_the_data_set(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=3, sequences=("00",))
    frame_paths(root, "00", 1).scan.write_bytes(b"")
    frame_paths(root, "00", 1).label.write_bytes(b"")
    truncated = frame_paths(root, "00", 2).scan
    truncated.write_bytes(truncated.read_bytes()[:-4])
    config = tiny_data_config(root, skip_bad_samples=True)
    with pytest.warns(UserWarning) as caught:
        FusionDataset(config, ["00"], "lidar", training=True)
    messages = [str(w.message) for w in caught]
    assert messages[0].startswith("skipped 1 bad synthetic sample(s) of 3; first: ")
    assert messages[1] == ("skipped 1 empty scan(s) (0 points) of the synthetic training split; first: "
                           f"{frame_paths(root, '00', 1).scan}")


def test_a_missing_stats_file_of_the_synthetic_set_is_said_in_full(tmp_path) -> None:
    root = write_tiny(tmp_path / "root", scans=1, sequences=("00",))
    (root / "stats.json").unlink()
    with pytest.warns(UserWarning) as caught:
        datasets.normalisation(tiny_data_config(root))
    assert str(caught[0].message) == (f"{root / 'stats.json'} is missing (an interrupted `pyfu data synth`?); "
                                      "normalising with the SemanticKITTI constants")


def test_a_batch_tensor_made_in_a_worker_is_shared_memory_of_its_dtype(monkeypatch) -> None:
    monkeypatch.setattr(torch.utils.data, "get_worker_info", lambda: object())  # as inside a DataLoader worker
    made = datasets._batch_tensor((2, 3), torch.int64)
    assert made.dtype == torch.int64 and made.shape == (2, 3) and made.is_shared()
    assert made.untyped_storage().nbytes() == 2 * 3 * 8
