"""The stage fingerprint: stable under what cannot change a stage's result, changed by what can."""

from __future__ import annotations

from pathlib import Path

import pytest

from pyfu_registry.train.fingerprint import FingerprintError, StageFingerprint, stage_fingerprint
from train_fixtures import tiny_recipe

ROOT = Path("/nonexistent/data")  # the fingerprint reads the recipe only, never the data


def _recipe(tmp_path: Path, out: str = "run", overrides=(), **train):
    return tiny_recipe(ROOT, tmp_path / out, overrides=overrides, **train)


def test_stable_under_output_path_logging_and_validation_changes(tmp_path):
    base = stage_fingerprint(_recipe(tmp_path), "lidar", {})
    other = stage_fingerprint(_recipe(tmp_path, "elsewhere", overrides=[
        "train.log_every=7", "train.progress=true", "train.threads=1", "name=renamed",
        "train.stages[0].checkpoint_every=5", "train.stages[0].val_every=2", "train.stages[0].val_batches=1"]), 0, {})
    assert base.digest == other.digest
    assert base.diff(other) == []
    assert len(base.digest) == 20 and int(base.digest, 16) >= 0


def test_changes_with_learning_rate_and_names_the_path(tmp_path):
    base = stage_fingerprint(_recipe(tmp_path), "lidar", {})
    changed = stage_fingerprint(_recipe(tmp_path, overrides=["train.stages[0].optimizer.lr=0.01"]), "lidar", {})
    assert base.digest != changed.digest
    assert base.diff(changed) == [("train.stages[0].optimizer.lr", 0.002, 0.01)]


@pytest.mark.parametrize("override, path", [
    ("train.seed=5", "train.seed"),
    ("train.precision=bf16", "train.precision"),
    ("data.range_image.height=32", "data.range_image.height"),
    ("model.lidar_backbone.params.fpn_channels=4", "model.lidar_backbone.params.fpn_channels"),
])
def test_changes_with_what_determines_the_result(tmp_path, override, path):
    base = stage_fingerprint(_recipe(tmp_path), "lidar", {})
    changed = stage_fingerprint(_recipe(tmp_path, overrides=[override]), "lidar", {})
    assert [p for p, _, _ in base.diff(changed)] == [path]


def test_model_parts_follow_the_stage(tmp_path):
    recipe = _recipe(tmp_path)
    changed = _recipe(tmp_path, overrides=["model.fusion.channels=4"])
    assert stage_fingerprint(recipe, "lidar", {}).digest == stage_fingerprint(changed, "lidar", {}).digest
    assert stage_fingerprint(recipe, "camera", {}).digest == stage_fingerprint(changed, "camera", {}).digest
    fusion = stage_fingerprint(recipe, "fusion", {}).diff(stage_fingerprint(changed, "fusion", {}))
    assert [p for p, _, _ in fusion] == ["model.fusion.channels"]
    camera = stage_fingerprint(recipe, "camera", {})
    assert any(p.startswith("model.lidar_backbone.") for p in camera.parts)  # built first: decides the init
    assert not any(p.startswith("model.camera_backbone") for p in stage_fingerprint(recipe, "lidar", {}).parts)


def test_upstream_device_and_plugins_are_parts(tmp_path):
    recipe = _recipe(tmp_path)
    a = stage_fingerprint(recipe, "camera", {"lidar": "aaaa"}, device_type="cpu")
    b = stage_fingerprint(recipe, "camera", {"lidar": "bbbb"}, device_type="cuda")
    assert {p for p, _, _ in a.diff(b)} == {"upstream.lidar", "device.type"}
    assert any(p.startswith("plugins.") and p.endswith(":small_camera") for p in a.parts)


def test_payload_round_trip_and_tampering_refused(tmp_path):
    fingerprint = stage_fingerprint(_recipe(tmp_path), "fusion", {"camera": "cccc"})
    again = StageFingerprint.from_payload(fingerprint.to_payload())
    assert again == fingerprint and again.parts == fingerprint.parts
    payload = fingerprint.to_payload()
    payload["parts"] = dict(payload["parts"], **{"train.seed": 99})
    with pytest.raises(FingerprintError, match="does not match"):
        StageFingerprint.from_payload(payload)
    with pytest.raises(FingerprintError, match="not in the recipe"):
        stage_fingerprint(_recipe(tmp_path), "nope", {})


def _leaves(prefix: str, value) -> dict:
    """Dotted recipe paths of every leaf (lists indexed ``[i]``, as the recipe's own paths)."""
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            out.update(_leaves(f"{prefix}.{key}" if prefix else key, item))
        return out or {prefix: value}
    if isinstance(value, list) and value and any(isinstance(v, (dict, list)) for v in value):
        out = {}
        for i, item in enumerate(value):
            out.update(_leaves(f"{prefix}[{i}]", item))
        return out
    return {prefix: value}


# Written from the documented rule (docs/training.md, "The stage fingerprint"), not from the code:
# which recipe sections each stage's result depends on, and what stays out of every stage.
STAGE_MODEL = {"lidar": ("num_classes", "checkpoint", "lidar_backbone"),
               "camera": ("num_classes", "checkpoint", "lidar_backbone", "camera_backbone"),
               "fusion": None}
FREE_STAGE = ("checkpoint_every", "val_every", "val_batches", "init_from")


@pytest.mark.parametrize("stage", ["lidar", "camera", "fusion"])
def test_every_recipe_value_that_decides_a_stage_is_in_its_fingerprint(tmp_path, stage):
    """Each leaf of ``data``, the stage's model parts, its own config (less the free keys), and the
    seed, precision and sync-batchnorm switches is a part, with the recipe's value; nothing else is."""
    recipe = _recipe(tmp_path, overrides=["train.stages[2].camera_lr=0.5", "train.sync_batchnorm=true"])
    index = [s.name for s in recipe.train.stages].index(stage)
    dump = recipe.model_dump(mode="json")
    expected = _leaves("data", dump["data"])
    model_keys = STAGE_MODEL[stage] or [k for k in dump["model"] if k != "guard"]
    for key in model_keys:
        expected.update(_leaves(f"model.{key}", dump["model"][key]))
    own = {k: v for k, v in dump["train"]["stages"][index].items() if k not in FREE_STAGE}
    expected.update(_leaves(f"train.stages[{index}]", own))
    expected.update({"train.seed": dump["train"]["seed"], "train.precision": dump["train"]["precision"],
                     "train.sync_batchnorm": True, "device.type": "cpu"})
    parts = stage_fingerprint(recipe, stage, {}, device_type="cpu").parts
    got = {p: v for p, v in parts.items() if not p.startswith(("plugins.", "fingerprint.", "data.digest"))}
    assert got == expected
    # and each of them moves the digest: one value changed at a time
    base = stage_fingerprint(recipe, stage, {}, device_type="cpu").digest
    for path, value in (("train.seed", 7), (f"train.stages[{index}].optimizer.poly_power", 2.5),
                        (f"train.stages[{index}].iterations", 17)):
        other = _recipe(tmp_path, overrides=["train.stages[2].camera_lr=0.5", "train.sync_batchnorm=true",
                                             f"{path}={value}"])
        assert stage_fingerprint(other, stage, {}, device_type="cpu").digest != base, path


def test_geometry_changes_by_hand():
    """What eval / predict / export compare with a checkpoint's recorded recipe: per stage, the model
    parts its fingerprint covers and the data geometry; start-weight paths and free keys left out."""
    from pyfu_registry import load_recipe
    from pyfu_registry.train.fingerprint import ABSENT, geometry_changes, model_geometry

    demo = Path(__file__).resolve().parent.parent / "recipes" / "demo_cpu.yaml"
    recorded = load_recipe(demo).model_dump(mode="json")
    assert geometry_changes(recorded, load_recipe(demo), "fusion") == []
    taller = load_recipe(demo, ["data.range_image.height=64"])
    assert geometry_changes(recorded, taller, "lidar") == [("data.range_image.height", 32, 64)]
    wider = load_recipe(demo, ["model.fusion.channels=24"])
    assert geometry_changes(recorded, wider, "lidar") == geometry_changes(recorded, wider, "camera") == []
    [(path, old, new)] = geometry_changes(recorded, wider, "fusion")
    assert path == "model.fusion.channels" and new == 24 and old != 24
    ignored = load_recipe(demo, ["model.guard=always", "model.lidar_backbone.checkpoint=/elsewhere.pt"])
    assert geometry_changes(recorded, ignored, "fusion") == []
    lidar = model_geometry(recorded, "lidar")
    assert "model.num_classes" in lidar and "data.overlap.top" in lidar and "data.camera_image.height" in lidar
    assert not any(p.startswith(("model.camera_backbone", "model.fusion")) for p in lidar)
    assert any(p.startswith("model.camera_backbone") for p in model_geometry(recorded, "camera"))
    without_camera = {**recorded, "data": {k: v for k, v in recorded["data"].items() if k != "camera_image"}}
    changes = geometry_changes(without_camera, load_recipe(demo), "lidar")
    assert ("data.camera_image.height", ABSENT, 96) in changes and ("data.camera_image.width", ABSENT, 320) in changes
    assert model_geometry({}, "fusion") == {"data.range_image": None, "data.camera_image": None, "data.overlap": None}
