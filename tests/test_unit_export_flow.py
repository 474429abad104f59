"""``export_onnx``'s flow on the tiny recipe with a stand-in exporter and onnxruntime (the real
exports are tests/test_export_onnx.py, tens of seconds each): the phases it reports, what the
exporter and the check are given, the file written whole or not at all, the log, the report, the
tolerance, which error kind comes out and with the log named, and how a failure is traced to the
plugin at fault (or to the core modules)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from pyfu_registry import export
from pyfu_registry.errors import DataError, PluginError, PyfuError
from pyfu_registry.export import EXPORT_PHASES, ExportError, ExportGraph, TensorInfo, example_inputs, export_onnx
from pyfu_registry.exportable import NotExportable
from pyfu_registry.graph import validate_recipe
from pyfu_registry.graph.assemble import assemble
from pyfu_registry.graph.guard import ContractBroken
from pyfu_registry.recipe.loader import load_recipe

from train_fixtures import tiny_recipe_data, write_recipe


@pytest.fixture(scope="module")
def recipe(tmp_path_factory):
    folder = tmp_path_factory.mktemp("export_flow")
    return load_recipe(write_recipe(folder / "tiny.yaml", tiny_recipe_data(folder / "root", folder / "out")))


class _Program:
    def __init__(self, opset: int = 17) -> None:
        self.model = SimpleNamespace(opset_imports={"": opset, "custom": 1})
        self.saved: list = []

    def save(self, path: str, external_data: bool) -> None:
        Path(path).write_bytes(b"onnx bytes")
        self.saved.append((Path(path), external_data))


class _Exporter:
    """Stand-ins for the exporter and the onnxruntime check, recording what they are given."""

    def __init__(self, monkeypatch, diff: float = 1e-6, export_error: Exception | None = None,
                 check_error: Exception | None = None) -> None:
        self.diff, self.export_error, self.check_error = diff, export_error, check_error
        self.exported, self.checked, self.program = [], [], _Program()
        self.runtime = SimpleNamespace(__version__="9.9")
        monkeypatch.setattr(export, "_import_onnxruntime", lambda: self.runtime)
        monkeypatch.setattr(export, "_torch_onnx_export", self.export)
        monkeypatch.setattr(export, "max_abs_difference", self.check)

    def export(self, module, args, input_names, output_names, opset, optimize):
        self.exported.append(SimpleNamespace(module=module, args=args, input_names=input_names,
                                             output_names=output_names, opset=opset, optimize=optimize))
        if self.export_error is not None:
            raise self.export_error
        return self.program

    def check(self, runtime, file, graph, inputs):
        self.checked.append(SimpleNamespace(runtime=runtime, file=Path(file), graph=graph, inputs=inputs,
                                            content=Path(file).read_bytes()))
        if self.check_error is not None:
            raise self.check_error
        return self.diff


@pytest.mark.parametrize("use_camera", [True, False], ids=["fused", "lidar only"])
def test_an_export_reports_each_phase_exports_at_the_batch_checks_at_the_next_and_writes_the_file(
        recipe, tmp_path, monkeypatch, use_camera) -> None:
    fake = _Exporter(monkeypatch, diff=2e-5)
    phases: list[str] = []
    target = tmp_path / "model.onnx"
    report = export_onnx(recipe, target, use_camera=use_camera, batch=2, opset=19, optimize=False,
                         progress=phases.append)
    assert phases == [EXPORT_PHASES[0], *EXPORT_PHASES[2:]]
    names = ("range_image", "camera_image", "mapping") if use_camera else ("range_image",)
    outputs = ("logits", "lidar_logits", "camera_logits") if use_camera else ("lidar_logits",)
    plan = validate_recipe(recipe)
    (call,) = fake.exported
    assert isinstance(call.module, ExportGraph) and call.module.use_camera is use_camera and not call.module.training
    assert call.input_names == list(names) and tuple(call.output_names) == outputs
    assert (call.opset, call.optimize) == (19, False)
    for given, want in zip(call.args, example_inputs(plan, names, 2).values(), strict=True):
        assert torch.equal(given, want)
    (check,) = fake.checked
    assert check.runtime is fake.runtime and check.graph is call.module and check.content == b"onnx bytes"
    assert check.file.parent == tmp_path and check.file != target  # checked under its temporary name
    assert list(check.inputs) == list(names)
    for given, want in zip(check.inputs.values(), example_inputs(plan, names, 3, seed=1).values(), strict=True):
        assert torch.equal(given, want)
    assert fake.program.saved == [(check.file, False)]
    assert target.read_bytes() == b"onnx bytes" and sorted(p.name for p in tmp_path.iterdir()) == ["model.onnx", "model.onnx.log"]
    log = (tmp_path / "model.onnx.log").read_text()
    assert log.startswith(f"pyfu export {target}: torch {torch.__version__}, onnxruntime 9.9\n")
    assert report.file == str(target) and report.max_abs_diff == 2e-5 and report.opset == 17
    assert report.weights == "random" and report.check_batch == 3
    assert report.inputs[0] == TensorInfo("range_image", ("batch", 5, 16, 128), "float32")
    assert [o.name for o in report.outputs] == list(outputs)
    assert report.outputs[-1].shape == (("batch", 20, 32, 96) if use_camera else ("batch", 20, 16, 128))
    again = export_onnx(recipe, target, use_camera=use_camera, check_batch=5)
    assert again.check_batch == 5 and fake.exported[-1].args[0].shape[0] == 1 and fake.exported[-1].opset is None
    assert fake.exported[-1].optimize is True


@pytest.mark.parametrize("diff", [0.5, float("nan")])
def test_a_difference_over_the_tolerance_writes_nothing_and_names_the_log(recipe, tmp_path, monkeypatch, diff) -> None:
    _Exporter(monkeypatch, diff=diff)
    target = tmp_path / "m.onnx"
    target.write_bytes(b"the earlier export")
    with pytest.raises(ExportError) as refused:
        export_onnx(recipe, target, use_camera=False, tolerance=0.1)
    assert str(refused.value) == (f"onnxruntime and torch differ by up to {diff:.3g} on m.onnx (tolerance 0.1); the file "
                                  f"was not written\n  the exporter's log: {tmp_path / 'm.onnx.log'}")
    assert target.read_bytes() == b"the earlier export"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx", "m.onnx.log"]


def test_a_difference_at_the_tolerance_is_accepted(recipe, tmp_path, monkeypatch) -> None:
    _Exporter(monkeypatch, diff=0.1)
    assert export_onnx(recipe, tmp_path / "m.onnx", use_camera=False, tolerance=0.1).max_abs_diff == 0.1


PyfuErrorKinds = (ContractBroken, PluginError, ExportError)


@pytest.mark.parametrize("error, kind", [
    (ContractBroken("head returned 3 channels"), ContractBroken),
    (PluginError("plugin 'x' broke"), PluginError),
    (ExportError("m.onnx has 1 outputs, torch gives 2"), ExportError),
    (DataError("some other kind of fault"), ExportError),
])
def test_a_named_failure_of_the_check_keeps_its_kind_and_gets_the_log(recipe, tmp_path, monkeypatch, error, kind) -> None:
    _Exporter(monkeypatch, check_error=error)
    with pytest.raises(PyfuErrorKinds) as failed:
        export_onnx(recipe, tmp_path / "m.onnx", use_camera=False)
    assert type(failed.value) is kind
    assert str(failed.value) == f"{error}\n  the exporter's log: {tmp_path / 'm.onnx.log'}"
    assert not (tmp_path / "m.onnx").exists()


class _Checking:
    """``check_module`` stand-in on an assembled model that ``load_model`` returns: records each
    module it is given (by path) with the inputs' batch sizes; the module at ``failing`` is not
    exportable (or, with ``other_error``, fails for another reason), so does the one at ``other``."""

    def __init__(self, monkeypatch, recipe, runtime, *, spare: bool = False) -> None:
        self.plan = plan = validate_recipe(recipe)
        self.model = model = assemble(plan)
        self.runtime, self.seen = runtime, []
        self.failing = self.other = None
        self.other_error = False
        monkeypatch.setattr(export, "load_model", lambda *a, **k: (plan, model.eval(), "random"))
        self.order = [path for path, _ in export.plugin_modules(plan, model)]
        if spare:  # a module no forward calls, searched first
            model.add_module("spare", torch.nn.Identity())
            real = export.plugin_modules(plan, model)
            monkeypatch.setattr(export, "plugin_modules", lambda p, m: [("spare", plan.lidar), *real])
            self.order.insert(0, "spare")
        self.modules = {path: model.get_submodule(path) for path in self.order}
        monkeypatch.setattr(export, "check_module", self.check)

    def fail(self, failing: str | None, other_error: bool = False, other: str | None = None) -> _Checking:
        self.failing, self.other_error, self.other = failing, other_error, other
        return self

    @staticmethod
    def _batch(args) -> int:
        first = args[0]
        return (first[0] if isinstance(first, (list, tuple)) else first).shape[0]  # a head takes a list

    def check(self, module, args, check_args, runtime) -> float:
        assert runtime is self.runtime  # the export's onnxruntime, not another
        self.seen.append((module, self._batch(args), self._batch(check_args)))
        if module is self.modules.get(self.other):
            raise ValueError("this one fails alone for another reason")
        if module is self.modules.get(self.failing):
            if self.other_error:
                raise ValueError("its forward fails alone")
            raise NotExportable("export", "aten.cummax has no ONNX")
        return 0.0

    def checked_paths(self) -> list[str]:
        return [next(p for p, m in self.modules.items() if m is module) for module, _, _ in self.seen]


def test_an_exporter_failure_is_traced_to_the_plugin_module_that_cannot_be_exported(recipe, tmp_path, monkeypatch) -> None:
    fake = _Exporter(monkeypatch, export_error=RuntimeError("deep inside the exporter"))
    checking = _Checking(monkeypatch, recipe, fake.runtime).fail("fusion_network.head")
    with pytest.raises(PluginError) as failed:
        export_onnx(recipe, tmp_path / "m.onnx")
    head = checking.plan.head
    assert str(failed.value) == (
        f"head plugin {head.info.qualified_name!r} ({head.where}) cannot be exported to ONNX: export: aten.cummax has no "
        f"ONNX (`pyfu check-plugin {head.info.qualified_name}` runs the same export check)\n"
        f"  the exporter's log: {tmp_path / 'm.onnx.log'}")
    order = checking.order
    assert checking.checked_paths() == order[:order.index("fusion_network.head") + 1]
    assert all((two, three) == (2, 3) for _, two, three in checking.seen)


def test_a_failure_no_plugin_explains_is_the_core_modules_and_a_lidar_export_checks_the_lidar_alone(
        recipe, tmp_path, monkeypatch) -> None:
    fake = _Exporter(monkeypatch, check_error=RuntimeError("[ONNXRuntimeError] : 2 : INVALID_ARGUMENT : Got 2 Expected 1"))
    checking = _Checking(monkeypatch, recipe, fake.runtime).fail("lidar_backbone", other_error=True)
    with pytest.raises(ExportError) as failed:
        export_onnx(recipe, tmp_path / "m.onnx", use_camera=False)
    assert str(failed.value).startswith(
        "the PyFu model cannot be exported to ONNX (every plugin module exports alone; the failure is in the core "
        "modules around them): ")
    assert "INVALID_ARGUMENT" in str(failed.value) and fake.checked
    assert [module for module, _, _ in checking.seen] == [checking.model.lidar_backbone]  # without the camera only the lidar ran


def test_the_exporter_is_torchs_dynamo_exporter_with_a_dynamic_batch(monkeypatch) -> None:
    captured: dict = {}

    def fake_export(module, args, **options):
        captured.update(options, module=module, args=args, grad=torch.is_grad_enabled())
        return "program"

    monkeypatch.setattr(torch.onnx, "export", fake_export)
    module = torch.nn.Identity()
    args = (torch.zeros(2, 3), torch.zeros(2, 4))
    assert export._torch_onnx_export(module, args, ("a", "b"), ("y",), 18, True) == "program"
    assert captured["module"] is module and captured["args"] is args and captured["grad"] is False
    assert captured["dynamo"] is True and captured["input_names"] == ["a", "b"] and captured["output_names"] == ["y"]
    assert captured["opset_version"] == 18 and captured["optimize"] is True and captured["external_data"] is False
    assert captured["verbose"] is False
    shapes = captured["dynamic_shapes"]
    assert len(shapes) == 2 and all(list(s) == [0] for s in shapes)
    batch = shapes[0][0]
    assert batch is shapes[1][0] and batch.__name__ == "batch" and batch.min == 1


def test_random_weights_need_no_checkpoint_and_the_model_is_in_eval_mode(recipe) -> None:
    called: list = []
    plan, model, weights = export.load_model(recipe, None, on_load=lambda: called.append(1))
    assert weights == "random" and not model.training and called == []
    assert plan.lidar.info.name == "small_rv"


def test_the_search_goes_past_a_module_never_called_and_one_that_fails_alone_for_another_reason(
        recipe, tmp_path, monkeypatch) -> None:
    fake = _Exporter(monkeypatch, export_error=RuntimeError("deep inside the exporter"))
    checking = _Checking(monkeypatch, recipe, fake.runtime, spare=True).fail("fusion_network.head", other="camera_backbone")
    with pytest.raises(PluginError, match=f"^head plugin {checking.plan.head.info.qualified_name!r}"):
        export_onnx(recipe, tmp_path / "m.onnx")


def test_an_output_without_elements_differs_by_nothing(tmp_path) -> None:
    import numpy as np

    class Empty(torch.nn.Module):
        def forward(self, x):
            return (x[:, :0], x)

    class Runtime:
        def SessionOptions(self):  # noqa: N802 - onnxruntime's name
            return SimpleNamespace()

        def InferenceSession(self, *args, **kwargs):  # noqa: N802
            return SimpleNamespace(run=lambda names, feeds: [np.zeros((2, 0), np.float32), np.ones((2, 3), np.float32)])

    assert export.max_abs_difference(Runtime(), tmp_path / "m.onnx", Empty(), {"x": torch.ones(2, 3)}) == 0.0


def test_a_checkpoint_without_the_fusion_network_is_refused_unless_only_the_lidar_is_wanted(trained_run) -> None:
    recipe, _, results = trained_run
    lidar = str(results[0].checkpoint)
    with pytest.raises(ExportError, match="no trained fusion network to export"):
        export.load_model(recipe, lidar)
    called: list = []
    plan, model, weights = export.load_model(recipe, lidar, need_fusion=False, on_load=lambda: called.append(1))
    assert weights == lidar and called == [1] and not model.training
    overlap = recipe.data.overlap
    moved = recipe.model_copy(update={"data": recipe.data.model_copy(update={"overlap": overlap.model_copy(
        update={"left": overlap.left + 2})})})  # the same weights fit, the geometry differs
    fused = str(results[-1].checkpoint)
    with pytest.raises(PyfuError, match="was trained with another model or data geometry"):
        export.load_model(moved, fused)
    assert export.load_model(moved, fused, accept_recipe_change=True)[2] == fused


def test_an_export_hands_its_checkpoint_registry_and_choices_to_the_loader(recipe, tmp_path, monkeypatch) -> None:
    _Exporter(monkeypatch)
    real = export.load_model
    seen: list = []

    def loader(recipe_, checkpoint, registry, need_fusion, accept_recipe_change, on_load):
        seen.append((checkpoint, registry, need_fusion, accept_recipe_change))
        on_load()
        return real(recipe_, None)

    monkeypatch.setattr(export, "load_model", loader)
    phases: list[str] = []
    registry = object()
    export_onnx(recipe, tmp_path / "a.onnx", checkpoint="trained.pt", use_camera=False, registry=registry,
                accept_recipe_change=True, progress=phases.append)
    export_onnx(recipe, tmp_path / "b.onnx", checkpoint="other.pt")
    assert seen == [("trained.pt", registry, False, True), ("other.pt", None, True, False)]
    assert phases == list(EXPORT_PHASES)  # loading the checkpoint is reported second


def test_a_file_that_cannot_be_written_is_named_as_the_onnx_file(recipe, tmp_path, monkeypatch) -> None:
    import errno

    fake = _Exporter(monkeypatch)

    def full(path, external_data):
        raise OSError(errno.ENOSPC, "No space left on device")

    fake.program.save = full
    with pytest.raises(ExportError) as failed:
        export_onnx(recipe, tmp_path / "m.onnx", use_camera=False)
    assert str(failed.value).startswith(f"cannot write ONNX file {tmp_path / 'm.onnx'}: ")
    assert not (tmp_path / "m.onnx").exists()


def test_an_exporter_failure_no_plugin_explains_names_the_exporters_own_words(recipe, tmp_path, monkeypatch) -> None:
    fake = _Exporter(monkeypatch, export_error=RuntimeError("deep inside the exporter"))
    _Checking(monkeypatch, recipe, fake.runtime)  # every plugin module exports alone
    with pytest.raises(ExportError) as failed:
        export_onnx(recipe, tmp_path / "m.onnx", use_camera=False)
    assert str(failed.value).startswith("the PyFu model cannot be exported to ONNX (every plugin module exports alone; "
                                        "the failure is in the core modules around them): ")
    assert "deep inside the exporter" in str(failed.value)
