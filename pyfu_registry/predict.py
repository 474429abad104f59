"""Prediction: per-point labels in the SemanticKITTI layout, plus optional pictures.

Every point of every scan gets a label, written as original ids (``learning_map_inv``) to
``OUT/sequences/XX/predictions/NNNNNN.label``. The choice per point: points in the overlap
(in the camera FoV and on a range-view pixel inside the crop) take the fused prediction after
kNN refinement; every other point — and every point when the camera is absent
(``use_camera=False``) or the model has no fusion network — takes the lidar backbone's own
prediction after kNN refinement. ``OUT/predictions.json`` records the counts of each choice.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .data._io import write_image_atomic, write_text_atomic
from .recipe.schema import Recipe
from .specs import Crop
from .train.distributed import resolve_device
from .inference import ScanPrediction, evaluation_loader, inference_precision, load_trained_model, predict_scans
from .outputs import prepare_output_dir
from .train.data_feed import DataSource
from .train.engine import default_model_factory

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def _label_config(recipe: Recipe):
    from .data.label_config import DATASET_LABEL_CONFIG, load_label_config

    return load_label_config(recipe.data.label_config or DATASET_LABEL_CONFIG[recipe.data.dataset])


def _upscale(picture: np.ndarray, rows: int) -> np.ndarray:
    """Nearest-neighbour vertical stretch so thin range images stay readable."""
    factor = max(1, rows // picture.shape[0])
    return np.repeat(picture, factor, axis=0)


def range_view_picture(scan: ScanPrediction, labels: Any, crop: Crop) -> np.ndarray:
    """Ground truth, lidar-only prediction and (when available) the fused prediction, top to
    bottom, the overlap crop outlined; RGB uint8."""
    gt = scan.batch["range_labels"][scan.batch_index].numpy()
    rows = [gt, scan.lidar_rv.numpy()] + ([scan.fused_rv.numpy()] if scan.fused_rv is not None else [])
    panels = []
    for ids in rows:
        picture = labels.colourise(ids).astype(np.uint8).copy()
        picture[crop.top, crop.left:crop.left + crop.width] = 255
        picture[crop.top + crop.height - 1, crop.left:crop.left + crop.width] = 255
        picture[crop.top:crop.top + crop.height, crop.left] = 255
        picture[crop.top:crop.top + crop.height, crop.left + crop.width - 1] = 255
        panels.append(_upscale(picture, 128))
    gap = np.full((4, gt.shape[1], 3), 255, np.uint8)
    stacked = [panels[0]]
    for panel in panels[1:]:
        stacked += [gap, panel]
    return np.concatenate(stacked, axis=0)


def camera_picture(scan: ScanPrediction, labels: Any, crop: Crop) -> np.ndarray | None:
    """The camera image with the predicted labels of the overlap's range pixels drawn where they
    project (through the projection mapping), RGB uint8; None without a camera image."""
    batch, b = scan.batch, scan.batch_index
    if "camera_image" not in batch or "mapping" not in batch:
        return None
    image = batch["camera_image"][b].permute(1, 2, 0).numpy() * IMAGENET_STD + IMAGENET_MEAN
    image = (np.clip(image, 0, 1) * 255).astype(np.uint8)
    hi, wi = image.shape[:2]
    mapping = batch["mapping"][b].numpy()
    pred = (scan.fused_rv if scan.fused_rv is not None else scan.lidar_rv).numpy()
    pred = pred[crop.top:crop.top + crop.height, crop.left:crop.left + crop.width]
    valid = mapping[2] > 0.5
    cols = np.clip(((mapping[0][valid] + 1) * wi / 2).astype(int), 0, wi - 1)
    rows = np.clip(((mapping[1][valid] + 1) * hi / 2).astype(int), 0, hi - 1)
    colours = labels.colourise(pred[valid]).astype(np.uint8)
    overlay = image.copy()
    for dr in (0, 1):
        for dc in (0, 1):
            overlay[np.clip(rows + dr, 0, hi - 1), np.clip(cols + dc, 0, wi - 1)] = colours
    return np.concatenate([image, overlay], axis=0)


def predict(recipe: Recipe, checkpoint: str, out_dir: str | Path, *, split: str = "valid", pictures: bool = False,
            use_camera: bool = True, max_pictures: int = 8, batch_size: int = 4, max_batches: int | None = None,
            data: DataSource | None = None, model_factory=default_model_factory, device: str | None = None,
            accept_recipe_change: bool = False) -> dict:
    """Write prediction label files for every scan of ``split``; returns a summary (also written
    to ``OUT/predictions.json``)."""
    out = prepare_output_dir(out_dir)  # before any work: a file or read-only folder is one clear error
    data = data or DataSource.default()
    dev = resolve_device(device or recipe.train.device)
    precision = inference_precision(recipe.train.precision, dev)
    loaded = load_trained_model(recipe, checkpoint, dev, model_factory, accept_recipe_change=accept_recipe_change)
    crop = recipe.data.overlap.crop()
    labels = _label_config(recipe)
    has_camera = getattr(loaded.model, "camera_backbone", None) is not None and use_camera
    loader = evaluation_loader(recipe, split, "fusion" if has_camera else "lidar", data, batch_size)
    counts = {"scans": 0, "points": 0, "fused": 0, "lidar_fallback": 0}
    written: list[str] = []
    for scan in predict_scans(loaded, loader, crop, recipe.model.num_classes, device=dev, precision=precision,
                              use_camera=use_camera, max_batches=max_batches):
        final = scan.lidar_points.clone()
        if scan.fused_points is not None:
            final[scan.in_overlap] = scan.fused_points[scan.in_overlap]
            counts["fused"] += int(scan.in_overlap.sum())
            counts["lidar_fallback"] += int((~scan.in_overlap).sum())
        else:
            counts["lidar_fallback"] += int(final.numel())
        sequence, frame = str(scan.meta.get("sequence", "00")), scan.meta.get("frame", counts["scans"])
        from .data.semantic_kitti import write_predictions

        path = write_predictions(out, sequence, frame, labels.unmap(final.numpy()))
        written.append(str(path))
        if pictures and counts["scans"] < max_pictures:
            stem = f"{sequence}_{path.stem}"
            write_image_atomic(out / "pictures" / f"{stem}_range.png", np.ascontiguousarray(range_view_picture(scan, labels, crop)[:, :, ::-1]))
            cam = camera_picture(scan, labels, crop)
            if cam is not None:
                write_image_atomic(out / "pictures" / f"{stem}_camera.png", np.ascontiguousarray(cam[:, :, ::-1]))
        counts["scans"] += 1
        counts["points"] += int(final.numel())
    summary = {
        "recipe": recipe.name, "checkpoint": str(checkpoint), "split": split, **counts,
        "camera_used": bool(has_camera and loaded.fused_available),
        "choice": ("points in the camera FoV whose range pixel lies in the overlap crop take the fused "
                   "kNN-refined label; all other points take the lidar backbone's kNN-refined label"),
        "label_ids": "original ids via learning_map_inv", "files": len(written),
    }
    write_text_atomic(out / "predictions.json", json.dumps(summary, indent=2) + "\n")
    return summary
