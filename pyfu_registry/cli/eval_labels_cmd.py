"""``pyfu eval-labels``: mIoU of SemanticKITTI-format prediction files against ground-truth labels.

Same protocol as the SemanticKITTI dev kit's ``evaluate_semantics.py``: both label and
prediction ids (lower 16 bits) go through the learning map, one confusion matrix is
accumulated over every scan of the chosen sequences, ground-truth-ignored points are dropped.
``--fov`` keeps only points that project into the camera image (the paper's overlap protocol);
points with a NaN or infinite value in the scan are outside it.

Label ids outside the learning map are refused by default, naming the file (a wrong label
configuration would otherwise pass silently); ``--lenient`` counts them as unlabeled (0), which
is what the dev kit's lookup table does.
"""

from __future__ import annotations

import argparse
import json
import struct
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..metrics import ConfusionMatrix

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``eval-labels`` command."""
    parser = subparsers.add_parser(
        "eval-labels",
        help="mIoU of .label predictions against SemanticKITTI-format ground truth",
        description="Evaluate PRED/sequences/XX/predictions/*.label against ROOT/sequences/XX/labels/*.label "
        "with the SemanticKITTI dev kit's protocol (one confusion matrix over all scans).",
    )
    parser.add_argument("--dataset", required=True, type=Path, metavar="ROOT", help="data set root (with sequences/)")
    parser.add_argument("--predictions", required=True, type=Path, metavar="ROOT", help="predictions root")
    parser.add_argument("--sequences", nargs="+", default=["08"], metavar="XX", help="sequences (default: 08)")
    parser.add_argument("--fov", action="store_true",
                        help="only points that project into the camera image (needs velodyne, calib.txt, image_2)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--config", default="semantic-kitti", help="label configuration name or YAML file")
    parser.add_argument("--lenient", action="store_true",
                        help="count label ids outside the learning map as unlabeled (0), as the dev kit does, "
                        "instead of refusing the file (default: refuse)")
    parser.set_defaults(func=run)


def image_size(path: Path) -> tuple[int, int]:
    """``(height, width)`` of an image, from the PNG header when possible (no decoding)."""
    from ..data._io import file_problem

    problem = file_problem(path, "image file (needed for --fov)")
    if problem:
        raise DataError(problem)
    with open(path, "rb") as handle:
        head = handle.read(24)
    if head[:8] == _PNG_SIGNATURE and head[12:16] == b"IHDR":
        width, height = struct.unpack(">II", head[16:24])
        return int(height), int(width)
    import cv2  # other formats: decode once

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DataError(f"{path}: image file cannot be decoded")
    return int(image.shape[0]), int(image.shape[1])


def _label_files(folder: Path, what: str) -> dict[str, Path]:
    if not folder.is_dir():
        raise DataError(f"{folder}: {what} folder is missing")
    return {p.stem: p for p in sorted(folder.glob("*.label"))}


def _fov_mask(dataset: Path, sequence: str, frame: str, count: int, label_path: Path, calib) -> np.ndarray:
    from ..data.semantic_kitti import non_finite_points, read_scan
    from ..geometry.camera import project_to_image

    seq = dataset / "sequences" / sequence
    scan_path = seq / "velodyne" / f"{frame}.bin"
    points = read_scan(scan_path)
    if points.shape[0] != count:
        raise DataError(f"{label_path}: {count} labels for a scan of {points.shape[0]} points ({scan_path})")
    hw = image_size(seq / "image_2" / f"{frame}.png")
    _, in_view = project_to_image(points[:, :3], calib.P2, calib.Tr, hw)
    return in_view & ~non_finite_points(points, scan_path, "they are outside the camera's field of view")


def evaluate(
    dataset: Path, predictions: Path, sequences: list[str], *, fov: bool = False, config: str = "semantic-kitti",
    lenient: bool = False,
) -> dict:
    """Evaluate and return ``{"miou", "iou": {name: value}, "accuracy", "scans", "points"}``.

    ``lenient``: ids outside the learning map count as unlabeled (0), as in the dev kit.
    """
    from ..data.label_config import load_label_config
    from ..data.semantic_kitti import read_label
    from ..geometry.calibration import load_kitti_calib

    label_config = load_label_config(config)
    ignore = [i for i, flag in enumerate(label_config.ignore) if flag] or [0]
    cm = ConfusionMatrix(label_config.num_classes, ignore=ignore)
    scans = 0
    for sequence in sequences:
        sequence = f"{int(sequence):02d}" if str(sequence).isdigit() else str(sequence)
        labels = _label_files(dataset / "sequences" / sequence / "labels", "label")
        preds = _label_files(predictions / "sequences" / sequence / "predictions", "prediction")
        extra = sorted(set(preds) - set(labels))
        if extra:
            raise DataError(f"{preds[extra[0]]}: prediction without a ground-truth label file "
                            f"({len(extra)} such file(s) in sequence {sequence})")
        calib = load_kitti_calib(dataset / "sequences" / sequence / "calib.txt") if fov else None
        for frame, label_path in labels.items():
            pred_path = preds.get(frame)
            if pred_path is None:
                raise DataError(f"{predictions / 'sequences' / sequence / 'predictions' / (frame + '.label')}: "
                                f"prediction file is missing (ground truth {label_path})")
            gt_raw, _ = read_label(label_path)
            pred_raw, _ = read_label(pred_path)
            if pred_raw.shape[0] != gt_raw.shape[0]:
                raise DataError(f"{pred_path}: {pred_raw.shape[0]} predictions for {gt_raw.shape[0]} labels "
                                f"in {label_path}")
            gt = label_config.map_labels(gt_raw, source=label_path, strict=not lenient)
            pred = label_config.map_labels(pred_raw, source=pred_path, strict=not lenient)
            if fov:
                keep = _fov_mask(dataset, sequence, frame, gt.shape[0], label_path, calib)
                gt, pred = gt[keep], pred[keep]
            cm.update(pred, gt)
            scans += 1
    if scans == 0:
        raise DataError(f"{dataset / 'sequences'}: no label files in sequence(s) {', '.join(sequences)}")
    return {
        "miou": cm.miou(),
        "iou": cm.per_class(label_config.class_names),
        "accuracy": cm.accuracy(),
        "scans": scans,
        "points": cm.num_points,
    }


def run(args: argparse.Namespace) -> int:
    """Run ``eval-labels``: print a per-class table (or JSON)."""
    result = evaluate(args.dataset, args.predictions, list(args.sequences), fov=args.fov, config=args.config,
                      lenient=args.lenient)
    if args.json:
        print(json.dumps({k: result[k] for k in ("miou", "iou", "accuracy", "scans")}, indent=2))
        return 0
    scope = "camera field of view" if args.fov else "all points"
    print(f"eval-labels: {result['scans']} scan(s), {result['points']} labelled point(s), {scope}")
    width = max(len(name) for name in result["iou"]) + 2
    print(f"{'class':<{width}} IoU")
    for name, value in result["iou"].items():
        print(f"{name:<{width}} {100 * value:6.2f}")
    print(f"{'mIoU':<{width}} {100 * result['miou']:6.2f}")
    print(f"{'accuracy':<{width}} {100 * result['accuracy']:6.2f}")
    return 0
