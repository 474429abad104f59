"""PFB-only rows: the pyramid head may start from the trained lidar backbone's semantic head
(``model.head.params.init_from_lidar_head``), copied strictly at a fresh fusion stage's start."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from train_fixtures import REPO, tiny_recipe_data, write_recipe

from pyfu_registry import build_model, load_recipe
from pyfu_registry.errors import PyfuError
from pyfu_registry.train.checkpoint import load_checkpoint
from pyfu_registry.train.engine import train
from pyfu_registry.train.head_init import HeadInitError, copy_lidar_head

PFB_ONLY = sorted((REPO / "recipes" / "paper").glob("*_pfb_*.yaml"))
PFB_ONLY = [p for p in PFB_ONLY if "_pfb_pfh_" not in p.name]


def _pfb_recipe(root: Path, out: Path, init_from: Path, channels: int = 8, init: bool = True, lr: float = 1e-12):
    stages = [{"name": "fusion", "iterations": 1, "batch_size": 2, "init_from": str(init_from),
               "optimizer": {"name": "sgd", "lr": lr}}]
    data = tiny_recipe_data(root, out, stages)
    data["model"]["head"] = {"name": "lidar_semantic",
                             "params": {"channels": channels, "dpc_levels": 1, "init_from_lidar_head": init}}
    data["model"]["late_fusion"] = None
    return load_recipe(write_recipe(out.parent / f"{out.name}.yaml", data))


def _head_params(state: dict, prefix: str, model) -> dict:
    names = [n for n, _ in model.fusion_network.head.named_parameters()]
    return {n: state[f"{prefix}{n}"] for n in names}


@pytest.mark.parametrize("init", [True, False])
def test_fusion_stage_starts_head_from_lidar_head(tiny_root, trained_run, tmp_path, init):
    _, out, _ = trained_run
    recipe = _pfb_recipe(tiny_root, tmp_path / f"pfb_{init}", out / "camera", init=init)
    result = train(recipe)[0]
    state = load_checkpoint(result.checkpoint)["model"]
    lidar = load_checkpoint(out / "camera")["model"]
    model = build_model(recipe)
    head = _head_params(state, "fusion_network.head.", model)
    source = _head_params(lidar, "lidar_backbone.semantic_head.", model)
    close = [torch.allclose(head[n], source[n], atol=1e-6) for n in head]
    # lr 1e-12 for one iteration: a copied head is still the lidar head; a fresh one is not.
    assert all(close) == init


def test_mismatching_head_is_refused_naming_the_key(tiny_root, trained_run, tmp_path):
    _, out, _ = trained_run
    recipe = _pfb_recipe(tiny_root, tmp_path / "narrow", out / "camera", channels=4)
    with pytest.raises(HeadInitError) as error:
        train(recipe)
    message = str(error.value)
    assert isinstance(error.value, PyfuError)  # the CLI's exit status 2
    assert "narrow.yaml" in message and "model.head.params.init_from_lidar_head" in message
    # The first tensor that differs: the depthwise 3x3 sees the same 8 input channels, its pointwise 1x1 does not.
    assert "'extractors.0.0.1.0.weight' (shape (4, 8, 1, 1))" in message and "(shape (8, 8, 1, 1))" in message


@pytest.mark.parametrize("path", PFB_ONLY, ids=lambda p: p.stem)
def test_paper_pfb_heads_fit_the_lidar_head_only_at_its_widths(path):
    """The authors' PFB widths (neck 192, head 96 per branch) differ from the lidar head's (FPN 128,
    64 per branch): the copy is refused naming a tensor; at the lidar head's widths it fits."""
    recipe = load_recipe(path)
    with torch.device("meta"):
        model = build_model(recipe)
    with pytest.raises(HeadInitError, match="extractors"):
        copy_lidar_head(recipe, model)
    lidar = recipe.model.lidar_backbone.params
    recipe = load_recipe(path, [f"model.fusion.neck.channels={lidar['fpn_channels']}",
                                f"model.head.params.channels={lidar['head_channels']}"])
    with torch.device("meta"):
        model = build_model(recipe)
    assert copy_lidar_head(recipe, model) == len(model.fusion_network.head.state_dict())
