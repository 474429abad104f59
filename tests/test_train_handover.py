"""Fusion with ``train_camera: true`` after a lidar stage alone: the camera backbone starts from
the recipe's local weights file, or from scratch — never from a camera stage it does not have."""

from __future__ import annotations

import torch

from pyfu_registry.train.checkpoint import load_checkpoint
from pyfu_registry.train.engine import default_model_factory, train
from train_fixtures import tiny_recipe, tiny_root  # noqa: F401  (fixture)

STAGES = [{"name": "lidar", "iterations": 2, "batch_size": 2, "class_weights": "none",
           "optimizer": {"name": "adam", "lr": 0.002}},
          {"name": "fusion", "iterations": 1, "batch_size": 2, "class_weights": "none", "train_camera": True,
           "camera_lr": 1e-12, "optimizer": {"name": "sgd", "lr": 0.01, "momentum": 0.0, "weight_decay": 0.0}}]


def test_fusion_trains_camera_from_scratch_or_from_local_weights(tiny_root, tmp_path, capsys):
    out = tmp_path / "run"
    results = train(tiny_recipe(tiny_root, out, STAGES))
    assert [r.complete for r in results] == [True, True]
    assert "training it from scratch" in capsys.readouterr().err
    saved = load_checkpoint(results[1].checkpoint)
    assert any(k.startswith("camera_backbone.") for k in saved["model"])
    assert "camera_backbone" not in saved["handover"]["modules"]

    # A local weights file named by the recipe: the camera backbone starts from it.
    weights = tmp_path / "camera.pt"
    donor = default_model_factory(tiny_recipe(tiny_root, tmp_path / "donor", STAGES, overrides=["train.seed=7"]))
    with torch.no_grad():
        for parameter in donor.camera_backbone.parameters():
            parameter.add_(0.5)  # far from any fresh initialisation
    torch.save(donor.camera_backbone.state_dict(), weights)
    recipe = tiny_recipe(tiny_root, out, STAGES, overrides=[f"model.camera_backbone.checkpoint={weights}"])
    fusion = train(recipe, stages=["fusion"], overwrite=True)[0]
    assert f"starting it from {weights}" in capsys.readouterr().err
    trained = load_checkpoint(fusion.checkpoint)["model"]
    for name, parameter in donor.camera_backbone.named_parameters():
        assert torch.allclose(trained[f"camera_backbone.{name}"], parameter, atol=1e-6), name
