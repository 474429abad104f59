"""Validation of a stage's own prediction, and the class names and counts it reports."""

from __future__ import annotations

from typing import Any

import torch
from torch.utils.data import DataLoader

from ..metrics import predicted_classes
from ..recipe.schema import Recipe
from ..specs import Crop
from .freeze import set_train_mode
from .precision import Precision
from .data_feed import to_device
from .stages import Stage
from .workers import original_errors


def stage_num_classes(recipe: Recipe, stage_name: str) -> int:
    if stage_name == "camera" and recipe.model.camera_backbone is not None and recipe.model.camera_backbone.num_classes:
        return recipe.model.camera_backbone.num_classes
    return recipe.model.num_classes


def class_names(recipe: Recipe, num_classes: int) -> list[str]:
    """Training-class names of the recipe's data set (``class_N`` when the counts differ)."""
    try:
        from ..data.label_config import DATASET_LABEL_CONFIG, load_label_config

        names = list(load_label_config(DATASET_LABEL_CONFIG[recipe.data.dataset]).class_names)
    except Exception:  # an unknown data set: fall back to numbered names
        names = []
    return names if len(names) == num_classes else [f"class_{i}" for i in range(num_classes)]


#: What each stage's validation measures: the area its own prediction covers.
STAGE_AREAS = {"lidar": "full range view", "camera": "camera image", "fusion": "overlap crop"}
#: The area every stage with a range-view prediction is also measured on (``pyfu eval``'s).
OVERLAP_AREA = "overlap crop"


def area_label(area: str) -> str:
    """``full range view`` -> ``full range view (range-view pixels)``: what is counted, and where."""
    return f"{area} ({'camera pixels' if area == 'camera image' else 'range-view pixels'})"


@torch.no_grad()
def validate_stage(stage: Stage, loader: DataLoader, num_classes: int, precision: Precision, device: torch.device,
                   max_batches: int | None = None, crop: Crop | None = None) -> dict[str, Any]:
    """Confusion matrices of the stage's own prediction on the validation split, per area: the
    stage's own (:data:`STAGE_AREAS`, first) and, for the lidar stage given ``crop``, the overlap
    crop too, so that it compares with the fusion stage and ``pyfu eval``."""
    from ..metrics import ConfusionMatrix

    own = STAGE_AREAS[stage.name]
    matrices = {own: ConfusionMatrix(num_classes)}
    window = None
    if stage.name == "lidar" and crop is not None:
        matrices[OVERLAP_AREA] = ConfusionMatrix(num_classes)
        window = (slice(None), slice(crop.top, crop.top + crop.height), slice(crop.left, crop.left + crop.width))
    was_training = stage.model.training
    stage.model.eval()
    for index, batch in enumerate(original_errors(loader)):
        if max_batches is not None and index >= max_batches:
            break
        batch = to_device(batch, device)
        with precision.autocast(device):
            logits = stage.part(*stage.frozen_inputs(batch))
        predicted, target = predicted_classes(logits), stage.target(batch)
        keep = target != 0
        matrices[own].update(predicted[keep], target[keep])
        if window is not None:
            inside, target_inside = predicted[window], target[window]
            keep = target_inside != 0
            matrices[OVERLAP_AREA].update(inside[keep], target_inside[keep])
    set_train_mode(stage.model, stage.trainable, was_training)
    return matrices


def format_valid(valid: dict[str, Any]) -> str:
    """``valid mIoU 30.2 % on the full range view (range-view pixels), 24.0 % on the overlap crop ...``:
    every figure with the area it was measured on (older checkpoints recorded none)."""
    if "miou" not in valid:
        return "not validated"
    areas = valid.get("areas") or {valid.get("area", "area not recorded"): {"miou": valid["miou"]}}
    return "valid mIoU " + ", ".join(f"{100 * part['miou']:.1f} % on the {area_label(name)}"
                                    for name, part in areas.items())
