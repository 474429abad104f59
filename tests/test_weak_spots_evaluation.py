"""Evaluation numbers worked out by hand, and edge cases of projection, kNN and the confusion matrix.

A checkpoint whose classifiers emit constant logits makes every prediction known, so the IoUs
that ``pyfu eval`` reports and the labels that ``pyfu predict`` writes can be computed exactly
from the data set's own samples (which pixels and points count is what is under test)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pyfu_registry.cli.main import main
from pyfu_registry.data.datasets import build_dataset
from pyfu_registry.data.label_config import load_label_config
from pyfu_registry.data.semantic_kitti import read_label
from pyfu_registry.geometry.spherical import spherical_projection
from pyfu_registry.metrics import ConfusionMatrix
from pyfu_registry.postprocess import knn_refine
from pyfu_registry.train.checkpoint import load_checkpoint, save_checkpoint
from train_fixtures import CROP, tiny_recipe_data, write_recipe

NUM_CLASSES = 20
TOP, LEFT, HEIGHT, WIDTH = CROP["top"], CROP["left"], CROP["height"], CROP["width"]


def hand_iou(prediction: np.ndarray, truth: np.ndarray) -> list[float]:
    """Per-class IoU over classes 1..19 of the points with a label (truth != 0), written out longhand."""
    keep = truth != 0
    prediction, truth = prediction[keep], truth[keep]
    ious = []
    for c in range(1, NUM_CLASSES):
        tp = np.sum((prediction == c) & (truth == c))
        fp = np.sum((prediction == c) & (truth != c))
        fn = np.sum((prediction != c) & (truth == c))
        ious.append(tp / (tp + fp + fn + 1e-15))
    return ious


def assert_report(part: dict, prediction: np.ndarray, truth: np.ndarray) -> None:
    ious = hand_iou(prediction, truth)
    assert part["points"] == int(np.sum(truth != 0))
    assert list(part["per_class"].values()) == pytest.approx(ious, abs=1e-12)
    assert part["miou"] == pytest.approx(sum(ious) / len(ious), abs=1e-12)


@pytest.fixture(scope="module")
def valid_samples(trained_run):
    recipe, _, _ = trained_run
    samples = [build_dataset(recipe.data, "valid", "fusion", None)[i] for i in range(6)]
    return [{k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in s.items()} for s in samples]


@pytest.fixture(scope="module")
def classes(valid_samples) -> tuple[int, int]:
    """The two most frequent labelled classes of the crop: the constant lidar and fused predictions."""
    labels = np.concatenate([s["range_labels"][TOP:TOP + HEIGHT, LEFT:LEFT + WIDTH].ravel() for s in valid_samples])
    counts = np.bincount(labels, minlength=NUM_CLASSES)
    counts[0] = 0
    first, second = np.argsort(counts)[::-1][:2]
    assert counts[second] > 0
    return int(first), int(second)


def constant_checkpoint(source, destination, lidar_class: int, fused_class: int):
    """The trained fusion checkpoint with both classifiers replaced by constant logits."""
    payload = load_checkpoint(source)
    for prefix, cls in (("lidar_backbone", lidar_class), ("fusion_network", fused_class)):
        weight = payload["model"][f"{prefix}.classifier.weight"]
        payload["model"][f"{prefix}.classifier.weight"] = torch.zeros_like(weight)
        bias = torch.zeros(NUM_CLASSES)
        bias[cls] = 1.0
        payload["model"][f"{prefix}.classifier.bias"] = bias
    return save_checkpoint(destination, payload)


def _recipe_file(trained_run, tmp_path):
    recipe, out, _ = trained_run
    return write_recipe(tmp_path / "tiny.yaml", tiny_recipe_data(recipe.data.root, out))


def _in_crop(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    return (px >= LEFT) & (px < LEFT + WIDTH) & (py >= TOP) & (py < TOP + HEIGHT)


def _eval(path, checkpoint, capsys, *extra) -> dict:
    assert main(["eval", str(path), "--checkpoint", str(checkpoint), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_constant_model_eval_ious_with_knn_are_known_exactly(trained_run, valid_samples, classes, tmp_path, capsys):
    c = classes[0]
    checkpoint = constant_checkpoint(trained_run[1] / "fusion", tmp_path / "const.pt", c, c)
    report = _eval(_recipe_file(trained_run, tmp_path), checkpoint, capsys)
    crop_truth = np.concatenate([s["range_labels"][TOP:TOP + HEIGHT, LEFT:LEFT + WIDTH].ravel() for s in valid_samples])
    fov_truth = np.concatenate([np.where(s["point_in_fov"], s["point_labels"], 0) for s in valid_samples])
    all_truth = np.concatenate([s["point_labels"] for s in valid_samples])
    # Every pixel says c, so every kNN vote is for c (or for the dropped ignore class of padding).
    for part in (report["fused"]["range_view"], report["lidar"]["range_view"]):
        assert_report(part, np.full_like(crop_truth, c), crop_truth)
    for part in (report["fused"]["points"], report["lidar"]["points"]):
        assert_report(part, np.full_like(fov_truth, c), fov_truth)
    assert_report(report["lidar"]["all_points"], np.full_like(all_truth, c), all_truth)


def test_constant_model_eval_without_knn_selects_crop_pixels_and_fov_points(trained_run, valid_samples, classes,
                                                                           tmp_path, capsys):
    lidar, fused = classes
    checkpoint = constant_checkpoint(trained_run[1] / "fusion", tmp_path / "const.pt", lidar, fused)
    report = _eval(_recipe_file(trained_run, tmp_path), checkpoint, capsys, "--no-knn")
    crop_truth = np.concatenate([s["range_labels"][TOP:TOP + HEIGHT, LEFT:LEFT + WIDTH].ravel() for s in valid_samples])
    assert_report(report["fused"]["range_view"], np.full_like(crop_truth, fused), crop_truth)
    assert_report(report["lidar"]["range_view"], np.full_like(crop_truth, lidar), crop_truth)
    fov_truth = np.concatenate([np.where(s["point_in_fov"], s["point_labels"], 0) for s in valid_samples])
    # A point in the camera FoV takes the fused label when its pixel lies in the crop, else the fallback.
    in_crop = np.concatenate([_in_crop(s["proj_x"], s["proj_y"]) for s in valid_samples])
    assert (in_crop & (fov_truth != 0)).any()
    assert_report(report["fused"]["points"], np.where(in_crop, fused, lidar), fov_truth)
    assert_report(report["lidar"]["points"], np.full_like(fov_truth, lidar), fov_truth)
    all_truth = np.concatenate([s["point_labels"] for s in valid_samples])
    assert_report(report["lidar"]["all_points"], np.full_like(all_truth, lidar), all_truth)


def test_constant_model_predict_labels_are_known_exactly(trained_run, valid_samples, classes, tmp_path, capsys):
    lidar, fused = classes
    checkpoint = constant_checkpoint(trained_run[1] / "fusion", tmp_path / "const.pt", lidar, fused)
    out = tmp_path / "pred"
    assert main(["predict", str(_recipe_file(trained_run, tmp_path)), "--checkpoint", str(checkpoint),
                 "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    inverse = load_label_config("semantic-kitti").learning_map_inv
    overlap_total = 0
    for sample in valid_samples:
        meta = sample["meta"]
        written, _ = read_label(out / "sequences" / meta["sequence"] / "predictions" / f"{int(meta['frame']):06d}.label")
        px, py = sample["proj_x"], sample["proj_y"]
        overlap = sample["point_in_fov"] & _in_crop(px, py)
        overlap_total += int(overlap.sum())
        # Outside the overlap: the lidar fallback, constant. Inside, where the whole 5x5 kNN window
        # lies in the crop (or off the top of the image): the fused constant.
        np.testing.assert_array_equal(written[~overlap], inverse[lidar])
        interior = overlap & (px - 2 >= LEFT) & (px + 2 < LEFT + WIDTH) & (py + 2 < TOP + HEIGHT)
        assert interior.any()
        np.testing.assert_array_equal(written[interior], inverse[fused])
    assert summary["fused"] == overlap_total
    assert summary["points"] == sum(len(s["point_labels"]) for s in valid_samples)


def test_range_view_labels_are_the_labels_of_the_winning_points(valid_samples):
    for sample in valid_samples:
        labels_rv = sample["range_labels"]
        px, py, depth, labels = sample["proj_x"], sample["proj_y"], sample["unproj_range"], sample["point_labels"]
        height, width = labels_rv.shape
        closest = np.full((height, width), np.inf)
        np.minimum.at(closest, (py, px), np.where(depth > 0, depth, np.inf))
        for y, x in zip(*np.nonzero(np.isfinite(closest))):
            winners = (py == y) & (px == x) & (depth == closest[y, x])
            assert labels_rv[y, x] in set(labels[winners].tolist()), (y, x)
            if winners.sum() == 1:
                assert labels_rv[y, x] == labels[winners][0]
        assert np.all(labels_rv[~np.isfinite(closest)] == 0)  # empty pixels carry no label


def test_the_range_image_for_knn_is_the_projections(tiny_root):
    """Inference rebuilds each scan's range image from its points for kNN: it must be the
    projection's own (closest point per pixel, -1 where none), as RangeNet++'s kNN expects."""
    from data_fixtures import tiny_data_config
    from pyfu_registry.inference import projected_range

    # The training fixtures' data set has 32x96 images (a mismatched size is refused, not padded).
    dataset = build_dataset(tiny_data_config(tiny_root, camera_image={"height": 32, "width": 96}), "valid", "fusion",
                            None)
    samples = [{k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in dataset[i].items()}
               for i in range(len(dataset))]
    for sample in samples:
        px, py = torch.as_tensor(sample["proj_x"]), torch.as_tensor(sample["proj_y"])
        depth = torch.as_tensor(sample["unproj_range"])
        height, width = sample["range_labels"].shape
        rebuilt = projected_range(depth, px, py, (height, width)).numpy()
        closest = np.full((height, width), np.inf)
        np.minimum.at(closest, (sample["proj_y"], sample["proj_x"]), np.where(sample["unproj_range"] > 0,
                                                                            sample["unproj_range"], np.inf))
        np.testing.assert_array_equal(rebuilt, np.where(np.isfinite(closest), closest, -1.0).astype(np.float32))
        assert (rebuilt > 0).any() and (rebuilt == -1).any()


def test_points_without_range_claim_no_pixel_and_near_points_count():
    """Range 0 (the origin; NaN/inf points are moved there at read time) claims nothing; 0.5 m does."""
    from pyfu_registry.inference import projected_range

    image = projected_range(torch.tensor([0.0, 0.5, 3.0, 2.0]), torch.tensor([0, 1, 2, 2]), torch.tensor([0, 0, 0, 0]),
                            (1, 4))
    assert image.tolist() == [[-1.0, 0.5, 2.0, -1.0]] and image.dtype == torch.float32


def test_point_in_crop_is_half_open():
    """Points on the crop's first row and column are inside, one past its last row or column outside."""
    from pyfu_registry.inference import point_in_crop
    from pyfu_registry.specs import Crop

    crop = Crop(top=2, left=3, height=4, width=5)
    px = torch.tensor([3, 7, 8, 2, 3, 3, 5])
    py = torch.tensor([2, 5, 3, 3, 6, 1, 4])
    assert point_in_crop(px, py, crop).tolist() == [True, True, False, False, False, False, True]


# -- edge cases --------------------------------------------------------------------------------

def _reference_index_image(points: np.ndarray, height: int, width: int, fov_up: float, fov_down: float):
    """RangeNet++'s laserscan.py: points written in order of decreasing range, the last write wins."""
    depth = np.linalg.norm(points, 2, axis=1)
    fov_down_rad, fov = fov_down / 180.0 * np.pi, (abs(fov_down) + abs(fov_up)) / 180.0 * np.pi
    yaw, pitch = -np.arctan2(points[:, 1], points[:, 0]), np.arcsin(points[:, 2] / depth)
    proj_x = np.clip(np.floor(0.5 * (yaw / np.pi + 1.0) * width), 0, width - 1).astype(np.int64)
    proj_y = np.clip(np.floor((1.0 - (pitch + abs(fov_down_rad)) / fov) * height), 0, height - 1).astype(np.int64)
    order = np.argsort(depth)[::-1]
    image = np.full((height, width), -1, dtype=np.int64)
    image[proj_y[order], proj_x[order]] = np.arange(len(points))[order]
    return image


def test_duplicate_points_winner_is_the_references():
    rng = np.random.default_rng(7)
    unique = rng.uniform(-20, 20, (60, 3)).astype(np.float32)
    unique[:, 2] = rng.uniform(-2, 0.5, 60)
    points = np.concatenate([unique, unique[:25], unique[:10]])  # exact duplicates, later in the scan
    points = np.concatenate([points, 1.5 * unique[:10]])  # and farther points behind some of them
    remission = np.arange(len(points), dtype=np.float32)  # tells the duplicates apart
    proj = spherical_projection(points, remission, height=16, width=64, fov_up=3.0, fov_down=-25.0)
    expected = _reference_index_image(points, 16, 64, 3.0, -25.0)
    np.testing.assert_array_equal(proj.index_image, expected)
    mask = expected >= 0
    np.testing.assert_array_equal(proj.remission_image[mask], remission[expected[mask]])
    # A duplicated point's pixel goes to one of its copies, never to the farther point behind it.
    for i in range(10):
        winner = proj.index_image[proj.proj_y[i], proj.proj_x[i]]
        assert np.array_equal(points[winner], points[i])


def test_knn_empty_neighbour_pixels_do_not_vote():
    # 7 x 7 range image: the point (range 1.0) sits in the centre pixel, label 2. Four real
    # neighbours at range 30 also say 2; every other pixel is empty (-1) with label 5. Were the
    # empty pixels taken at range -1 they would be the nearest (|-1 - 1| < |30 - 1|) and 5 would win.
    proj_range = torch.full((7, 7), -1.0)
    labels = torch.full((7, 7), 5, dtype=torch.long)
    for y, x in [(3, 3), (2, 3), (4, 3), (3, 2), (3, 4)]:
        proj_range[y, x], labels[y, x] = 30.0, 2
    proj_range[3, 3] = 1.0
    out = knn_refine(proj_range, torch.tensor([1.0]), labels, torch.tensor([3]), torch.tensor([3]),
                     num_classes=6, k=5, search=5, cutoff=0.0)
    assert out.tolist() == [2]
    # With the cutoff the far neighbours drop out; the empty pixels still never vote.
    out = knn_refine(proj_range, torch.tensor([1.0]), labels, torch.tensor([3]), torch.tensor([3]),
                     num_classes=6, k=5, search=5, cutoff=1.0)
    assert out.tolist() == [2]


@pytest.mark.parametrize("prediction, target, shown", [
    ([1, -1, 2], [1, 1, 2], "-1"),
    ([1, 1, 2], [0, -3, 2], "-3"),
    ([1, 20, 2], [1, 1, 2], "20"),
])
def test_confusion_matrix_refuses_ids_out_of_range_with_a_message(prediction, target, shown):
    matrix = ConfusionMatrix(NUM_CLASSES)
    with pytest.raises(ValueError, match=r"0\.\.19") as error:
        matrix.update(np.array(prediction), np.array(target))
    assert shown in str(error.value)
    assert matrix.matrix.sum() == 0  # nothing half-counted
