"""``pyfu eval-labels`` end to end on a tiny SemanticKITTI-format tree."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from pyfu_registry.cli import main as cli_main
from pyfu_registry.data.label_config import load_label_config
from pyfu_registry.data.semantic_kitti import write_label, write_scan
from pyfu_registry.geometry import write_kitti_calib

CAR, ROAD, BUILDING, UNLABELED = 10, 40, 50, 0
K = np.array([[100.0, 0.0, 100.0, 0.0], [0.0, 100.0, 50.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])


def _missing_command_modules() -> list[str]:
    missing = []
    for name in cli_main.COMMAND_MODULES:
        try:
            importlib.import_module(f"pyfu_registry.cli.{name}")
        except ModuleNotFoundError:
            missing.append(name)
    return missing


@pytest.fixture
def pyfu(monkeypatch):
    """``cli.main.main``; while colleagues' command modules are not written yet, only ours is loaded."""
    if _missing_command_modules():
        monkeypatch.setattr(cli_main, "COMMAND_MODULES", ("eval_labels_cmd",))
    return cli_main.main


def make_tree(tmp_path: Path) -> tuple[Path, Path]:
    root, preds = tmp_path / "kitti", tmp_path / "preds"
    seq = root / "sequences" / "08"
    # frame 0: 4 points ahead (in the camera view), 2 behind (out of view)
    points0 = np.array([[10, 0, 0, 0.1], [10, 1, 0, 0.1], [10, -1, 0, 0.1], [10, 0, -1, 0.1],
                        [-10, 0, 0, 0.1], [-10, 1, 0, 0.1]], dtype=np.float32)
    gt0 = [CAR, CAR, ROAD, UNLABELED, ROAD, BUILDING]
    pr0 = [CAR, UNLABELED, ROAD, CAR, CAR, BUILDING]
    # frame 1: 2 points, both in view
    points1 = np.array([[8, 0, 0, 0.2], [8, 0.5, 0, 0.2]], dtype=np.float32)
    gt1 = [ROAD, ROAD]
    pr1 = [ROAD, CAR]
    for frame, pts, gt, pr in [("000000", points0, gt0, pr0), ("000001", points1, gt1, pr1)]:
        write_scan(seq / "velodyne" / f"{frame}.bin", pts)
        write_label(seq / "labels" / f"{frame}.label", np.array(gt), np.full(len(gt), 7))
        write_label(preds / "sequences" / "08" / "predictions" / f"{frame}.label", np.array(pr))
        (seq / "image_2").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(seq / "image_2" / f"{frame}.png"), np.zeros((100, 200, 3), np.uint8))
    write_kitti_calib(seq / "calib.txt", P2=K, Tr=TR)
    return root, preds


def test_json_all_points(tmp_path, pyfu, capsys):
    root, preds = make_tree(tmp_path)
    assert pyfu(["eval-labels", "--dataset", str(root), "--predictions", str(preds), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"miou", "iou", "accuracy", "scans"}
    assert out["scans"] == 2
    cfg = load_label_config("semantic-kitti")
    assert list(out["iou"]) == list(cfg.class_names[1:])
    # all 7 labelled points pooled over both scans:
    # car: gt {f0p0, f0p1}; pred car on f0p0, f0p4(gt road), f1p1(gt road)  -> TP1 FP2 FN1 -> 1/4
    # road: gt {f0p2, f0p4, f1p0, f1p1}; pred road on f0p2, f1p0 -> TP2 FP0 FN2 -> 2/4
    # building: TP1 -> 1
    assert out["iou"]["car"] == pytest.approx(1 / 4)
    assert out["iou"]["road"] == pytest.approx(2 / 4)
    assert out["iou"]["building"] == pytest.approx(1.0)
    assert out["iou"]["traffic-sign"] == 0.0 and "other-vehicle" in out["iou"]
    assert out["miou"] == pytest.approx((0.25 + 0.5 + 1.0) / 19)
    # dev kit accuracy: 4 correct / 6 labelled points predicted as a real class
    assert out["accuracy"] == pytest.approx(4 / 6)


def test_fov_and_table(tmp_path, pyfu, capsys):
    root, preds = make_tree(tmp_path)
    assert pyfu(["eval-labels", "--dataset", str(root), "--predictions", str(preds), "--fov",
                 "--sequences", "8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # behind-camera points dropped: car TP1 FP1(f1p1) FN1 -> 1/3; road TP2 FN1(f1p1) -> 2/3; building absent
    assert out["iou"]["car"] == pytest.approx(1 / 3)
    assert out["iou"]["road"] == pytest.approx(2 / 3)
    assert out["iou"]["building"] == 0.0
    assert pyfu(["eval-labels", "--dataset", str(root), "--predictions", str(preds)]) == 0
    table = capsys.readouterr().out
    assert "other-vehicle" in table and "traffic-sign" in table and "mIoU" in table
    assert "25.00" in table  # car IoU in percent


def corrupt(kind, root: Path, preds: Path) -> Path:
    pred_dir = preds / "sequences" / "08" / "predictions"
    if kind == "count":
        bad = pred_dir / "000001.label"
        write_label(bad, np.array([ROAD, ROAD, ROAD]))
    elif kind == "size":
        bad = root / "sequences" / "08" / "labels" / "000000.label"
        bad.write_bytes(bad.read_bytes()[:-2])
    elif kind == "unknown":
        bad = pred_dir / "000000.label"
        write_label(bad, np.array([CAR, CAR, 12345, CAR, CAR, CAR]))
    elif kind == "missing_pred":
        bad = pred_dir / "000001.label"
        bad.unlink()
    elif kind == "missing_folder":
        bad = preds / "sequences" / "08" / "predictions"
        for p in bad.iterdir():
            p.unlink()
        bad.rmdir()
    return bad


@pytest.mark.parametrize("kind", ["count", "size", "unknown", "missing_pred", "missing_folder"])
def test_bad_input_exit_2_names_file(tmp_path, pyfu, capsys, kind):
    root, preds = make_tree(tmp_path)
    bad = corrupt(kind, root, preds)
    assert pyfu(["eval-labels", "--dataset", str(root), "--predictions", str(preds)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err
    assert "Traceback" not in err
