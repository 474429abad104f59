"""Evaluation of a trained model: mIoU on the overlap field of view, fused and lidar-only.

Reported in one run (SemanticKITTI dev-kit definitions, one confusion matrix over the split):

* ``fused.range_view``: range-view pixels inside the overlap crop, fused logits vs ``range_labels``;
* ``fused.points``: per point after kNN post-processing (RangeNet++) for the points of the
  overlap -- in the camera image (``point_in_fov``) *and* on a range-view pixel inside the crop,
  the set the paper evaluates on; ``fused.points_camera_fov``: every point in the camera image,
  where points outside the crop (PandaSet: outside its 61 rows) get the lidar fallback's label;
* ``lidar.range_view`` / ``lidar.points`` / ``lidar.points_camera_fov``: the same with the lidar
  backbone's own logits (the fallback when the camera is missing);
* ``lidar.all_points``: the lidar backbone on every point of the scan (no FoV restriction).
"""

from __future__ import annotations

import sys
from typing import Any

from .errors import PyfuError
from .inference import (LoadedModel, ScanPrediction, evaluation_loader, inference_precision, load_trained_model,
                        point_in_crop, predict_scans, projected_range, scans_to_run)
from .recipe.schema import Recipe
from .status_lines import scan_progress
from .train.distributed import resolve_device
from .train.data_feed import DataSource
from .train.engine import default_model_factory
from .train.validation import class_names

__all__ = ["LoadedModel", "ScanPrediction", "evaluate", "evaluation_loader", "format_report", "load_trained_model",
           "point_in_crop", "point_sets", "predict_scans", "projected_range"]


def point_sets(scan: ScanPrediction, labels: Any) -> dict[str, Any]:
    """Labelled points of each reported set: ``points`` (pixel in the crop and in the camera: the
    overlap, the paper's set) and ``points_camera_fov`` (in the camera image only)."""
    labelled = labels != 0
    in_view = scan.batch["point_in_fov"][scan.batch_index, :labels.shape[0]]
    return {"points": scan.in_overlap & labelled, "points_camera_fov": in_view & labelled}


def _report(matrix, names: list[str]) -> dict[str, Any]:
    """mIoU (dev kit: absent classes count 0), per-class IoU, and the mIoU over the classes present
    in the ground truth (``miou_present``, a readable figure for data sets with few classes)."""
    per_class = matrix.per_class(names)
    gt = matrix.matrix.sum(axis=0)
    present = [names[c] for c in matrix.include if gt[c] > 0]
    miou_present = sum(per_class[n] for n in present) / len(present) if present else 0.0
    return {"miou": matrix.miou(), "miou_present": miou_present, "present_classes": present,
            "per_class": per_class, "points": matrix.num_points}


def evaluate(recipe: Recipe, checkpoint: str, *, split: str = "valid", batch_size: int = 4, knn: bool = True,
             max_batches: int | None = None, use_camera: bool = True, data: DataSource | None = None,
             model_factory=default_model_factory, device: str | None = None, precision: str | None = None,
             progress: bool = False, accept_recipe_change: bool = False) -> dict[str, Any]:
    """mIoU and per-class IoU of ``checkpoint`` on the recipe's ``split`` (see the module docstring);
    ``progress`` shows a bar over the scans on stderr."""
    from .metrics import ConfusionMatrix

    data = data or DataSource.default()
    dev = resolve_device(device or recipe.train.device)
    run_precision = inference_precision(precision or recipe.train.precision, dev)
    loaded = load_trained_model(recipe, checkpoint, dev, model_factory, accept_recipe_change=accept_recipe_change)
    crop = recipe.data.overlap.crop()
    k = recipe.model.num_classes
    names = class_names(recipe, k)
    has_camera = getattr(loaded.model, "camera_backbone", None) is not None and use_camera
    loader = evaluation_loader(recipe, split, "fusion" if has_camera else "lidar", data, batch_size)
    sets = ("points", "points_camera_fov")
    cm = {key: ConfusionMatrix(k) for key in ("fused_rv", "lidar_rv", "lidar_all")}
    cm.update({f"{side}_{name}": ConfusionMatrix(k) for side in ("fused", "lidar") for name in sets})
    scans = 0
    scans_iter = predict_scans(loaded, loader, crop, k, device=dev, precision=run_precision, use_camera=use_camera,
                               knn=knn, max_batches=max_batches)
    for scan in scan_progress(scans_iter, total=scans_to_run(loader, max_batches), desc=f"evaluating ({split})",
                              enabled=progress):
        scans += 1
        labels_rv = scan.batch["range_labels"][scan.batch_index]
        window = (slice(crop.top, crop.top + crop.height), slice(crop.left, crop.left + crop.width))
        target_rv = labels_rv[window]
        keep = target_rv != 0
        cm["lidar_rv"].update(scan.lidar_rv[window][keep], target_rv[keep])
        gt = scan.batch["point_labels"][scan.batch_index, :scan.lidar_points.shape[0]]
        masks = point_sets(scan, gt)
        for name, mask in masks.items():
            cm[f"lidar_{name}"].update(scan.lidar_points[mask], gt[mask])
        cm["lidar_all"].update(scan.lidar_points[gt != 0], gt[gt != 0])
        if scan.fused_rv is not None:
            cm["fused_rv"].update(scan.fused_rv[window][keep], target_rv[keep])
            for name, mask in masks.items():
                cm[f"fused_{name}"].update(scan.fused_points[mask], gt[mask])
    if scans == 0:
        raise PyfuError("no scans were evaluated")
    fused = None
    if cm["fused_rv"].num_points:
        fused = {"range_view": _report(cm["fused_rv"], names),
                 **{name: _report(cm[f"fused_{name}"], names) for name in sets}}
    elif loaded.fused_available is False and getattr(loaded.model, "fusion_network", None) is not None:
        print(f"pyfu: {checkpoint} holds no trained fusion network (stage {loaded.stage!r}); "
              "reporting the lidar backbone only", file=sys.stderr)
    return {
        "recipe": recipe.name, "checkpoint": str(checkpoint), "stage": loaded.stage, "split": split, "scans": scans,
        "crop": {"top": crop.top, "left": crop.left, "height": crop.height, "width": crop.width},
        "knn": knn, "modules": loaded.modules,
        "fused": fused,
        "lidar": {"range_view": _report(cm["lidar_rv"], names),
                  **{name: _report(cm[f"lidar_{name}"], names) for name in sets},
                  "all_points": _report(cm["lidar_all"], names)},
    }


#: Column headings of the report: what each figure counts, and where.
AREA_COLUMNS = ("range-view pixels, overlap crop", "points (kNN), overlap crop", "points (kNN), camera FoV")


def format_report(report: dict[str, Any]) -> str:
    """Human-readable summary with a per-class table; every mIoU names the area it counts."""
    lines = [f"recipe {report['recipe']}  checkpoint {report['checkpoint']}  ({report['scans']} scans, {report['split']})",
             f"overlap crop of the range view {report['crop']} (where camera and lidar overlap)"]
    parts = [("fused (PyFu)", report["fused"])] if report["fused"] else []
    parts.append(("lidar fallback", report["lidar"]))
    rows = [(name, part["range_view"], part["points"], part["points_camera_fov"]) for name, part in parts]
    widths = [len(c) + 2 for c in AREA_COLUMNS]
    lines.append(f"{'mIoU (%)':16}" + "".join(f"{c:>{w}}" for c, w in zip(AREA_COLUMNS, widths)))
    for name, rv, pt, fov in rows:
        lines.append(f"{name:16}" + "".join(f"{100 * part['miou']:{w}.1f}" for part, w in zip((rv, pt, fov), widths)))
    lines.append(f"lidar fallback on all points (kNN) of the scan: {100 * report['lidar']['all_points']['miou']:.1f}")
    lines.append("")
    header = f"{'class':16}" + "".join(f"{row[0]:>16}" for row in rows)
    lines.append(header + "   (IoU %, points (kNN) of the overlap crop in the camera FoV)")
    for cls in rows[0][2]["per_class"]:
        lines.append(f"{cls:16}" + "".join(f"{100 * row[2]['per_class'][cls]:16.1f}" for row in rows))
    return "\n".join(lines)
