"""The assembler's loading of the local weights a recipe names, by hand: a backbone's own
checkpoint (any layout: its keys, or a stage checkpoint's under a prefix), the whole model's
(strictly: a partial file is refused before anything is touched), the log line that names
each, and the registry a model is built from."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch

from pyfu_registry.errors import PluginError, RecipeError
from pyfu_registry.graph.assemble import build_model
from pyfu_registry.recipe.loader import load_recipe
from pyfu_registry.registry import Registry

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def _recipe(*sets: str):
    return load_recipe(RECIPES / "demo_cpu.yaml", list(sets))


def _same(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_a_backbone_checkpoint_of_its_own_keys_is_loaded_and_logged(tmp_path: Path, caplog) -> None:
    torch.manual_seed(1)
    source = build_model(_recipe())
    torch.save(source.lidar_backbone.state_dict(), tmp_path / "lidar.pt")
    torch.save({"model": source.camera_backbone.state_dict()}, tmp_path / "camera.pt")
    torch.manual_seed(2)
    with caplog.at_level(logging.INFO, logger="pyfu_registry.graph.assemble"):
        model = build_model(_recipe(f"model.lidar_backbone.checkpoint={tmp_path / 'lidar.pt'}",
                                    f"model.camera_backbone.checkpoint={tmp_path / 'camera.pt'}"))
    assert _same(model.lidar_backbone, source.lidar_backbone) and _same(model.camera_backbone, source.camera_backbone)
    assert not _same(model.fusion_network, source.fusion_network)  # nothing named for it: its own start
    messages = [r.getMessage() for r in caplog.records]
    assert messages[0].startswith(f"loaded lidar backbone weights from {tmp_path / 'lidar.pt'}\n")
    assert messages[1].startswith(f"loaded camera backbone weights from {tmp_path / 'camera.pt'}\n")
    assert all(m.split("\n", 1)[1] not in ("", "None") for m in messages[:2])  # the load report follows


def test_a_stage_checkpoint_given_as_a_backbones_is_read_under_its_prefix(tmp_path: Path) -> None:
    torch.manual_seed(1)
    source = build_model(_recipe())
    torch.save({"model": source.state_dict()}, tmp_path / "stage.pt")  # lidar_backbone.* and the rest
    torch.manual_seed(2)
    model = build_model(_recipe(f"model.lidar_backbone.checkpoint={tmp_path / 'stage.pt'}"))
    assert _same(model.lidar_backbone, source.lidar_backbone)


def test_the_whole_models_checkpoint_is_loaded_strictly(tmp_path: Path, caplog) -> None:
    torch.manual_seed(1)
    source = build_model(_recipe())
    torch.save({"model": source.state_dict()}, tmp_path / "model.pt")
    torch.manual_seed(2)
    with caplog.at_level(logging.INFO, logger="pyfu_registry.graph.assemble"):
        model = build_model(_recipe(f"model.checkpoint={tmp_path / 'model.pt'}"))
    assert _same(model, source)
    assert caplog.records[-1].getMessage().startswith(f"loaded model weights from {tmp_path / 'model.pt'}\n")
    partial = {k: v for k, v in source.state_dict().items() if not k.startswith("fusion_network.classifier")}
    torch.save({"model": partial}, tmp_path / "partial.pt")
    with pytest.raises(PluginError, match=r"do not fit PyFuModel strictly"):
        build_model(_recipe(f"model.checkpoint={tmp_path / 'partial.pt'}"))
    lidar_only = {f"lidar_backbone.{k}": v for k, v in source.lidar_backbone.state_dict().items()}
    torch.save(lidar_only, tmp_path / "lidar_only.pt")  # auto would find these under no prefix; strict pyfu keys not
    with pytest.raises(PluginError, match="strictly"):
        build_model(_recipe(f"model.checkpoint={tmp_path / 'lidar_only.pt'}"))
    nested = {f"net.{k}": v for k, v in source.state_dict().items()}  # a backbone's lookup would find it under net.
    torch.save(nested, tmp_path / "nested.pt")
    with pytest.raises(PluginError, match="strictly"):
        build_model(_recipe(f"model.checkpoint={tmp_path / 'nested.pt'}"))


def test_a_model_is_built_from_the_registry_it_is_given() -> None:
    with pytest.raises(RecipeError, match="no lidar_backbone named 'small_rv'"):
        build_model(_recipe(), Registry(frozenset()))


def test_each_plugin_module_is_guarded_under_its_name_input_and_reference() -> None:
    from pyfu_registry.graph.guard import guards

    model = build_model(_recipe("model.guard=always"))
    found = {(g.kind, g.plugin, g.path, g.input_name, g.reference, g.mode) for g in guards(model)}
    crop = (20, 118)
    assert found == {
        ("lidar_backbone", "pyfu-registry:small_rv", "model.lidar_backbone", "range image", None, "always"),
        ("camera_backbone", "pyfu-registry:small_camera", "model.camera_backbone", "camera image", None, "always"),
        ("head", "pyfu-registry:pyramid_fusion", "model.head", "crop", crop, "always"),
        *{("fusion_block", "pyfu-registry:brb_bb", f"model.fusion.levels[{k}].block", "crop", crop, "always")
          for k in range(3)},
        ("fusion_block", "pyfu-registry:brb_bb", "model.late_fusion.block", "crop", crop, "always")}


def test_the_recipes_sampling_strides_and_neck_resampling_reach_the_modules() -> None:
    model = build_model(_recipe("model.fusion_module.sampling=nearest", "model.fusion.neck.resample=bilinear"))
    pfb = model.fusion_network.pfb  # both not the defaults
    assert {m.sampling for m in pfb.fusion_modules} == {"nearest"} and pfb.neck.resample == "bilinear"
    level0, level1 = pfb.fusion_modules[0], pfb.fusion_modules[1]
    assert (level0.primary_stride, level0.secondary_stride, level0.grid_stride) == ((2, 8), (4, 4), (1, 1))
    assert (level1.primary_stride, level1.secondary_stride, level1.grid_stride) == ((4, 16), (8, 8), (2, 8))
    decoders, pyramid = model.fusion_network.late_fusion
    assert (decoders.primary_stride, decoders.secondary_stride, decoders.secondary_is_camera) == ((2, 8), (4, 4), True)
    assert (pyramid.primary_stride, pyramid.secondary_stride, pyramid.secondary_is_camera) == (None, None, False)
    plain = build_model(_recipe("model.fusion.neck.laterals=false", "model.fusion.channels=24",
                                "model.fusion.neck.resample=bilinear"))
    assert type(plain.fusion_network.pfb.neck).__name__ == "TwoWayAggregation"
    assert plain.fusion_network.pfb.neck.resample == "bilinear"


def test_a_build_that_returns_no_module_is_refused_naming_the_plugin() -> None:
    from types import SimpleNamespace

    from pyfu_registry.graph.assemble import _build
    from pyfu_registry.specs import FeatureSpec

    plugin = SimpleNamespace(build=lambda params, input_spec: [torch.nn.Identity()])
    resolved = SimpleNamespace(info=SimpleNamespace(plugin=plugin, qualified_name="acme:listed", kind="fusion_block"),
                               params=None, where="model.fusion.levels[0].block")
    plan = SimpleNamespace(recipe=SimpleNamespace(model=SimpleNamespace(guard="first")))
    with pytest.raises(PluginError) as refused:
        _build(plan, resolved, None, FeatureSpec(4), "crop")
    assert str(refused.value) == ("acme:listed (model.fusion.levels[0].block): build() returned list, not a "
                                  "torch.nn.Module")


def test_a_camera_backbone_without_fusion_builds_no_fusion_network() -> None:
    """late_fusion: null means none, also beside a camera backbone (a recipe that pretrains the
    camera alone); before, an unasked-for IRB late-fusion module was planned and built."""
    model = build_model(_recipe("model.fusion=null", "model.head=null", "model.late_fusion=null",
                                "train.stages=[{name: lidar, iterations: 1}, {name: camera, iterations: 1}]"))
    assert model.camera_backbone is not None and model.fusion_network is None and model.variant == "lidar_only"
    late = build_model(_recipe("model.fusion=null", "model.head=null",
                               "train.stages=[{name: lidar, iterations: 1}, {name: camera, iterations: 1}]"))
    assert late.variant == "late_fusion" and len(late.fusion_network.late_fusion) == 1  # the recipe's own
    assert build_model(_recipe()).variant == "pfb_pfh" and build_model(_recipe()).fusion_network.pfb.neck.resample == "nearest"
