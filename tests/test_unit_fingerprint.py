"""The stage fingerprint's parts by hand: the payload's keys, the diff of paths only one side has,
the digest's documented text form, the device type, which plugins each stage names, and the
stage index's bounds."""

from __future__ import annotations

import hashlib
from importlib.metadata import version
from pathlib import Path

import pytest
import torch

from pyfu_registry.data.digest import data_digest
from pyfu_registry.train import fingerprint
from pyfu_registry.train.fingerprint import ABSENT, VERSION, FingerprintError, StageFingerprint, format_diff, stage_fingerprint
from train_fixtures import tiny_recipe


def test_the_payload_names_its_version_stage_digest_and_parts() -> None:
    parts = {"a": 1}
    made = StageFingerprint("lidar", fingerprint._digest(parts), parts)
    assert made.to_payload() == {"version": VERSION, "stage": "lidar", "digest": made.digest, "parts": {"a": 1}}


def test_a_malformed_payload_is_named_with_what_is_missing() -> None:
    with pytest.raises(FingerprintError) as refused:
        StageFingerprint.from_payload({"digest": "x", "parts": {}})
    assert str(refused.value) == "malformed stage fingerprint: KeyError('stage')"


def test_the_diff_shows_a_path_one_side_lacks_as_absent_and_none_as_a_value() -> None:
    a = StageFingerprint("lidar", "a", {"x": 1, "y": 2, "n": None})
    b = StageFingerprint("lidar", "b", {"y": 3, "z": None})
    assert a.diff(b) == [("n", None, ABSENT), ("x", 1, ABSENT), ("y", 2, 3), ("z", ABSENT, None)]
    assert format_diff(a.diff(b)[2:]) == '  y: 2 → 3\n  z: "<absent>" → null'


def test_the_digest_hashes_the_sorted_compact_ascii_json_text() -> None:
    text = '{"a":"\\u00e9","b":[1,2]}'  # sorted keys, no spaces, non-ASCII escaped
    assert fingerprint._digest({"b": [1, 2], "a": "é"}) == hashlib.sha256(text.encode()).hexdigest()[:20]


def test_the_device_type_drops_the_index_and_resolves_auto(monkeypatch) -> None:
    assert fingerprint._device_type("cuda:1") == "cuda" and fingerprint._device_type("cpu") == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert fingerprint._device_type("auto") == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert fingerprint._device_type("auto") == "cuda"


def test_plugin_names_are_the_references_with_name_and_params_also_inside_lists() -> None:
    names = fingerprint._plugin_names
    assert names({"name": "lidar"}) == set() and names({"params": {}}) == set() and names([]) == set()
    model = {"lidar_backbone": {"name": "a", "params": {}},
             "fusion": {"levels": [{"block": {"name": "b", "params": {"x": 1}}}, {"block": {"name": "c", "params": {}}}]}}
    assert names(model) == {"a", "b", "c"}


def test_each_stage_names_the_plugins_of_its_own_model_parts_with_their_versions(tmp_path: Path) -> None:
    recipe = tiny_recipe(Path("/nonexistent/data"), tmp_path / "run")
    ours = version("pyfu-registry")
    lidar = {p: v for p, v in stage_fingerprint(recipe, "lidar", {}).parts.items() if p.startswith("plugins.")}
    fusion = {p: v for p, v in stage_fingerprint(recipe, "fusion", {}).parts.items() if p.startswith("plugins.")}
    assert lidar and set(lidar) < set(fusion)  # the lidar stage leaves the camera and fusion plugins out
    assert all(v == ours for v in fusion.values()) and all(p.startswith("plugins.pyfu-registry:") for p in fusion)


def test_the_data_digest_is_a_part(tmp_path: Path) -> None:
    root = tmp_path / "data"
    root.mkdir()
    (root / "stats.json").write_text("{}")
    parts = stage_fingerprint(tiny_recipe(root, tmp_path / "run"), "lidar", {}).parts
    assert parts["data.digest"] == data_digest(str(root)) and parts["data.digest"]


def test_a_stage_index_past_the_last_is_refused(tmp_path: Path) -> None:
    recipe = tiny_recipe(Path("/nonexistent/data"), tmp_path / "run")
    count = len(recipe.train.stages)
    assert stage_fingerprint(recipe, count - 1, {}).stage == recipe.train.stages[-1].name
    for stage in (count, -1, "nowhere"):
        with pytest.raises(FingerprintError, match="is not in the recipe's train.stages"):
            stage_fingerprint(recipe, stage, {})


def test_geometry_changes_tell_an_absent_path_from_a_none_value() -> None:
    from pyfu_registry import load_recipe
    from pyfu_registry.train.fingerprint import geometry_changes

    recipes = Path(__file__).resolve().parent.parent / "recipes"
    lidar_only = load_recipe(recipes / "demo_lidar_only.yaml")  # model.camera_backbone: None
    recorded = lidar_only.model_dump(mode="json")
    del recorded["model"]["camera_backbone"]
    recorded["model"]["retired"] = None  # a key this version no longer has
    assert geometry_changes(recorded, lidar_only, "fusion") == [("model.camera_backbone", ABSENT, None),
                                                                ("model.retired", None, ABSENT)]
