"""The staged engine on tiny real inputs: outputs of each stage, strict hand-over, frozen modules."""

from __future__ import annotations

import json

import pytest
import torch

from pyfu_registry.errors import PyfuError
from pyfu_registry.graph import build_model
from pyfu_registry.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from pyfu_registry.train.engine import train
from pyfu_registry.train.freeze import apply_freeze, set_train_mode, trainable_parameters
from pyfu_registry.train.metrics_log import read_metrics
from pyfu_registry.train.stages import build_stage
from train_fixtures import tiny_recipe, tiny_root, trained_run  # noqa: F401  (fixtures)


def test_each_stage_writes_checkpoint_log_and_plot(trained_run):
    recipe, out, results = trained_run
    assert [r.name for r in results] == ["lidar", "camera", "fusion"]
    assert all(r.complete for r in results)
    for result in results:
        stage_dir = out / result.name
        assert (stage_dir / "checkpoint.pt").is_file()
        assert (stage_dir / "curves.png").stat().st_size > 1000
        events = [r["event"] for r in read_metrics(stage_dir / "metrics.jsonl")]
        assert events[0] == "start" and "valid" in events and events[-1] == "end"
        train_records = read_metrics(stage_dir / "metrics.jsonl", "train")
        assert len(train_records) == result.max_iterations
        assert all(r["loss"] > 0 and r["samples_per_s"] > 0 for r in train_records)
        assert train_records[-1]["lr"] == pytest.approx(0.0)  # poly schedule reaches 0 at i_max
        assert 0.0 <= result.valid["miou"] <= 1.0
    lidar = load_checkpoint(out / "lidar" / "checkpoint.pt")
    assert {k.split(".")[0] for k in lidar["model"]} == {"lidar_backbone"}
    fusion = load_checkpoint(out / "fusion")
    assert {k.split(".")[0] for k in fusion["model"]} == {"lidar_backbone", "camera_backbone", "fusion_network"}
    assert fusion["complete"] and fusion["recipe"]["name"] == "tiny" and "lidar_backbone" in fusion["recipe_yaml"]
    assert "pyfu-registry" in fusion["distributions"] and fusion["plugins"]
    assert fusion["rank_checksum"]["identical"]
    weights = json.loads((out / "class_weights.json").read_text())
    assert set(weights) == {"lidar", "camera", "fusion"} and weights["lidar"]["weights"][0] == 0.0


def test_frozen_backbones_keep_parameters_and_buffers(trained_run):
    recipe, out, _ = trained_run
    camera_stage = load_checkpoint(out / "camera")["model"]
    fusion_stage = load_checkpoint(out / "fusion")["model"]
    frozen_keys = [k for k in camera_stage if k.split(".")[0] in ("lidar_backbone", "camera_backbone")]
    assert any("running_mean" in k for k in frozen_keys)  # buffers are compared too
    for key in frozen_keys:
        assert torch.equal(camera_stage[key], fusion_stage[key]), key
    # ... and the camera stage left the lidar backbone it inherited untouched.
    lidar_stage = load_checkpoint(out / "lidar")["model"]
    assert all(torch.equal(lidar_stage[k], camera_stage[k]) for k in lidar_stage)
    check = read_metrics(out / "fusion" / "metrics.jsonl", "frozen_check")[0]
    assert check["ok"] and set(check["modules"]) == {"lidar_backbone", "camera_backbone"}
    assert all(m["reference"] == m["now"] for m in check["modules"].values())


def test_freeze_excludes_modules_from_grad_optimizer_and_train_mode(tiny_root, tmp_path):
    recipe = tiny_recipe(tiny_root, tmp_path / "run")
    model = build_model(recipe)
    stage = build_stage(recipe.train.stages[2], model)
    frozen = apply_freeze(model, stage.trainable)
    assert frozen == ["camera_backbone", "lidar_backbone"]
    set_train_mode(model, stage.trainable, True)
    assert model.fusion_network.training
    assert not any(m.training for m in model.lidar_backbone.modules())
    assert not any(m.training for m in model.camera_backbone.modules())
    names = [n for n, _ in trainable_parameters(model, stage.trainable)]
    assert names and all(n.startswith("fusion_network.") for n in names)
    assert not any(p.requires_grad for p in model.lidar_backbone.parameters())
    # The trainable part wrapped by DDP holds no frozen parameter at all.
    assert all(p.requires_grad for p in stage.part.parameters())


def test_strict_hand_over_names_missing_keys(tiny_root, trained_run, tmp_path):
    _, out, _ = trained_run
    payload = load_checkpoint(out / "camera")
    dropped = sorted(k for k in payload["model"] if k.startswith("camera_backbone."))[0]
    del payload["model"][dropped]
    payload["model"]["lidar_backbone.not_a_layer.weight"] = torch.zeros(1)
    bad = save_checkpoint(tmp_path / "bad.pt", payload)
    fusion_only = [{"name": "fusion", "iterations": 1, "batch_size": 2, "init_from": str(bad)}]
    with pytest.raises(CheckpointError) as error:
        train(tiny_recipe(tiny_root, tmp_path / "strict", fusion_only))
    message = str(error.value)
    assert dropped in message and "missing keys" in message
    assert "lidar_backbone.not_a_layer.weight" in message and "unexpected keys" in message
    # strict_load: false loads what fits and trains.
    lenient = [dict(fusion_only[0], strict_load=False)]
    results = train(tiny_recipe(tiny_root, tmp_path / "lenient", lenient))
    assert results[0].complete


def test_stage_without_previous_checkpoint_is_an_error(tiny_root, tmp_path):
    recipe = tiny_recipe(tiny_root, tmp_path / "fresh")
    with pytest.raises(CheckpointError, match="does not exist"):
        train(recipe, stages=["fusion"])
    with pytest.raises(PyfuError, match="not in the recipe"):
        train(recipe, stages=["lidar", "nope"])


def test_fusion_with_trainable_camera_uses_camera_lr(tiny_root, trained_run, tmp_path):
    _, out, _ = trained_run
    stages = [{"name": "fusion", "iterations": 2, "batch_size": 2, "train_camera": True, "camera_lr": 0.0005,
               "init_from": str(out / "camera"), "optimizer": {"name": "sgd", "lr": 0.01}}]
    result = train(tiny_recipe(tiny_root, tmp_path / "cam", stages))[0]
    payload = load_checkpoint(result.checkpoint)
    groups = payload["optimizer"]["param_groups"]
    assert len(groups) == 2 and payload["schedule"]["base_lrs"] == [0.01, 0.0005]
    before = load_checkpoint(out / "camera")["model"]
    changed = [k for k in before if k.startswith("camera_backbone.") and not torch.equal(before[k], payload["model"][k])]
    assert changed  # the camera backbone trained
    assert all(torch.equal(before[k], payload["model"][k]) for k in before if k.startswith("lidar_backbone."))


def test_bf16_autocast_on_cpu_and_fp16_refused(tiny_root, tmp_path):
    stages = [{"name": "lidar", "iterations": 2, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    result = train(tiny_recipe(tiny_root, tmp_path / "bf16", stages, precision="bf16", device="cpu"))[0]
    losses = [r["loss"] for r in read_metrics(result.directory / "metrics.jsonl", "train")]
    assert result.complete and all(0 < loss < 10 for loss in losses)
    with pytest.raises(PyfuError, match="fp16 needs a CUDA device"):
        train(tiny_recipe(tiny_root, tmp_path / "fp16", stages, precision="fp16", device="cpu"))
