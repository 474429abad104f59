"""The timm backbones: conformance for three model families through both plugins, the lidar's
horizontal-only rule, local weights, lazy import, and a recipe with both that trains."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch

from pyfu_registry.conformance import run_checks
from pyfu_registry.errors import PluginError, RecipeError, SpecError
from pyfu_registry.graph import validate_recipe
from pyfu_registry.recipe import load_recipe
from pyfu_registry.registry import get_registry
from pyfu_registry.specs import BackboneInput
from train_fixtures import CROP, REPO

timm = pytest.importorskip("timm")

SMALL = {"fpn_channels": 8, "head_channels": 8}
MODELS = ("resnet18", "mobilenetv3_small_050", "convnext_atto")


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("plugin", ["timm_camera", "timm_rv"])
def test_timm_models_pass_the_conformance_suite(plugin: str, model: str) -> None:
    report = run_checks(get_registry().lookup(plugin), {"model": model, **SMALL}, skip=["export"])  # slow for timm
    assert report.passed, str(report)


@pytest.mark.parametrize(("model", "changed"), [
    ("resnet18", ["conv1", "maxpool"]),
    ("mobilenetv3_small_050", ["conv_stem", "blocks.0.0.conv_dw"]),
    ("convnext_atto", ["stem_0"]),
])
def test_lidar_rule_makes_the_first_two_octaves_horizontal(model: str, changed: list[str]) -> None:
    from pyfu_plugins.backbones._timm_features import horizontal_only_plan

    info = get_registry().lookup("timm_rv")
    spec = info.plugin.output_spec(info.plugin.parse_params({"model": model}), BackboneInput(5, 4))
    assert [p.stride for p in spec.pyramid] == [(1, 4), (2, 8), (4, 16)]
    plan = dict(horizontal_only_plan(model, 5, (1, 2, 3) if model != "convnext_atto" else (0, 1, 2)))
    assert sorted(plan) == sorted(changed)
    assert all(stride[0] == 1 for stride in plan.values())


def test_camera_spec_follows_feature_info() -> None:
    info = get_registry().lookup("timm_camera")
    spec = info.plugin.output_spec(info.plugin.parse_params({"model": "resnet18", "head_channels": 8}),
                                   BackboneInput(3, 4))
    assert [(p.channels, p.stride) for p in spec.pyramid] == [(64, (4, 4)), (128, (8, 8)), (256, (16, 16))]
    assert (spec.final.channels, spec.final.stride) == (24, (4, 4))


def test_unknown_models_and_bad_parameters_are_refused_clearly() -> None:
    info = get_registry().lookup("timm_rv")
    with pytest.raises(SpecError, match="no model 'resnet17'.*resnet"):
        info.plugin.output_spec(info.plugin.parse_params({"model": "resnet17"}), BackboneInput(5, 4))
    with pytest.raises(SpecError, match="in_chans=3 but the input has 5 channels"):
        info.plugin.output_spec(info.plugin.parse_params({"model": "resnet18", "in_chans": 3}), BackboneInput(5, 4))
    with pytest.raises(SpecError, match="out_indices .* 5 feature_info entries"):
        info.plugin.output_spec(info.plugin.parse_params({"model": "resnet18", "out_indices": [2, 3, 7]}),
                                BackboneInput(5, 4))
    with pytest.raises(ValueError, match="not a URL"):
        info.plugin.parse_params({"model": "resnet18", "weights": "https://example.org/w.pth"})


def test_a_model_where_the_lidar_rule_cannot_apply_is_refused_at_validation() -> None:
    # A ViT's patch embedding reaches reduction 16 at once and needs its fixed input size.
    recipe = load_recipe(REPO / "recipes" / "demo_timm.yaml", [
        "model.lidar_backbone.params.model=vit_tiny_patch16_224", "model.lidar_backbone.params.out_indices=[0, 1, 2]"])
    with pytest.raises(RecipeError) as caught:
        validate_recipe(recipe)
    text = str(caught.value)
    assert "model.lidar_backbone" in text and "vit_tiny_patch16_224" in text


def test_local_weights_load_into_the_encoder_with_the_stem_adapted(tmp_path) -> None:
    from timm.models import adapt_input_conv

    source = timm.create_model("resnet18", pretrained=False)
    file = tmp_path / "resnet18.pth"
    torch.save(source.state_dict(), file)
    info = get_registry().lookup("timm_rv")
    params = info.plugin.parse_params({"model": "resnet18", "weights": str(file), **SMALL})
    net = info.plugin.build(params, BackboneInput(5, 4))
    assert torch.equal(net.encoder.layer2[0].conv1.weight, source.layer2[0].conv1.weight)
    assert torch.allclose(net.encoder.conv1.weight, adapt_input_conv(5, source.conv1.weight))
    with pytest.raises(PluginError, match="does not exist"):
        info.plugin.build(params.model_copy(update={"weights": str(tmp_path / "nope.pth")}), BackboneInput(5, 4))
    torch.save(timm.create_model("mobilenetv3_small_050").state_dict(), tmp_path / "other.pth")
    with pytest.raises(PluginError, match="does not fit timm model 'resnet18'"):
        info.plugin.build(params.model_copy(update={"weights": str(tmp_path / "other.pth")}), BackboneInput(5, 4))


@pytest.mark.slow
def test_listing_plugins_does_not_import_timm() -> None:
    code = ("import sys; from pyfu_registry.cli.main import main; main(['plugins', 'list']); "
            "main(['plugins', 'show', 'timm_rv']); print('timm' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "timm_camera" in out and "timm_rv" in out and out.strip().splitlines()[-1] == "False"


@pytest.mark.slow
def test_a_second_validation_reads_the_spec_from_the_disk_cache_without_timm(tmp_path) -> None:
    """The timm taps are derived once per machine (timm import + meta build) and cached on disk."""
    code = ("import sys; from pyfu_registry import load_recipe, validate_recipe; "
            f"plan = validate_recipe(load_recipe({str(REPO / 'recipes' / 'demo_timm.yaml')!r})); "
            "print(plan.lidar_spec, plan.camera_spec, 'timm' in sys.modules)")
    env = {**os.environ, "PYFU_CACHE_DIR": str(tmp_path / "cache")}

    def validate() -> list[str]:
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                              env=env).stdout.split()

    first, second = validate(), validate()
    assert first[-1] == "True" and second[-1] == "False"  # the second process never imported timm
    assert first[:-1] == second[:-1]  # the same specs
    cache = tmp_path / "cache" / "timm_specs.json"
    entries = json.loads(cache.read_text())
    assert len(entries) == 2 and all(json.loads(k)["timm"] == timm.__version__ for k in entries)
    # a damaged cache file: tests/test_spec_cache.py::test_off_switch_and_damaged_files


def test_demo_timm_recipe_trains_a_few_iterations(tiny_root, tmp_path) -> None:  # noqa: F811
    from pyfu_registry.train.engine import train

    stage = "{{name: {0}, batch_size: 2, iterations: 2, optimizer: {{name: adam, lr: 0.002}}}}"
    recipe = load_recipe(REPO / "recipes" / "demo_timm.yaml", [
        f"data.root={tiny_root}", "data.range_image.height=16", "data.range_image.width=128",
        "data.camera_image.height=32", "data.camera_image.width=96",
        *(f"data.overlap.{k}={v}" for k, v in CROP.items()),
        "model.lidar_backbone.params.model=mobilenetv3_small_050", "model.fusion.channels=8",
        "model.head.params.channels=8", f"train.out_dir={tmp_path / 'run'}", "train.progress=false",
        f"train.stages=[{', '.join(stage.format(s) for s in ('lidar', 'camera', 'fusion'))}]",
    ])
    results = train(recipe)
    assert [r.name for r in results] == ["lidar", "camera", "fusion"]
    assert all(r.complete and r.iterations == 2 for r in results)
    assert all(r.checkpoint.is_file() for r in results)
