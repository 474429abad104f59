"""Before any stage trains: the recipe's model (no checkpoints) and one batch through it
(:func:`pyfu_registry.graph.guard.preflight`), so a plugin that breaks its promise stops the
run before the lidar stage has spent its time."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch

from ..graph.assemble import assemble
from ..graph.guard import PREFLIGHT_BATCH, preflight
from ..graph.validate import validate_recipe


def preflight_recipe(recipe: Any, stage_names: Sequence[str], build_dataset: Callable[..., Any],
                     collate: Callable[[list], dict], device: torch.device) -> None:
    """Before training: build the recipe's model (no checkpoints) and :func:`preflight` it on the
    first :data:`PREFLIGHT_BATCH` training samples (fewer if the set is smaller); the whole
    graph when a fusion stage runs, else the lidar backbone."""
    model = assemble(validate_recipe(recipe), load_checkpoints=False).to(device)
    purpose = "fusion" if "fusion" in stage_names and model.fusion_network is not None else "lidar"
    dataset = build_dataset(recipe.data, "train", purpose, None)
    if len(dataset) == 0:
        return
    samples = [dataset[i] for i in range(min(PREFLIGHT_BATCH, len(dataset)))]
    batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in collate(samples).items()}
    if purpose == "lidar":
        batch = {"range_image": batch["range_image"]}
    preflight(model, batch)
