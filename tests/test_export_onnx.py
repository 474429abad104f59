"""``pyfu export``: every demo recipe exports to ONNX at toy size and onnxruntime agrees with
torch; the batch dimension is dynamic; the lidar-only fallback; checkpoints; bad input is exit 2.

torch's exporter costs about a minute of CPU per full demo model (it grows with the number of
graph nodes, not with tensor sizes), so the default run exports demo_cpu (PFB + PFH, the
dynamic-batch check) and the lidar-only models; ``PYFU_EXPORT_ALL=1`` exports every recipe.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from torch import nn

from pyfu_registry.cli.main import main
from pyfu_registry.errors import PluginError
from pyfu_registry.export import (EXPORT_PHASES, FULL_INPUTS, FULL_OUTPUTS, ExportError, example_inputs, export_onnx,
                                  load_model)
from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import BackboneFeatures
from pyfu_registry.recipe import load_recipe
from pyfu_registry.registry import Registry, Source
from pyfu_plugins.backbones.small_rv import SmallRangeView
from train_fixtures import REPO

onnxruntime = pytest.importorskip("onnxruntime")

#: Toy sizes for the demo recipes (those of tests/train_fixtures.py).
TOY = ["data.range_image.height=16", "data.range_image.width=128", "data.camera_image.height=32",
       "data.camera_image.width=96", "data.overlap.top=0", "data.overlap.left=48", "data.overlap.height=10",
       "data.overlap.width=32"]
RECIPES = sorted(p.name for p in (REPO / "recipes").glob("*.yaml"))
TIMM_TOY = ["model.lidar_backbone.params.model=mobilenetv3_small_050"]


def _recipe(name: str, *extra: str):
    return load_recipe(REPO / "recipes" / name, [*TOY, *(TIMM_TOY if name == "demo_timm.yaml" else []), *extra])


def _set(overrides: list[str]) -> list[str]:
    return [arg for o in overrides for arg in ("--set", o)]


def _session(path: Path):
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


@pytest.fixture(scope="module")
def demo_export(tmp_path_factory):
    """demo_cpu exported once at batch 1 with random weights (seeded, so the test can rebuild them)."""
    out = tmp_path_factory.mktemp("export") / "demo.onnx"
    torch.manual_seed(0)
    return export_onnx(_recipe("demo_cpu.yaml"), out), out


@pytest.mark.slow
def test_demo_export_runs_at_another_batch_and_matches_torch(demo_export) -> None:
    report, out = demo_export
    assert report.max_abs_diff <= 1e-4 and report.opset >= 18 and report.weights == "random"
    assert [t.name for t in report.inputs] == list(FULL_INPUTS) and [t.name for t in report.outputs] == list(FULL_OUTPUTS)
    session = _session(out)
    assert [i.shape[0] for i in session.get_inputs()] == ["batch"] * 3
    torch.manual_seed(0)
    plan, model, _ = load_model(_recipe("demo_cpu.yaml"), None)
    inputs = example_inputs(plan, FULL_INPUTS, batch=2, seed=7)
    got = session.run(None, {k: v.numpy() for k, v in inputs.items()})
    with torch.no_grad():
        want = model(*inputs.values())
    for g, w in zip(got, want):
        assert g.shape == tuple(w.shape) and g.shape[0] == 2
        assert float((torch.from_numpy(g) - w).abs().max()) <= 1e-4


EXPORT_ALL = os.environ.get("PYFU_EXPORT_ALL") == "1"
#: Recipes exported in the default run besides demo_cpu (the fixture above): none, since
#: demo_lidar_only's network is demo_cpu's lidar backbone, which test_cli_no_camera_json exports.
DEFAULT_EXPORTS: set[str] = set()


@pytest.mark.parametrize("name", [
    n if EXPORT_ALL or n in DEFAULT_EXPORTS else pytest.param(n, marks=pytest.mark.skip(reason="PYFU_EXPORT_ALL=1"))
    for n in RECIPES if n != "demo_cpu.yaml"])
def test_every_demo_recipe_exports(name: str, tmp_path) -> None:
    recipe = _recipe(name)
    report = export_onnx(recipe, tmp_path / "model.onnx", optimize=False)
    assert report.max_abs_diff <= 1e-4, name
    lidar_only = recipe.model.camera_backbone is None
    assert [t.name for t in report.outputs] == (["lidar_logits"] if lidar_only else list(FULL_OUTPUTS))
    assert (tmp_path / "model.onnx").is_file() and not list(tmp_path.glob(".*tmp"))


@pytest.mark.slow
def test_cli_no_camera_json(tmp_path, capsys) -> None:
    out = tmp_path / "lidar.onnx"
    code = main(["export", str(REPO / "recipes" / "demo_cpu.yaml"), *_set(TOY), "--no-camera", "--out", str(out),
                 "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    payload = json.loads(captured.out)
    assert set(payload) == {"file", "inputs", "outputs", "max_abs_diff", "opset"}
    assert [t["name"] for t in payload["inputs"]] == ["range_image"]
    assert [t["name"] for t in payload["outputs"]] == ["lidar_logits"]
    assert payload["inputs"][0]["shape"] == ["batch", 5, 16, 128] and payload["max_abs_diff"] <= 1e-4
    assert "RANDOM weights" in captured.err and out.is_file()
    assert "pyfu export: [" not in captured.err  # progress lines only when stderr is a terminal


@pytest.mark.slow
def test_checkpoints_load_as_eval_loads_them(trained_run, tmp_path, capsys) -> None:  # noqa: F811
    recipe, _, results = trained_run
    lidar_ckpt = str(results[0].checkpoint)
    phases = []
    report = export_onnx(recipe, tmp_path / "lidar.onnx", checkpoint=lidar_ckpt, use_camera=False, optimize=False,
                         progress=phases.append)
    assert report.weights == lidar_ckpt and report.max_abs_diff <= 1e-4
    assert phases == list(EXPORT_PHASES)  # build, load, torch.export, write, onnxruntime check: in order
    with pytest.raises(ExportError, match="no trained fusion network"):
        export_onnx(recipe, tmp_path / "full.onnx", checkpoint=lidar_ckpt)
    out = tmp_path / "kept.onnx"
    out.write_text("an older export")
    argv = ["export", str(REPO / "recipes" / "demo_cpu.yaml"), *_set(TOY), "--checkpoint",
            str(tmp_path / "missing.pt"), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "missing.pt" in err and "does not exist" in err and "Traceback" not in err
    assert out.read_text() == "an older export"


class _CummaxNet(nn.Module):
    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.inner = inner

    def forward(self, x: torch.Tensor) -> BackboneFeatures:
        features = self.inner(x)
        return BackboneFeatures(features.pyramid, features.final, torch.cummax(features.logits, dim=1).values)


class CummaxRangeView(SmallRangeView):
    """A lidar backbone with an operation ONNX has no translation for."""

    name = "cummax_rv"

    def build(self, params, input_spec) -> nn.Module:
        return _CummaxNet(super().build(params, input_spec))


class _Module:
    @staticmethod
    @hookimpl
    def pyfu_plugins() -> list[type]:
        return [CummaxRangeView]


@pytest.mark.slow
def test_an_unexportable_plugin_is_named_with_its_operation(tmp_path) -> None:
    registry = Registry.discover()
    registry.register_module(_Module, Source("test = test", "test-dist", "1.0"))
    recipe = _recipe("demo_lidar_only.yaml", "model.lidar_backbone.name=cummax_rv")
    with pytest.raises(PluginError) as caught:
        export_onnx(recipe, tmp_path / "bad.onnx", optimize=False, registry=registry)
    message = str(caught.value)
    assert "cummax_rv" in message and "model.lidar_backbone" in message and "aten.cummax" in message
    assert f"the exporter's log: {tmp_path / 'bad.onnx.log'}" in message  # torch's own output went there
    assert [p.name for p in tmp_path.iterdir()] == ["bad.onnx.log"]  # no ONNX file, not even a temporary one
