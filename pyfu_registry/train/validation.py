"""Validation of a stage's own prediction, and the class names and counts it reports."""

from __future__ import annotations

from typing import Any

import torch
from torch.utils.data import DataLoader

from ..metrics import predicted_classes
from ..recipe.schema import Recipe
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


@torch.no_grad()
def validate_stage(stage: Stage, loader: DataLoader, num_classes: int, precision: Precision, device: torch.device,
                   max_batches: int | None = None) -> Any:
    """Confusion matrix of the stage's own prediction on the validation split."""
    from ..metrics import ConfusionMatrix

    matrix = ConfusionMatrix(num_classes)
    was_training = stage.model.training
    stage.model.eval()
    for index, batch in enumerate(original_errors(loader)):
        if max_batches is not None and index >= max_batches:
            break
        batch = to_device(batch, device)
        with precision.autocast(device):
            logits = stage.part(*stage.frozen_inputs(batch))
        target = stage.target(batch)
        keep = target != 0
        matrix.update(predicted_classes(logits)[keep], target[keep])
    set_train_mode(stage.model, stage.trainable, was_training)
    return matrix
