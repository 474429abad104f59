"""The hand-over between stages by hand, without training: which checkpoint a fusion stage may
start from, what it loads, the frozen check's references, and the messages that name the file."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pyfu_registry import build_model, load_recipe
from pyfu_registry.train.checkpoint import CheckpointError, model_state, save_checkpoint
from pyfu_registry.train.freeze import checkpoint_digests, module_digests
from pyfu_registry.train.handover import HandOver, freeze, hand_over, required_modules
from pyfu_registry.train.stages import build_stage
from test_unit_freeze_checkpoint import _record

DEMO = Path(__file__).resolve().parent.parent / "recipes" / "demo_cpu.yaml"
BACKBONES = ["camera_backbone", "lidar_backbone"]


@pytest.fixture(scope="module")
def recipe():
    return load_recipe(DEMO)


def _stage(recipe, model, name: str, **overrides):
    config = next(s for s in recipe.train.stages if s.name == name)
    return build_stage(config.model_copy(update=overrides), model)


def _checkpoint(path: Path, model, modules=BACKBONES, **fields) -> Path:
    state = model_state(model, modules)
    save_checkpoint(path, _record(model=state, saved_modules=list(modules), **fields).to_payload())
    return path


def test_what_each_stage_requires(recipe) -> None:
    model = build_model(recipe)
    assert required_modules(_stage(recipe, model, "lidar")) == ()
    assert required_modules(_stage(recipe, model, "fusion")) == ("lidar_backbone", "camera_backbone")
    assert required_modules(_stage(recipe, model, "fusion", train_camera=True)) == ("lidar_backbone",)


def test_a_fusion_stage_without_a_previous_stage_is_refused(recipe) -> None:
    model = build_model(recipe)
    with pytest.raises(CheckpointError) as error:
        hand_over(recipe, model, _stage(recipe, model, "fusion"), None)
    assert str(error.value) == ("stage 'fusion' trains on frozen pretrained lidar_backbone, camera_backbone but the "
                                "recipe runs no stage before it: set init_from to a checkpoint (or strict_load: false)")
    assert hand_over(recipe, model, _stage(recipe, model, "lidar"), None) == HandOver()  # needs nothing


def test_missing_unfinished_and_non_finite_sources_are_refused(recipe, tmp_path) -> None:
    model = build_model(recipe)
    fusion = _stage(recipe, model, "fusion")
    missing = tmp_path / "none.pt"
    with pytest.raises(CheckpointError) as error:
        hand_over(recipe, model, fusion, missing)
    assert str(error.value) == (f"stage 'fusion' starts from {missing}, which does not exist: run the previous stage "
                                "first (pyfu train --stages ...) or set the stage's init_from")
    unfinished = _checkpoint(tmp_path / "unfinished.pt", model, stage="camera", complete=False, iteration=7)
    with pytest.raises(CheckpointError) as error:
        hand_over(recipe, model, fusion, unfinished)
    assert str(error.value) == (f"{unfinished} is from an unfinished stage 'camera' (iteration 7): finish it with "
                                "--resume first")
    source = build_model(recipe)
    with torch.no_grad():
        next(source.lidar_backbone.parameters()).fill_(float("nan"))
    with pytest.raises(CheckpointError, match=f"checkpoint {tmp_path / 'nan.pt'} holds non-finite weights"):
        hand_over(recipe, model, fusion, _checkpoint(tmp_path / "nan.pt", source))


def test_a_strict_hand_over_loads_both_backbones_and_records_their_digests(recipe, tmp_path) -> None:
    source = build_model(recipe)
    path = _checkpoint(tmp_path / "camera.pt", source)
    model = build_model(recipe)
    record = hand_over(recipe, model, _stage(recipe, model, "fusion"), path)
    assert record.modules == BACKBONES and record.source == str(path)
    assert record.digests == module_digests(source, BACKBONES) == checkpoint_digests(model_state(source, BACKBONES),
                                                                                      BACKBONES)
    assert module_digests(model, BACKBONES) == module_digests(source, BACKBONES)
    frozen = freeze(model, _stage(recipe, model, "fusion"), record)
    assert frozen == BACKBONES and record.digests == module_digests(source, BACKBONES) and record.initial == {}


def test_a_strict_hand_over_missing_a_backbone_names_it(recipe, tmp_path) -> None:
    source = build_model(recipe)
    path = _checkpoint(tmp_path / "lidar.pt", source, modules=["lidar_backbone"])
    model = build_model(recipe)
    with pytest.raises(CheckpointError, match=r"missing keys \(\d+\): camera_backbone\."):
        hand_over(recipe, model, _stage(recipe, model, "fusion"), path)


def test_training_the_camera_in_fusion_starts_it_from_scratch_and_says_so(recipe, tmp_path, capsys) -> None:
    source = build_model(recipe)
    path = _checkpoint(tmp_path / "lidar.pt", source, modules=["lidar_backbone"])
    model = build_model(recipe)
    stage = _stage(recipe, model, "fusion", train_camera=True)
    record = hand_over(recipe, model, stage, path)
    assert record.modules == ["lidar_backbone"]
    assert capsys.readouterr().err.strip() == (f"pyfu: fusion stage: camera backbone not in {path} and the recipe "
                                               "names no model.camera_backbone.checkpoint; training it from scratch")
    frozen = freeze(model, stage, record)
    assert frozen == ["lidar_backbone"] and list(record.digests) == ["lidar_backbone"] and record.initial == {}


def test_a_lenient_hand_over_keeps_the_initialised_rest_as_reference(recipe, tmp_path) -> None:
    source = build_model(recipe)
    path = _checkpoint(tmp_path / "lidar.pt", source, modules=["lidar_backbone"])
    model = build_model(recipe)
    stage = _stage(recipe, model, "fusion", strict_load=False)
    record = hand_over(recipe, model, stage, path)
    assert record.modules == ["lidar_backbone"] and record.digests == module_digests(source, ["lidar_backbone"])
    frozen = freeze(model, stage, record)
    assert frozen == BACKBONES
    assert record.initial == module_digests(model, ["camera_backbone"])  # not handed over: its initial state


def test_hand_over_payload_round_trip() -> None:
    record = HandOver(["lidar_backbone"], {"lidar_backbone": "a"}, {"camera_backbone": "b"}, "x.pt")
    assert HandOver.from_payload(record.to_payload()) == record
    old = {"modules": ["m"], "digests": {}, "source": "s"}  # written before 'initial' existed
    assert HandOver.from_payload(old) == HandOver(["m"], {}, {}, "s")


def test_training_the_camera_in_fusion_starts_it_from_the_recipes_weights(recipe, tmp_path, capsys, caplog) -> None:
    import logging

    source = build_model(recipe)
    weights = tmp_path / "camera_weights.pt"
    state = source.camera_backbone.state_dict()
    torch.save({**state, "extra.unused": torch.zeros(1)}, weights)  # an extra key: loaded leniently
    with_weights = load_recipe(DEMO, [f"model.camera_backbone.checkpoint={weights}"])
    path = _checkpoint(tmp_path / "lidar.pt", source, modules=["lidar_backbone"])
    model = build_model(with_weights)
    model.camera_backbone.load_state_dict({k: torch.zeros_like(v) for k, v in state.items()})
    with caplog.at_level(logging.INFO, logger="pyfu_registry.train.handover"):
        hand_over(with_weights, model, _stage(with_weights, model, "fusion", train_camera=True), path)
    assert module_digests(model, ["camera_backbone"]) == module_digests(source, ["camera_backbone"])
    assert capsys.readouterr().err.strip() == (f"pyfu: fusion stage: camera backbone not in {path}; starting it from "
                                               f"{weights} (model.camera_backbone.checkpoint)")
    assert any(r.getMessage().startswith(f"camera backbone weights from {weights}\n") for r in caplog.records)


def test_without_a_checkpoint_the_camera_message_says_so(recipe, capsys) -> None:
    model = build_model(recipe)
    stage = _stage(recipe, model, "fusion", train_camera=True, strict_load=False)
    assert hand_over(recipe, model, stage, None).modules == []
    assert capsys.readouterr().err.strip() == ("pyfu: fusion stage: camera backbone no checkpoint to start from and the "
                                               "recipe names no model.camera_backbone.checkpoint; training it from scratch")


def test_a_checkpoint_that_does_not_say_it_is_complete_is_refused(recipe, tmp_path) -> None:
    source = build_model(recipe)
    payload = _record(model=model_state(source, BACKBONES), saved_modules=BACKBONES).to_payload()
    del payload["complete"]
    path = tmp_path / "old.pt"
    save_checkpoint(path, payload)
    model = build_model(recipe)
    with pytest.raises(CheckpointError, match="is from an unfinished stage"):
        hand_over(recipe, model, _stage(recipe, model, "fusion"), path)


def test_load_errors_name_the_checkpoint(recipe, tmp_path) -> None:
    source = build_model(recipe)
    path = _checkpoint(tmp_path / "lidar.pt", source, modules=["lidar_backbone"])
    model = build_model(recipe)
    with pytest.raises(CheckpointError) as error:
        hand_over(recipe, model, _stage(recipe, model, "fusion"), path)
    assert str(error.value).startswith(f"checkpoint {path} does not fit the model: missing keys")


def test_only_a_fusion_stage_that_lacks_the_camera_talks_about_it(recipe, tmp_path, capsys) -> None:
    model = build_model(recipe)
    hand_over(recipe, model, _stage(recipe, model, "camera"), None)  # the camera stage trains it: nothing to say
    path = _checkpoint(tmp_path / "camera.pt", build_model(recipe))
    hand_over(recipe, model, _stage(recipe, model, "fusion", train_camera=True), path)  # handed over: nothing to say
    assert capsys.readouterr().err == ""


def test_only_the_fusion_stage_starts_the_pyramid_head_from_the_lidar_head(tmp_path, capsys) -> None:
    # the copy needs the lidar head's widths: the PFB's neck at the lidar FPN's 32 channels
    pfb = load_recipe(DEMO.parent / "demo_pfb.yaml", ["model.head.params.init_from_lidar_head=true",
                                                      "model.fusion.neck.channels=32"])
    source = build_model(pfb)
    path = _checkpoint(tmp_path / "camera.pt", source)
    model = build_model(pfb)
    hand_over(pfb, model, _stage(pfb, model, "camera"), None)
    assert "pyramid head" not in capsys.readouterr().err
    hand_over(pfb, model, _stage(pfb, model, "fusion"), path)
    assert "pyramid head starts from the lidar backbone's semantic head" in capsys.readouterr().err
    head = model.fusion_network.head.state_dict()
    lidar_head = [m for m in source.lidar_backbone.children() if type(m).__name__ == "SemanticHead"][0].state_dict()
    assert all(torch.equal(head[k], lidar_head[k]) for k in head)
