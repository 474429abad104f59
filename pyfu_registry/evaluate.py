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
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader

from .errors import PyfuError
from .recipe.schema import Recipe
from .specs import Crop
from .train.checkpoint import load_checkpoint, load_model_state
from .train.distributed import resolve_device
from .train.engine import DataHooks, autocast, class_names, default_model_factory


def projected_range(unproj_range: torch.Tensor, px: torch.Tensor, py: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """Range image (``H x W``) of one scan from its points: the closest point's range per pixel
    (the projection's rule), ``-1`` where no point lands — what kNN refinement expects."""
    height, width = hw
    flat = py.long() * width + px.long()
    out = torch.full((height * width,), float("inf"), dtype=torch.float32, device=unproj_range.device)
    out.scatter_reduce_(0, flat, unproj_range.float(), reduce="amin", include_self=True)
    out[torch.isinf(out)] = -1.0
    return out.view(height, width)


@dataclass
class LoadedModel:
    """A model with a checkpoint loaded, and which parts the checkpoint provided."""

    model: nn.Module
    modules: list[str]
    fused_available: bool
    checkpoint: str
    stage: str


def load_trained_model(recipe: Recipe, checkpoint: str, device: torch.device,
                       model_factory=default_model_factory) -> LoadedModel:
    """Build the recipe's model and load ``checkpoint`` (every checkpoint key must fit; parts the
    checkpoint lacks — e.g. the fusion network of a lidar-stage checkpoint — are reported)."""
    payload = load_checkpoint(checkpoint)
    model = model_factory(recipe)
    info = load_model_state(model, payload["model"], required=("lidar_backbone",), strict=True,
                            source=f"checkpoint {checkpoint}")
    loaded = set(info["modules"])
    fused = (getattr(model, "fusion_network", None) is not None and {"fusion_network", "camera_backbone"} <= loaded)
    return LoadedModel(model.to(device).eval(), sorted(loaded), fused, str(checkpoint), str(payload.get("stage", "")))


@dataclass
class ScanPrediction:
    """Per-scan inference result (CPU tensors)."""

    meta: dict
    lidar_rv: torch.Tensor            # H x W training ids from the lidar logits
    fused_rv: torch.Tensor | None     # H x W: fused ids in the crop, lidar fallback elsewhere
    lidar_points: torch.Tensor        # N: kNN-refined lidar labels
    fused_points: torch.Tensor | None  # N: kNN-refined fused labels (None without fusion)
    in_overlap: torch.Tensor          # N bool: point in the camera FoV and its pixel in the crop
    batch_index: int
    batch: dict


def point_in_crop(px: torch.Tensor, py: torch.Tensor, crop: Crop) -> torch.Tensor:
    return ((px >= crop.left) & (px < crop.left + crop.width) & (py >= crop.top) & (py < crop.top + crop.height))


@torch.no_grad()
def predict_scans(loaded: LoadedModel, loader: DataLoader, crop: Crop, num_classes: int, *, device: torch.device,
                  precision: str = "fp32", use_camera: bool = True, knn: bool = True,
                  max_batches: int | None = None) -> Iterator[ScanPrediction]:
    """Run the model over ``loader`` and yield one :class:`ScanPrediction` per scan."""
    from .postprocess import knn_refine

    model = loaded.model
    fuse = loaded.fused_available and use_camera
    for index, batch in enumerate(loader):
        if max_batches is not None and index >= max_batches:
            break
        tensors = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        with autocast(precision, device):
            if fuse and "camera_image" in tensors:
                out = model(tensors["range_image"], tensors["camera_image"], tensors["mapping"])
            else:
                out = model(tensors["range_image"])
        lidar_rv = out.lidar_logits.float().argmax(1).cpu()
        fused_rv = None
        if out.logits is not None:
            fused_rv = lidar_rv.clone()
            fused_rv[:, crop.top:crop.top + crop.height, crop.left:crop.left + crop.width] = out.logits.float().argmax(1).cpu()
        hw = tuple(lidar_rv.shape[-2:])
        for b in range(lidar_rv.shape[0]):
            n = int(batch["num_points"][b])
            px, py = batch["proj_x"][b, :n], batch["proj_y"][b, :n]
            ur = batch["unproj_range"][b, :n]
            if knn:
                rng = projected_range(ur, px, py, hw)
                lidar_pts = knn_refine(rng, ur, lidar_rv[b], px, py, num_classes=num_classes)
                fused_pts = None if fused_rv is None else knn_refine(rng, ur, fused_rv[b], px, py, num_classes=num_classes)
            else:
                lidar_pts = lidar_rv[b][py, px]
                fused_pts = None if fused_rv is None else fused_rv[b][py, px]
            in_overlap = batch["point_in_fov"][b, :n] & point_in_crop(px, py, crop)
            yield ScanPrediction(batch["meta"][b], lidar_rv[b], None if fused_rv is None else fused_rv[b],
                                 lidar_pts, fused_pts, in_overlap, b, batch)


def point_sets(scan: ScanPrediction, labels: torch.Tensor) -> dict[str, torch.Tensor]:
    """Labelled points of each reported set: ``points`` (crop and camera: the overlap) and
    ``points_camera_fov`` (camera image only)."""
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


def evaluation_loader(recipe: Recipe, split: str, purpose: str, data: DataHooks, batch_size: int) -> DataLoader:
    dataset = data.build_dataset(recipe.data, split, purpose, None)
    if len(dataset) == 0:
        raise PyfuError(f"the {split} split of {recipe.data.root} has no scans")
    return DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=data.collate,
                      num_workers=recipe.data.num_workers)


def evaluate(recipe: Recipe, checkpoint: str, *, split: str = "valid", batch_size: int = 4, knn: bool = True,
             max_batches: int | None = None, use_camera: bool = True, data: DataHooks | None = None,
             model_factory=default_model_factory, device: str | None = None, precision: str | None = None) -> dict[str, Any]:
    """mIoU and per-class IoU of ``checkpoint`` on the recipe's ``split`` (see the module docstring)."""
    from .metrics import ConfusionMatrix

    data = data or DataHooks.default()
    dev = resolve_device(device or recipe.train.device)
    precision = precision or ("bf16" if recipe.train.precision == "bf16" else "fp32")
    loaded = load_trained_model(recipe, checkpoint, dev, model_factory)
    crop = recipe.data.overlap.crop()
    k = recipe.model.num_classes
    names = class_names(recipe, k)
    has_camera = getattr(loaded.model, "camera_backbone", None) is not None and use_camera
    loader = evaluation_loader(recipe, split, "fusion" if has_camera else "lidar", data, batch_size)
    sets = ("points", "points_camera_fov")
    cm = {key: ConfusionMatrix(k) for key in ("fused_rv", "lidar_rv", "lidar_all")}
    cm.update({f"{side}_{name}": ConfusionMatrix(k) for side in ("fused", "lidar") for name in sets})
    scans = 0
    for scan in predict_scans(loaded, loader, crop, k, device=dev, precision=precision, use_camera=use_camera,
                              knn=knn, max_batches=max_batches):
        scans += 1
        labels_rv = scan.batch["range_labels"][scan.batch_index]
        window = (slice(crop.top, crop.top + crop.height), slice(crop.left, crop.left + crop.width))
        target_rv = labels_rv[window]
        keep = target_rv != 0
        cm["lidar_rv"].update(scan.lidar_rv[window][keep], target_rv[keep])
        n = scan.lidar_points.shape[0]
        gt = scan.batch["point_labels"][scan.batch_index, :n]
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


def format_report(report: dict[str, Any]) -> str:
    """Human-readable summary with a per-class table."""
    lines = [f"recipe {report['recipe']}  checkpoint {report['checkpoint']}  ({report['scans']} scans, {report['split']})",
             f"overlap crop {report['crop']}"]
    parts = [("fused (PyFu)", report["fused"])] if report["fused"] else []
    parts.append(("lidar fallback", report["lidar"]))
    rows = [(name, part["range_view"], part["points"], part["points_camera_fov"]) for name, part in parts]
    lines.append(f"{'':16} {'mIoU range view':>16} {'mIoU points (kNN, overlap)':>27} {'(camera FoV)':>13}")
    for name, rv, pt, fov in rows:
        lines.append(f"{name:16} {100 * rv['miou']:16.1f} {100 * pt['miou']:27.1f} {100 * fov['miou']:13.1f}")
    lines.append(f"{'lidar all points':16} {'':16} {100 * report['lidar']['all_points']['miou']:27.1f}")
    lines.append("")
    header = f"{'class':16}" + "".join(f"{row[0]:>16}" for row in rows)
    lines.append(header + "   (IoU %, points of the overlap: crop and camera)")
    for cls in rows[0][2]["per_class"]:
        lines.append(f"{cls:16}" + "".join(f"{100 * row[2]['per_class'][cls]:16.1f}" for row in rows))
    return "\n".join(lines)
