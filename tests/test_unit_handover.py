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
