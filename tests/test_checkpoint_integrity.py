"""Checkpoint digests verified on every load, and eval / predict / export refusing a recipe whose
model or data geometry differs from the checkpoint's own recorded recipe."""

from __future__ import annotations

import shutil
import stat

import pytest
import torch

from pyfu_registry.cli.main import main
from pyfu_registry.train.checkpoint import CheckpointError, load_checkpoint, payload_digest, save_checkpoint
from pyfu_registry.train.engine import train
from train_fixtures import tiny_recipe, tiny_recipe_data, tiny_root, trained_run, write_recipe  # noqa: F401


def flip_weight_bytes(path, count: int = 8) -> None:
    """Flip ``count`` bytes inside the largest weight tensor of a checkpoint file, in place."""
    payload = load_checkpoint(path)
    name, tensor = max(payload["model"].items(), key=lambda item: item[1].numel())
    raw = tensor.contiguous().view(torch.uint8).numpy().tobytes()
    data = bytearray(path.read_bytes())
    at = data.find(raw[:256])
    assert at >= 0, f"{name}'s bytes not found in {path}"
    middle = at + len(raw) // 2
    for i in range(middle, middle + count):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_eight_flipped_weight_bytes_are_refused_naming_the_file(trained_run, tmp_path, capsys):
    recipe, out, _ = trained_run
    copy = tmp_path / "checkpoint.pt"
    shutil.copy(out / "fusion" / "checkpoint.pt", copy)
    load_checkpoint(copy)  # intact: loads
    flip_weight_bytes(copy)
    torch.load(copy, map_location="cpu", weights_only=True)  # torch itself reads it without a word
    with pytest.raises(CheckpointError, match=rf"checkpoint {copy} is corrupt: its content does not match"):
        load_checkpoint(copy)
    path = write_recipe(tmp_path / "tiny.yaml", tiny_recipe_data(recipe.data.root, out))
    assert main(["eval", str(path), "--checkpoint", str(copy)]) == 2
    assert f"checkpoint {copy} is corrupt" in capsys.readouterr().err


def test_an_edited_value_or_a_missing_digest_is_refused(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"model": {"w": torch.ones(3)}, "iteration": 4})
    payload = torch.load(path, weights_only=True)
    assert payload["digest"] == payload_digest(payload)
    torch.save(dict(payload, iteration=5), tmp_path / "edited.pt")  # a value changed, digest kept
    with pytest.raises(CheckpointError, match="is corrupt"):
        load_checkpoint(tmp_path / "edited.pt")
    torch.save({k: v for k, v in payload.items() if k != "digest"}, tmp_path / "old.pt")
    with pytest.raises(CheckpointError, match="records no content digest"):
        load_checkpoint(tmp_path / "old.pt")


def test_checkpoints_get_the_permissions_of_other_outputs(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", {"model": {}})
    import os

    mask = os.umask(0o022)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask


def test_a_corrupted_checkpoint_in_the_store_is_not_reused(tiny_root, tmp_path):
    stages = [{"name": "lidar", "iterations": 2, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    store = tmp_path / "store"
    first = train(tiny_recipe(tiny_root, tmp_path / "a", stages), stage_store=store)
    flip_weight_bytes(first[0].checkpoint)
    with pytest.raises(CheckpointError, match=rf"{first[0].checkpoint} is corrupt"):
        train(tiny_recipe(tiny_root, tmp_path / "b", stages), stage_store=store)


def test_eval_predict_export_refuse_another_geometry_listing_it_unless_accepted(trained_run, tmp_path, capsys):
    recipe, out, _ = trained_run
    path = write_recipe(tmp_path / "tiny.yaml", tiny_recipe_data(recipe.data.root, out))
    checkpoint = str(out / "fusion")
    moved = ["--set", "data.overlap.left=40", "--set", "data.range_image.fov_up_deg=3.0"]
    for command in (["eval", str(path), "--checkpoint", checkpoint],
                    ["predict", str(path), "--checkpoint", checkpoint, "--out", str(tmp_path / "pred")],
                    ["export", str(path), "--checkpoint", checkpoint, "--out", str(tmp_path / "m.onnx")]):
        assert main([*command, *moved]) == 2, command
        err = capsys.readouterr().err
        assert "data.overlap.left: 48 → 40" in err and "data.range_image.fov_up_deg: 2.0 → 3.0" in err, err
        assert "--accept-recipe-change" in err
    assert not (tmp_path / "m.onnx").exists() and not (tmp_path / "pred" / "predictions.json").exists()
    assert main(["eval", str(path), "--checkpoint", checkpoint, "--max-batches", "1", *moved,
                 "--accept-recipe-change"]) == 0
    assert "differs from the one checkpoint" in capsys.readouterr().err
    # What does not fix the geometry may differ (the run's output folder, logging, the seed).
    assert main(["eval", str(path), "--checkpoint", checkpoint, "--max-batches", "1", "--set", "train.seed=9"]) == 0
