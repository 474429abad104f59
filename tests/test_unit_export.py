"""The export's parts that need no exporter, by hand on the demo recipes: the graph's names and
outputs with and without the camera, the example inputs, the plugin modules a failure is looked
for in, the report's records, the refusals before any work, and the onnxruntime comparison."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from pyfu_registry import export
from pyfu_registry.export import (ExportError, ExportGraph, ExportReport, TensorInfo, example_inputs, export_log,
                                  export_onnx, graph_names, max_abs_difference, plugin_modules)
from pyfu_registry.graph import validate_recipe
from pyfu_registry.graph.assemble import assemble
from pyfu_registry.recipe.loader import load_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


@pytest.fixture(scope="module")
def demo():
    plan = validate_recipe(load_recipe(RECIPES / "demo_cpu.yaml"))
    torch.manual_seed(0)
    return plan, assemble(plan, load_checkpoints=False).eval()


def test_graph_names_with_and_without_the_camera(demo) -> None:
    _, model = demo
    assert graph_names(model, True) == (("range_image", "camera_image", "mapping"),
                                        ("logits", "lidar_logits", "camera_logits"))
    assert graph_names(model, False) == (("range_image",), ("lidar_logits",))
    lidar_only = assemble(validate_recipe(load_recipe(RECIPES / "demo_lidar_only.yaml")), load_checkpoints=False)
    assert graph_names(lidar_only, True) == (("range_image",), ("lidar_logits",))


def test_example_inputs_have_the_recipes_sizes_and_a_mapping_with_valid_points(demo) -> None:
    plan, _ = demo
    inputs = example_inputs(plan, ("range_image", "camera_image", "mapping"), batch=3)
    assert list(inputs) == ["range_image", "camera_image", "mapping"]
    assert inputs["range_image"].shape == (3, 5, 32, 512) and inputs["camera_image"].shape == (3, 3, 96, 320)
    mapping = inputs["mapping"]
    assert mapping.shape == (3, 3, 20, 118) and set(mapping[:, 2].unique().tolist()) == {0.0, 1.0}
    assert 0.75 < float(mapping[:, 2].mean()) < 0.85
    absent = mapping[:, 2] == 0
    assert (mapping[:, 0][absent] == 0).all() and (mapping[:, :2].abs() <= 1).all()
    assert mapping[:, 0][~absent].std() > 0.3  # spread over [-1, 1]
    again = example_inputs(plan, ("mapping", "range_image"), batch=3)
    assert list(again) == ["mapping", "range_image"] and torch.equal(again["range_image"], inputs["range_image"])
    assert not torch.equal(example_inputs(plan, ("range_image",), 3, seed=1)["range_image"], inputs["range_image"])


def test_the_export_graph_returns_the_fused_lidar_and_camera_logits_or_the_lidars_alone(demo) -> None:
    plan, model = demo
    inputs = example_inputs(plan, ("range_image", "camera_image", "mapping"), batch=1)
    with torch.no_grad():
        full = ExportGraph(model, use_camera=True)(*inputs.values())
        lidar = ExportGraph(model, use_camera=False)(inputs["range_image"])
        want = model(*inputs.values())
    assert [tuple(t.shape) for t in full] == [(1, 20, 20, 118), (1, 20, 32, 512), (1, 20, 96, 320)]
    assert torch.equal(full[0], want.logits) and torch.equal(full[2], want.camera_logits)
    assert len(lidar) == 1 and torch.equal(lidar[0], want.lidar_logits)


def test_plugin_modules_name_every_module_a_plugin_built(demo) -> None:
    plan, model = demo
    found = plugin_modules(plan, model)
    assert [path for path, _ in found] == [
        "lidar_backbone", "camera_backbone", "fusion_network.head",
        *(f"fusion_network.pfb.fusion_modules.{k}.block" for k in range(3)),
        *(f"fusion_network.late_fusion.{k}.block" for k in range(2))]
    assert [p.info.name for _, p in found] == ["small_rv", "small_camera", "pyramid_fusion", *["brb_bb"] * 5]
    for path, _ in found:
        model.get_submodule(path)  # each path exists in the model
    lidar_plan = validate_recipe(load_recipe(RECIPES / "demo_lidar_only.yaml"))
    lidar_model = assemble(lidar_plan, load_checkpoints=False)
    assert [path for path, _ in plugin_modules(lidar_plan, lidar_model)] == ["lidar_backbone"]
    late_plan = validate_recipe(load_recipe(RECIPES / "demo_late_fusion.yaml"))
    late_model = assemble(late_plan, load_checkpoints=False)
    assert [path for path, _ in plugin_modules(late_plan, late_model)] == [
        "lidar_backbone", "camera_backbone", "fusion_network.late_fusion.0.block"]


def test_the_report_records_and_the_log_beside_the_file() -> None:
    info = TensorInfo("logits", ("batch", 20, 4, 6), "float32")
    assert info.to_payload() == {"name": "logits", "shape": ["batch", 20, 4, 6], "dtype": "float32"}
    report = ExportReport("m.onnx", (info,), (info,), 1e-6, 18, "random", 2)
    assert report.to_payload() == {"file": "m.onnx", "inputs": [info.to_payload()], "outputs": [info.to_payload()],
                                   "max_abs_diff": 1e-6, "opset": 18}
    assert export._tensor_infos(["a"], [torch.zeros(3, 2, dtype=torch.float16)]) == (TensorInfo("a", ("batch", 2), "float16"),)
    assert export_log(Path("/x/model.onnx")) == Path("/x/model.onnx.log")
    assert export._opset(SimpleNamespace(model=SimpleNamespace(opset_imports={"": 18, "pkg": 1}))) == 18
    assert export._opset(SimpleNamespace(model=SimpleNamespace(opset_imports={}))) == 0


@pytest.mark.parametrize("out, batch, message", [
    ("model.onnx", 0, "batch must be positive, got 0"),
    ("model.txt", 1, "output file {tmp}/model.txt must end in .onnx"),
    ("missing/model.onnx", 1, "output folder {tmp}/missing does not exist"),
])
def test_what_is_refused_before_any_work(tmp_path: Path, out, batch, message) -> None:
    recipe = load_recipe(RECIPES / "demo_cpu.yaml")
    with pytest.raises(ExportError) as refused:
        export_onnx(recipe, tmp_path / out, batch=batch)
    assert str(refused.value) == message.format(tmp=tmp_path)


def test_a_missing_extra_is_named_with_the_install_line(monkeypatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_onnxscript(name, *args, **kwargs):
        if name == "onnxscript":
            raise ImportError("no", name="onnxscript")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_onnxscript)
    with pytest.raises(ExportError) as refused:
        export._import_onnxruntime()
    assert str(refused.value).startswith("pyfu export needs the 'export' extra (onnx, onnxscript, onnxruntime; "
                                         "onnxscript is missing): install it with `bash scripts/setup.sh export`")


class FakeRuntime:
    """onnxruntime's surface max_abs_difference uses, answering with fixed outputs."""

    def __init__(self, outputs) -> None:
        self.outputs, self.seen = outputs, {}

    def SessionOptions(self):  # noqa: N802 - onnxruntime's name
        return SimpleNamespace()

    def InferenceSession(self, file, options, providers):  # noqa: N802
        self.seen.update(file=file, providers=providers, intra=options.intra_op_num_threads,
                         inter=options.inter_op_num_threads)
        return SimpleNamespace(run=lambda names, feeds: self.seen.update(feeds=feeds) or self.outputs)


def test_the_comparison_is_the_largest_difference_over_every_output(tmp_path: Path) -> None:
    class Two(torch.nn.Module):
        def forward(self, x):
            return (x * 2, x + 1)

    x = torch.ones(2, 3)
    runtime = FakeRuntime([np.full((2, 3), 2.0, np.float32), np.full((2, 3), 2.5, np.float32)])
    assert max_abs_difference(runtime, tmp_path / "m.onnx", Two(), {"x": x}) == 0.5
    assert runtime.seen["providers"] == ["CPUExecutionProvider"] and runtime.seen["file"] == str(tmp_path / "m.onnx")
    assert runtime.seen["intra"] == torch.get_num_threads() and runtime.seen["inter"] == 1
    assert np.array_equal(runtime.seen["feeds"]["x"], x.numpy())
    with pytest.raises(ExportError, match=r"^m.onnx has 1 outputs, torch gives 2$"):
        max_abs_difference(FakeRuntime([np.zeros((2, 3), np.float32)]), tmp_path / "m.onnx", Two(), {"x": x})
