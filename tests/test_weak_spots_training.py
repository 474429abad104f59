"""Training safety checks that a mutation experiment found untested: the frozen-module check,
resume in the middle of an epoch, refused hand-overs, atomic saves, and checkpoint mismatches.

Written against public behaviour (``train()``, ``save_checkpoint``/``load_checkpoint``, the CLI)
so that the tests survive rewrites of the engine's internals."""

from __future__ import annotations

import resource
import signal

import pytest
import torch

from pyfu_registry.cli.main import main
from pyfu_registry.errors import PyfuError
from pyfu_registry.train.checkpoint import load_checkpoint, save_checkpoint
from pyfu_registry.train.engine import default_model_factory, train
from train_fixtures import tiny_recipe, tiny_recipe_data, write_recipe

LIDAR_ONLY = [{"name": "lidar", "iterations": 5, "batch_size": 2, "flip": 0.5, "checkpoint_every": 2,
               "optimizer": {"name": "sgd", "lr": 0.01}}]


def _fusion_from(camera_checkpoint) -> list[dict]:
    return [{"name": "fusion", "iterations": 2, "batch_size": 2, "init_from": str(camera_checkpoint),
             "optimizer": {"name": "sgd", "lr": 0.01}}]


def test_frozen_module_that_moves_during_fusion_is_named(trained_run, tmp_path):
    recipe0, out, _ = trained_run
    recipe = tiny_recipe(recipe0.data.root, tmp_path / "run", _fusion_from(out / "camera"))

    def drifting_camera(recipe):
        """The real model, but the frozen camera backbone nudges its own classifier on every forward."""
        model = default_model_factory(recipe)

        def drift(module, inputs, output):
            with torch.no_grad():
                module.classifier.bias.add_(1e-3)

        model.camera_backbone.register_forward_hook(drift)
        return model

    with pytest.raises(PyfuError, match=r"frozen.*camera_backbone") as error:
        train(recipe, model_factory=drifting_camera)
    assert "lidar_backbone" not in str(error.value)
    # A stage that failed its frozen check hands nothing over.
    checkpoint = tmp_path / "run" / "fusion" / "checkpoint.pt"
    assert not checkpoint.exists() or not load_checkpoint(checkpoint)["complete"]


def test_resume_in_the_middle_of_an_epoch_matches_an_uninterrupted_run(tiny_root, tmp_path):
    # 6 training scans, batch 2: 3 iterations per epoch; the interruptions at 1 and 4 are mid-epoch.
    straight = train(tiny_recipe(tiny_root, tmp_path / "straight", LIDAR_ONLY))[0]
    recipe = tiny_recipe(tiny_root, tmp_path / "resumed", LIDAR_ONLY)
    assert train(recipe, stop_after=1)[0].iterations == 1
    second = train(recipe, resume=True, stop_after=3)[0]
    assert not second.complete and second.iterations == 4
    assert load_checkpoint(second.checkpoint)["iteration"] == 4
    resumed = train(recipe, resume=True)[0]
    assert resumed.complete and resumed.iterations == 5
    a, b = load_checkpoint(straight.checkpoint)["model"], load_checkpoint(resumed.checkpoint)["model"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_unfinished_previous_stage_is_refused_as_hand_over(tiny_root, tmp_path, capsys):
    stages = [{"name": "lidar", "iterations": 3, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}},
              {"name": "camera", "iterations": 2, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    recipe = tiny_recipe(tiny_root, tmp_path / "run", stages)
    results = train(recipe, stop_after=1)
    assert [r.complete for r in results] == [False]  # stops after the unfinished lidar stage
    lidar_checkpoint = tmp_path / "run" / "lidar" / "checkpoint.pt"
    with pytest.raises(PyfuError, match="unfinished") as error:
        train(recipe, stages=["camera"])
    assert str(lidar_checkpoint) in str(error.value)
    assert not (tmp_path / "run" / "camera" / "checkpoint.pt").exists()
    # The same through the CLI: exit 2 naming the checkpoint.
    path = write_recipe(tmp_path / "recipe.yaml", tiny_recipe_data(tiny_root, tmp_path / "run", stages))
    assert main(["train", str(path), "--stages", "camera"]) == 2
    first_line = capsys.readouterr().err.splitlines()[0]
    assert "unfinished" in first_line and str(lidar_checkpoint) in first_line


def test_save_that_fails_halfway_keeps_the_old_checkpoint_and_no_temporary_file(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"model": {"w": torch.zeros(8)}, "iteration": 1})
    before = path.read_bytes()
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    limit = 256 * 1024  # a "full disk": writing past 256 KiB of any file fails (EFBIG)
    if soft != resource.RLIM_INFINITY and soft < limit:
        pytest.skip("file size limit already below the test's")
    previous_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        with pytest.raises((OSError, RuntimeError)):
            save_checkpoint(path, {"model": {"w": torch.randn(1 << 20)}, "iteration": 2})  # 4 MiB
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, previous_handler)
    assert path.read_bytes() == before
    assert load_checkpoint(path)["iteration"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_shape_mismatch_through_pyfu_eval_exits_2_naming_the_key(trained_run, tmp_path, capsys):
    recipe, out, _ = trained_run
    payload = load_checkpoint(out / "fusion")
    payload["model"]["fusion_network.classifier.weight"] = torch.zeros(20, 9, 1, 1)
    bad = save_checkpoint(tmp_path / "bad.pt", payload)
    path = write_recipe(tmp_path / "tiny.yaml", tiny_recipe_data(recipe.data.root, out))
    assert main(["eval", str(path), "--checkpoint", str(bad), "--json"]) == 2
    captured = capsys.readouterr()
    first_line = captured.err.splitlines()[0]
    assert "shape mismatch" in first_line and "fusion_network.classifier.weight" in first_line
    assert "(20, 9, 1, 1)" in first_line and str(bad) in first_line
    assert "Traceback" not in captured.err and captured.out == ""
