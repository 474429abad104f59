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

from .data._io import write_text_atomic
from .recipe.schema import Recipe
from .train.distributed import resolve_device
from .inference import evaluation_loader, inference_precision, load_trained_model, predict_scans, scans_to_run
from .outputs import prepare_output_dir
from .pictures import scan_figure, spread_indices
from .status_lines import scan_progress
from .train.data_feed import DataSource
from .train.engine import default_model_factory


SPLIT_WORDS = {"valid": "validation", "train": "training"}


def _label_config(recipe: Recipe):
    from .data.label_config import DATASET_LABEL_CONFIG, load_label_config

    return load_label_config(recipe.data.label_config or DATASET_LABEL_CONFIG[recipe.data.dataset])


def predict(recipe: Recipe, checkpoint: str, out_dir: str | Path, *, split: str = "valid", pictures: bool = False,
            use_camera: bool = True, max_pictures: int = 8, batch_size: int = 4, max_batches: int | None = None,
            data: DataSource | None = None, model_factory=default_model_factory, device: str | None = None,
            progress: bool = False, accept_recipe_change: bool = False) -> dict:
    """Write prediction label files for every scan of ``split``; returns a summary (also written
    to ``OUT/predictions.json``). ``pictures``: ``OUT/pictures/SEQ_FRAME.png`` of ``max_pictures``
    scans spread over the split (:func:`~.pictures.scan_figure`); ``progress``: a bar on stderr."""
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
    written_pictures: list[str] = []
    total = scans_to_run(loader, max_batches)
    picture_at = set(spread_indices(total, max_pictures)) if pictures else set()
    scans = predict_scans(loaded, loader, crop, recipe.model.num_classes, device=dev, precision=precision,
                          use_camera=use_camera, max_batches=max_batches)
    for scan in scan_progress(scans, total=total, desc=f"predicting ({split})", enabled=progress):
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
        if counts["scans"] in picture_at:
            written_pictures.append(str(scan_figure(
                scan, labels, crop, out / "pictures" / f"{sequence}_{path.stem}.png", full_range_view=True,
                title=f"{SPLIT_WORDS.get(split, split)} scan {sequence}/{path.stem} ({counts['scans'] + 1} of {total}), recipe {recipe.name}, "
                      f"checkpoint stage {loaded.stage}")))
        counts["scans"] += 1
        counts["points"] += int(final.numel())
    summary = {
        "recipe": recipe.name, "checkpoint": str(checkpoint), "split": split, **counts,
        "camera_used": bool(has_camera and loaded.fused_available),
        "choice": ("points in the camera FoV whose range pixel lies in the overlap crop take the fused "
                   "kNN-refined label; all other points take the lidar backbone's kNN-refined label"),
        "label_ids": "original ids via learning_map_inv", "files": len(written),
        "pictures": written_pictures,
    }
    write_text_atomic(out / "predictions.json", json.dumps(summary, indent=2) + "\n")
    return summary
