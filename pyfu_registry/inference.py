"""Inference with a trained model: load a checkpoint into the recipe's model, predict scans.

One implementation for ``pyfu eval``, ``pyfu predict``, the demo and export: the checkpoint is
read with ``weights_only=True`` and refused when its weights are not finite; prediction runs in
the recipe's inference precision (:meth:`~.train.precision.Precision.for_inference`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch
from torch import nn
from torch.utils.data import DataLoader

from .errors import PyfuError
from .metrics import predicted_classes
from .recipe.schema import Recipe
from .specs import Crop
from .train.checkpoint import check_finite, load_checkpoint, load_model_state
from .train.data_feed import DataSource
from .train.engine import default_model_factory
from .train.precision import PRECISIONS, Precision, parse_precision
from .train.workers import original_errors


def inference_precision(name: str, device: torch.device) -> Precision:
    """What evaluation and prediction run in for the recipe precision ``name`` on ``device``."""
    return PRECISIONS[name].for_inference() if name in PRECISIONS else parse_precision(name, device)


def projected_range(unproj_range: torch.Tensor, px: torch.Tensor, py: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """Range image (``H x W``) of one scan from its points: the closest point's range per pixel
    (the projection's rule), ``-1`` where no point lands — what kNN refinement expects."""
    height, width = hw
    # Points without a range (origin; NaN / inf moved there at read time) claim no pixel.
    has_range = unproj_range > 0
    flat = (py.long() * width + px.long())[has_range]
    out = torch.full((height * width,), float("inf"), dtype=torch.float32, device=unproj_range.device)
    out.scatter_reduce_(0, flat, unproj_range[has_range].float(), reduce="amin", include_self=True)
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


#: The command-line flag that accepts a recipe differing from the checkpoint's on its geometry.
ACCEPT_FLAG = "--accept-recipe-change"


class RecipeMismatch(PyfuError):
    """The recipe differs from a checkpoint's recorded recipe on what fixes its model or data geometry."""


def check_recipe_matches(recipe: Recipe, payload: dict, checkpoint: str, *, accept: bool = False) -> None:
    """Refuse (listing the changed paths) a recipe that differs from ``payload``'s recorded recipe on the
    model and the data geometry, unless ``accept`` (then say so on stderr)."""
    import sys

    from .train.fingerprint import format_diff, geometry_changes

    recorded = payload.get("recipe")
    if not isinstance(recorded, dict):
        changes = [("recipe", "<not recorded>", "<this recipe>")]
    else:
        changes = geometry_changes(recorded, recipe, str(payload.get("stage", "fusion")))
    if not changes:
        return
    text = format_diff(changes)
    if accept:
        print(f"pyfu: {ACCEPT_FLAG}: the recipe differs from the one checkpoint {checkpoint} was trained with "
              f"(checkpoint -> recipe):\n{text}", file=sys.stderr)
        return
    raise RecipeMismatch(f"checkpoint {checkpoint} was trained with another model or data geometry than this "
                         f"recipe's; changed, checkpoint -> recipe:\n{text}\nuse the recipe the checkpoint was "
                         f"trained with, or pass {ACCEPT_FLAG} to use it anyway (results may be wrong)")


def load_trained_model(recipe: Recipe, checkpoint: str, device: torch.device,
                       model_factory: Callable[[Recipe], nn.Module] | None = None, *,
                       accept_recipe_change: bool = False) -> LoadedModel:
    """Build the recipe's model and load ``checkpoint`` (digest verified; the recipe must match the
    checkpoint's own on model and data geometry, :func:`check_recipe_matches`; every checkpoint key
    must fit; parts the checkpoint lacks — e.g. the fusion network of a lidar-stage checkpoint — are reported)."""
    payload = load_checkpoint(checkpoint)
    check_recipe_matches(recipe, payload, str(checkpoint), accept=accept_recipe_change)
    check_finite(payload["model"], f"checkpoint {checkpoint}")
    model = (model_factory or default_model_factory)(recipe)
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
                  precision: Precision = PRECISIONS["fp32"], use_camera: bool = True, knn: bool = True,
                  max_batches: int | None = None) -> Iterator[ScanPrediction]:
    """Run the model over ``loader`` and yield one :class:`ScanPrediction` per scan."""
    from .postprocess import knn_refine

    model = loaded.model
    fuse = loaded.fused_available and use_camera
    for index, batch in enumerate(original_errors(loader)):
        if max_batches is not None and index >= max_batches:
            break
        tensors = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        with precision.autocast(device):
            if fuse and "camera_image" in tensors:
                out = model(tensors["range_image"], tensors["camera_image"], tensors["mapping"])
            else:
                out = model(tensors["range_image"])
        lidar_rv = predicted_classes(out.lidar_logits.float()).cpu()
        fused_rv = None
        if out.logits is not None:
            fused_rv = lidar_rv.clone()
            fused_rv[:, crop.top:crop.top + crop.height, crop.left:crop.left + crop.width] = predicted_classes(out.logits.float()).cpu()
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
            no_range = ur <= 0  # no pixel of their own: predicted unlabeled (docs/architecture.md)
            lidar_pts = lidar_pts.masked_fill(no_range, 0)
            fused_pts = None if fused_pts is None else fused_pts.masked_fill(no_range, 0)
            in_overlap = batch["point_in_fov"][b, :n] & point_in_crop(px, py, crop)
            yield ScanPrediction(batch["meta"][b], lidar_rv[b], None if fused_rv is None else fused_rv[b],
                                 lidar_pts, fused_pts, in_overlap, b, batch)


def scans_to_run(loader: DataLoader, max_batches: int | None = None) -> int:
    """How many scans a pass over ``loader`` (its first ``max_batches`` batches) yields."""
    total = len(loader.dataset)
    return total if max_batches is None else min(total, max_batches * (loader.batch_size or 1))


def evaluation_loader(recipe: Recipe, split: str, purpose: str, data: DataSource, batch_size: int) -> DataLoader:
    dataset = data.build_dataset(recipe.data, split, purpose, None)
    if len(dataset) == 0:
        raise PyfuError(f"the {split} split of {recipe.data.root} has no scans")
    return DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=data.collate,
                      num_workers=recipe.data.num_workers)
