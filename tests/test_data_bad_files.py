"""Broken data as a user meets it: each case gives exit 2 naming the file (no traceback) or the
documented warning, the same way in ``train``, ``eval``, ``predict`` and ``eval-labels``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pyfu_registry.cli.main import main
from pyfu_registry.data.semantic_kitti import read_label, read_scan, write_label, write_scan
from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, write_dataset
from train_fixtures import tiny_recipe_data, write_recipe

LIDAR_STAGE = [{"name": "lidar", "iterations": 2, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]


@pytest.fixture(scope="session")
def good_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bad_files") / "good"
    write_dataset(root, SynthConfig(sequences=("00", "08"), scans=3, seed=5,
                                    scanner=ScannerConfig(beams=16, columns=128), image_hw=(32, 96)))
    return root


@pytest.fixture(scope="session")
def trained(good_root, tmp_path_factory) -> tuple[Path, Path]:
    """A recipe file and its lidar checkpoint, trained once on the good data."""
    out = tmp_path_factory.mktemp("bad_files_run") / "run"
    recipe = write_recipe(out.parent / "tiny.yaml", tiny_recipe_data(good_root, out, LIDAR_STAGE))
    assert main(["train", str(recipe)]) == 0
    return recipe, out / "lidar"


@pytest.fixture
def broken(good_root, tmp_path) -> Path:
    """A copy of the good data to break."""
    return Path(shutil.copytree(good_root, tmp_path / "broken"))


def seq(root: Path, sequence: str) -> Path:
    return root / "sequences" / sequence


def cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def run_command(command: str, root: Path, trained, tmp_path: Path, capsys, *extra) -> tuple[int, str, str]:
    """``command`` (train / eval / predict / eval-labels) on the data at ``root``."""
    recipe, checkpoint = trained
    data = ["--set", f"data.root={root}"]
    if command == "train":
        return cli(capsys, "train", recipe, *data, "--out", tmp_path / "run", *extra)
    if command == "eval":
        return cli(capsys, "eval", recipe, *data, "--checkpoint", checkpoint, "--json", *extra)
    if command == "predict":
        return cli(capsys, "predict", recipe, *data, "--checkpoint", checkpoint, "--out", tmp_path / "pred",
                   "--json", *extra)
    return cli(capsys, "eval-labels", "--dataset", root, "--predictions", root_with_predictions(root), "--json",
               *extra)


def root_with_predictions(root: Path) -> Path:
    """The ground truth copied as predictions (``ROOT/sequences/08/predictions``)."""
    target = seq(root, "08") / "predictions"
    if not target.exists():
        shutil.copytree(seq(root, "08") / "labels", target)
    return root


def assert_bad(result: tuple[int, str, str], *fragments: str) -> None:
    code, _, err = result
    assert code == 2, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err


# ---------------------------------------------------------------- a scan with 0 points

def make_empty(root: Path, sequence: str, frame: str = "000001") -> Path:
    (seq(root, sequence) / "velodyne" / f"{frame}.bin").write_bytes(b"")
    (seq(root, sequence) / "labels" / f"{frame}.label").write_bytes(b"")
    return seq(root, sequence) / "velodyne" / f"{frame}.bin"


def test_empty_scan_is_skipped_in_training_with_a_warning(broken, trained, tmp_path, capsys):
    scan = make_empty(broken, "00")
    with pytest.warns(UserWarning, match=f"skipped 1 empty scan.*{scan}"):
        code, _, err = run_command("train", broken, trained, tmp_path, capsys)
    assert code == 0, err


def test_empty_scan_predicts_an_empty_file_and_counts_no_points(broken, good_root, trained, tmp_path, capsys):
    make_empty(broken, "08")
    code, out, err = run_command("predict", broken, trained, tmp_path, capsys)
    assert code == 0, err
    predictions = tmp_path / "pred" / "sequences" / "08" / "predictions"
    assert (predictions / "000001.label").stat().st_size == 0
    assert (predictions / "000000.label").stat().st_size == (seq(broken, "08") / "labels" / "000000.label").stat().st_size
    code, _, err = cli(capsys, "eval-labels", "--dataset", broken, "--predictions", tmp_path / "pred", "--json", "--fov")
    assert code == 0, err
    code, out, err = run_command("eval", broken, trained, tmp_path, capsys)
    assert code == 0, err
    broken_report = json.loads(out)
    # The empty scan adds no points: the same as evaluating the data without it.
    for suffix in (".bin", ".label", ".png"):
        folder = {".bin": "velodyne", ".label": "labels", ".png": "image_2"}[suffix]
        (seq(broken, "08") / folder / f"000001{suffix}").unlink()
    code, out, err = run_command("eval", broken, trained, tmp_path, capsys)
    assert code == 0, err
    without = json.loads(out)
    assert broken_report["scans"] == without["scans"] + 1
    assert broken_report["lidar"] == without["lidar"]


# ---------------------------------------------------------------- NaN / inf points

BAD_POINTS = np.arange(0, 40, 2)  # every other point of the first 40


def poison(root: Path, sequence: str, frame: str = "000000") -> Path:
    """NaN x for half of BAD_POINTS, infinite remission for the other half."""
    path = seq(root, sequence) / "velodyne" / f"{frame}.bin"
    points = read_scan(path)
    points[BAD_POINTS[::2], 0] = np.nan
    points[BAD_POINTS[1::2], 3] = np.inf
    write_scan(path, points)
    return path


def delete_points(root: Path, sequence: str, frame: str = "000000") -> None:
    """The same frame with the poisoned points removed altogether."""
    scan_path, label_path = seq(root, sequence) / "velodyne" / f"{frame}.bin", seq(root, sequence) / "labels" / f"{frame}.label"
    points = read_scan(scan_path)
    semantic, instance = read_label(label_path, len(points))
    keep = np.ones(len(points), dtype=bool)
    keep[BAD_POINTS] = False
    write_scan(scan_path, points[keep])
    write_label(label_path, semantic[keep], instance[keep])


def test_non_finite_points_train_without_nan_loss(broken, trained, tmp_path, capsys):
    scan = poison(broken, "00")
    with pytest.warns(UserWarning, match=f"{scan}: 20 of .* NaN or infinite"):
        code, _, err = run_command("train", broken, trained, tmp_path, capsys)
    assert code == 0, err


def test_non_finite_points_predicted_0_and_others_unchanged(broken, trained, tmp_path, capsys):
    scan = poison(broken, "08")
    with pytest.warns(UserWarning, match=f"{scan}: 20 of .* NaN or infinite"):
        code, out, err = run_command("eval", broken, trained, tmp_path / "a", capsys)
        assert code == 0, err
        poisoned_report = json.loads(out)
        code, _, err = run_command("predict", broken, trained, tmp_path / "a", capsys)
        assert code == 0, err
    clean = Path(shutil.copytree(broken, tmp_path / "clean"))
    delete_points(clean, "08")
    code, out, err = run_command("eval", clean, trained, tmp_path / "b", capsys)
    assert code == 0, err
    assert poisoned_report["lidar"] == json.loads(out)["lidar"]
    code, _, err = run_command("predict", clean, trained, tmp_path / "b", capsys)
    assert code == 0, err
    poisoned, _ = read_label(tmp_path / "a" / "pred" / "sequences" / "08" / "predictions" / "000000.label")
    cleaned, _ = read_label(tmp_path / "b" / "pred" / "sequences" / "08" / "predictions" / "000000.label")
    keep = np.ones(len(poisoned), dtype=bool)
    keep[BAD_POINTS] = False
    assert (poisoned[BAD_POINTS] == 0).all()
    np.testing.assert_array_equal(poisoned[keep], cleaned)
    with pytest.warns(UserWarning, match="NaN or infinite"):
        code, _, err = run_command("eval-labels", broken, trained, tmp_path, capsys, "--fov")
    assert code == 0, err


# ---------------------------------------------------------------- a directory where a file belongs

@pytest.mark.parametrize("command", ["train", "eval", "predict", "eval-labels"])
@pytest.mark.parametrize("folder, suffix", [("velodyne", ".bin"), ("labels", ".label"), ("image_2", ".png")])
def test_directory_instead_of_a_file(broken, trained, tmp_path, capsys, command, folder, suffix):
    sequence = "00" if command == "train" else "08"
    path = seq(broken, sequence) / folder / f"000001{suffix}"
    path.unlink()
    path.mkdir()
    extra = ("--fov",) if command == "eval-labels" else ()
    assert_bad(run_command(command, broken, trained, tmp_path, capsys, *extra), str(path), "is a directory")


# ---------------------------------------------------------------- stats.json

BAD_STATS = [
    ({"means": ["a", 0, 0, 0, 0], "stds": [1, 1, 1, 1, 1]}, "finite numbers"),
    ({"means": [0, 0, 0, 0, 0], "stds": [1, 0, 1, 1, 1]}, "positive"),
    ({"means": [0, 0, 0, 0], "stds": [1, 1, 1, 1]}, "5 numbers"),
    ({"means": [0, 0, float("nan"), 0, 0], "stds": [1, 1, 1, 1, 1]}, "finite numbers"),
]


@pytest.mark.parametrize("stats, message", BAD_STATS)
def test_bad_normalisation_statistics_refused_in_training(broken, trained, tmp_path, capsys, stats, message):
    (broken / "stats.json").write_text(json.dumps(stats))
    assert_bad(run_command("train", broken, trained, tmp_path, capsys), str(broken / "stats.json"), message)


@pytest.mark.parametrize("command", ["eval", "predict"])
def test_bad_normalisation_statistics_refused_in_evaluation(broken, trained, tmp_path, capsys, command):
    (broken / "stats.json").write_text(json.dumps(BAD_STATS[1][0]))
    assert_bad(run_command(command, broken, trained, tmp_path, capsys), str(broken / "stats.json"), "positive")


# ---------------------------------------------------------------- missing labels, no scans

def test_training_split_without_labels_is_refused(broken, trained, tmp_path, capsys):
    shutil.rmtree(seq(broken, "00") / "labels")
    assert_bad(run_command("train", broken, trained, tmp_path, capsys), str(seq(broken, "00") / "labels"),
               "training sequence 00")


@pytest.mark.parametrize("command, sequence", [("train", "00"), ("eval", "08"), ("predict", "08")])
def test_empty_scan_folder_is_named(broken, trained, tmp_path, capsys, command, sequence):
    for path in (seq(broken, sequence) / "velodyne").glob("*.bin"):
        path.unlink()
    assert_bad(run_command(command, broken, trained, tmp_path, capsys), str(seq(broken, sequence) / "velodyne"),
               "no *.bin scans")


# ---------------------------------------------------------------- eval-labels --lenient

def test_eval_labels_strict_by_default_lenient_like_the_dev_kit(broken, capsys):
    root_with_predictions(broken)
    prediction = seq(broken, "08") / "predictions" / "000000.label"
    semantic, _ = read_label(prediction)
    unknown = semantic.copy()
    unknown[:50] = 9999  # not in the learning map
    write_label(prediction, unknown)
    args = ["eval-labels", "--dataset", broken, "--predictions", broken, "--json"]
    assert_bad(cli(capsys, *args), str(prediction), "not in the")
    code, out, err = cli(capsys, *args, "--lenient")
    assert code == 0, err
    lenient = json.loads(out)
    zeroed = semantic.copy()
    zeroed[:50] = 0  # what the dev kit's lookup table makes of an unknown id
    write_label(prediction, zeroed)
    code, out, _ = cli(capsys, *args)
    assert code == 0 and json.loads(out) == lenient
    assert lenient["miou"] < 1.0


# ---------------------------------------------------------------- data synth --out FILE

def test_synth_refuses_an_existing_file_as_output(tmp_path, capsys):
    target = tmp_path / "notes.txt"
    target.write_text("keep me")
    assert_bad(cli(capsys, "data", "synth", "--out", target, "--scans", "1", "--beams", "4", "--columns", "16",
                   "--image-size", "8x16"), str(target), "is a file, not a folder")
    assert target.read_text() == "keep me"


# ---------------------------------------------------------------- calibration, images (issue 21)

def _calib_with(root: Path, sequence: str, key: str, values: str) -> Path:
    path = seq(root, sequence) / "calib.txt"
    lines = [f"{key}: {values}" if line.startswith(f"{key}:") else line for line in path.read_text().splitlines()]
    path.write_text("\n".join(lines) + "\n")
    return path


ZERO = " ".join(["0"] * 12)
NEGATIVE_FOCAL = "-50 0 48 0 0 50 16 0 0 0 1 0"
SCALED_TR = "2 0 0 0 0 2 0 0 0 0 2 0"


@pytest.mark.parametrize(("key", "values", "message"), [
    ("Tr", ZERO, "Tr is singular"), ("P2", ZERO, "P2 is singular"),
    ("P2", NEGATIVE_FOCAL, "P2 has a non-positive focal length (fx -50"),
    ("Tr", SCALED_TR, "Tr's 3x3 block is not a rotation")])
@pytest.mark.parametrize("command", ["eval", "train"])
def test_a_calibration_that_cannot_be_a_camera_is_refused(broken, trained, tmp_path, capsys, key, values, message,
                                                          command):
    path = _calib_with(broken, "08" if command == "eval" else "00", key, values)
    if command == "train":
        recipe = write_recipe(tmp_path / "fusion.yaml", tiny_recipe_data(broken, tmp_path / "run"))
        assert_bad(cli(capsys, "train", recipe), str(path), message)
    else:
        assert_bad(run_command(command, broken, trained, tmp_path, capsys), str(path), message)


def test_a_truncated_jpeg_or_png_is_refused_naming_it(broken, tmp_path, capsys):
    from pyfu_registry.data._io import read_image

    image = next((seq(broken, "08") / "image_2").glob("*.png"))
    data = image.read_bytes()
    image.write_bytes(data[: len(data) // 2])
    recipe = write_recipe(tmp_path / "fusion.yaml", tiny_recipe_data(broken, tmp_path / "run"))
    assert_bad(cli(capsys, "train", recipe), str(image), "PNG image is truncated")
    import cv2

    ok, jpeg = cv2.imencode(".jpg", np.zeros((32, 96, 3), np.uint8))
    half = tmp_path / "half.jpg"
    half.write_bytes(jpeg.tobytes()[:-200])
    with pytest.raises(Exception, match=rf"{half}: JPEG image is truncated"):
        read_image(half)


def test_a_half_size_camera_image_is_refused_not_padded(broken, trained, tmp_path, capsys):
    import cv2

    image = sorted((seq(broken, "08") / "image_2").glob("*.png"))[0]
    cv2.imwrite(str(image), cv2.imread(str(image))[:16, :48])
    assert_bad(run_command("eval", broken, trained, tmp_path, capsys), str(image), "camera image is 16x48",
               "data.camera_image 32x96")
    # The camera stage's data (image and its labels both half size) is refused as well.
    for folder in ("image_2", "image_2_labels"):
        path = sorted((seq(broken, "00") / folder).glob("*.png"))[0]
        cv2.imwrite(str(path), cv2.imread(str(path), cv2.IMREAD_UNCHANGED)[:16, :48])
    camera = [{"name": "camera", "iterations": 1, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    recipe = write_recipe(tmp_path / "camera.yaml", tiny_recipe_data(broken, tmp_path / "run", camera))
    assert_bad(cli(capsys, "train", recipe), "image_2/000000.png: camera image is 16x48")
