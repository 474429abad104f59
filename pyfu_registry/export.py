"""Export a recipe's model to ONNX with torch's own ``torch.export``-based exporter, then check
the file against torch eager with onnxruntime.

The whole model has inputs ``range_image`` (B x 5 x H x W), ``camera_image`` (B x 3 x Hc x Wc)
and ``mapping`` (B x 3 x crop; see :mod:`pyfu_registry.geometry.resample`) and outputs
``logits`` (fused, on the overlap crop), ``lidar_logits`` and ``camera_logits``; the lidar-only
fallback (``use_camera=False``, or a recipe without a camera) has ``range_image`` in and
``lidar_logits`` out. The batch dimension is dynamic; every other dimension is the recipe's.

The file is written to a temporary name beside the target, checked, then renamed: a failed
export or check leaves an existing file untouched. What the exporter prints goes to a log file
beside the target (``FILE.onnx.log``), never to the terminal. When the export or the check
fails, every plugin module is exported alone (dynamic batch, then onnxruntime at another
batch: :mod:`pyfu_registry.exportable`) so that the error names the plugin at fault and its
first useful error line. onnx, onnxscript and onnxruntime come from the ``export`` extra and
are imported only here.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .errors import PluginError, PyfuError
from .exportable import (
    NotExportable, batch_dynamic_shapes, captured_output, check_module, first_useful_line, with_batch,
)
from .graph.assemble import assemble
from .graph.guard import ContractBroken
from .graph.modules import PyFuModel
from .graph.validate import GraphPlan, ResolvedPlugin, validate_recipe
from .outputs import guarded_path, prepare_output_dir
from .recipe.schema import Recipe
from .registry import Registry

FULL_INPUTS = ("range_image", "camera_image", "mapping")
FULL_OUTPUTS = ("logits", "lidar_logits", "camera_logits")
LIDAR_INPUTS = ("range_image",)
LIDAR_OUTPUTS = ("lidar_logits",)

#: What :func:`export_onnx` reports as each phase starts (the second only with a checkpoint).
EXPORT_PHASES = ("build the model", "load the checkpoint", "torch.export and translation to ONNX",
                 "write the ONNX file", "onnxruntime check against torch")

#: Largest absolute difference between onnxruntime and torch eager the check accepts by default.
DEFAULT_TOLERANCE = 1e-4


class ExportError(PyfuError):
    """The model could not be exported, or the exported file disagrees with torch."""


@dataclass(frozen=True)
class TensorInfo:
    """One graph input or output: name, shape (``"batch"`` for the dynamic dimension), dtype."""

    name: str
    shape: tuple[int | str, ...]
    dtype: str

    def to_payload(self) -> dict[str, Any]:
        return {"name": self.name, "shape": list(self.shape), "dtype": self.dtype}


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote and how closely onnxruntime reproduced torch on a fresh input."""

    file: str
    inputs: tuple[TensorInfo, ...]
    outputs: tuple[TensorInfo, ...]
    max_abs_diff: float
    opset: int
    weights: str  # the checkpoint, or "random" (shape and deployment checks only)
    check_batch: int

    def to_payload(self) -> dict[str, Any]:
        """The ``--json`` record."""
        return {"file": self.file, "inputs": [t.to_payload() for t in self.inputs],
                "outputs": [t.to_payload() for t in self.outputs], "max_abs_diff": self.max_abs_diff,
                "opset": self.opset}


class ExportGraph(nn.Module):
    """The model as the ONNX graph sees it: positional tensors in, a tuple of tensors out."""

    def __init__(self, model: PyFuModel, use_camera: bool) -> None:
        super().__init__()
        self.model = model
        self.use_camera = use_camera

    def forward(self, range_image: torch.Tensor, camera_image: torch.Tensor | None = None,
                mapping: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        if not self.use_camera:
            return (self.model(range_image).lidar_logits,)
        out = self.model(range_image, camera_image, mapping)
        return (out.logits, out.lidar_logits, out.camera_logits)


def example_inputs(plan: GraphPlan, names: Sequence[str], batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random inputs of the recipe's sizes: normal images and a mapping with valid coordinates
    in ``[-1, 1]`` where about 80% of the crop's pixels have a point."""
    generator = torch.Generator().manual_seed(seed)
    graph_input = plan.graph_input
    tensors = {
        "range_image": torch.randn(batch, graph_input.range_channels, *graph_input.range_hw, generator=generator),
        "camera_image": torch.randn(batch, graph_input.camera_channels, *graph_input.camera_hw, generator=generator),
    }
    crop_hw = plan.crop.size
    present = (torch.rand(batch, 1, *crop_hw, generator=generator) < 0.8).float()
    coords = torch.rand(batch, 2, *crop_hw, generator=generator) * 2 - 1
    tensors["mapping"] = torch.cat([coords * present, present], dim=1)
    return {name: tensors[name] for name in names}


def load_model(recipe: Recipe, checkpoint: str | None, registry: Registry | None = None,
               need_fusion: bool = True, accept_recipe_change: bool = False,
               on_load: Callable[[], None] | None = None) -> tuple[GraphPlan, PyFuModel, str]:
    """The recipe's model in eval mode with ``checkpoint`` loaded as ``pyfu eval`` loads it, or
    random weights without one; the plan names the plugins, the label names the weights.
    ``on_load`` is called before the checkpoint is read (for progress lines)."""
    plan = validate_recipe(recipe, registry)
    if checkpoint is None:
        return plan, assemble(plan).eval(), "random"
    if on_load is not None:
        on_load()
    from .inference import load_trained_model  # the one loading path shared with eval and predict

    loaded = load_trained_model(recipe, checkpoint, torch.device("cpu"), model_factory=lambda _recipe: assemble(plan),
                                accept_recipe_change=accept_recipe_change)
    if need_fusion and loaded.model.fusion_network is not None and not loaded.fused_available:
        raise ExportError(f"checkpoint {checkpoint} holds only {', '.join(loaded.modules)} (stage "
                          f"{loaded.stage or '?'}): no trained fusion network to export; use --no-camera for the "
                          f"lidar-only model, or a fusion-stage checkpoint")
    return plan, loaded.model, str(checkpoint)


def graph_names(model: PyFuModel, use_camera: bool) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Input and output names of the exported graph (lidar-only when the camera is not used)."""
    if use_camera and model.camera_backbone is not None and model.fusion_network is not None:
        return FULL_INPUTS, FULL_OUTPUTS
    return LIDAR_INPUTS, LIDAR_OUTPUTS


def export_onnx(
    recipe: Recipe, out: str | Path, *, checkpoint: str | None = None, use_camera: bool = True, batch: int = 1,
    opset: int | None = None, optimize: bool = True, tolerance: float = DEFAULT_TOLERANCE,
    check_batch: int | None = None, registry: Registry | None = None, accept_recipe_change: bool = False,
    progress: Callable[[str], None] | None = None,
) -> ExportReport:
    """Export ``recipe``'s model to ``out`` (ONNX, dynamic batch), traced at ``batch``, and check
    it with onnxruntime at ``check_batch`` (default ``batch + 1``, so the dynamic batch is
    exercised); raises :class:`ExportError` when the largest difference exceeds ``tolerance``.
    ``progress`` is called with the name of each phase as it starts (:data:`EXPORT_PHASES`)."""
    say = progress or (lambda _name: None)
    if batch < 1:
        raise ExportError(f"batch must be positive, got {batch}")
    target = Path(out)
    if target.suffix != ".onnx":
        raise ExportError(f"output file {target} must end in .onnx")
    if not target.parent.is_dir():
        raise ExportError(f"output folder {target.parent} does not exist")
    prepare_output_dir(target.parent, "the export's folder (--out)")  # read-only or full: refused before minutes of work
    onnxruntime = _import_onnxruntime()
    say(EXPORT_PHASES[0])
    plan, model, weights = load_model(recipe, checkpoint, registry, need_fusion=use_camera,
                                      accept_recipe_change=accept_recipe_change, on_load=lambda: say(EXPORT_PHASES[1]))
    input_names, output_names = graph_names(model, use_camera)
    graph = ExportGraph(model, use_camera=len(input_names) > 1).eval()
    inputs = example_inputs(plan, input_names, batch)
    check_at = check_batch or batch + 1
    log = export_log(target)
    log.write_text(f"pyfu export {target}: torch {torch.__version__}, onnxruntime {onnxruntime.__version__}\n")
    try:
        with guarded_path(target, "ONNX file") as tmp, captured_output(log):  # tmp removed on any exit, SIGTERM too
            say(EXPORT_PHASES[2])
            program = _export_program(graph, plan, inputs, output_names, opset, optimize, onnxruntime)
            say(EXPORT_PHASES[3])
            program.save(str(tmp), external_data=False)
            say(EXPORT_PHASES[4])
            check_inputs = example_inputs(plan, input_names, check_at, seed=1)
            try:
                diff = max_abs_difference(onnxruntime, tmp, graph, check_inputs)
            except PyfuError:  # a guard's broken promise, or a clear export error: already named
                raise
            except Exception as error:  # noqa: BLE001 - onnxruntime refuses the file (a pinned batch size)
                raise _diagnose(graph, plan, tuple(inputs.values()), error, onnxruntime) from None
            if not diff <= tolerance:  # also refuses NaN
                raise ExportError(f"onnxruntime and torch differ by up to {diff:.3g} on {target.name} (tolerance "
                                  f"{tolerance:g}); the file was not written")
    except PyfuError as error:  # the same error, with the log named (a plain message for any other kind)
        kind = type(error) if type(error) in (PluginError, ExportError, ContractBroken) else ExportError
        raise kind(f"{error}\n  the exporter's log: {log}") from None
    return ExportReport(
        file=str(target), inputs=_tensor_infos(input_names, inputs.values()),
        outputs=_tensor_infos(output_names, _eager(graph, inputs)), max_abs_diff=diff,
        opset=_opset(program), weights=weights, check_batch=check_at,
    )


# --------------------------------------------------------------------------- the exporter


def _import_onnxruntime() -> Any:
    try:
        import onnx  # noqa: F401  (the exporter needs it)
        import onnxruntime
        import onnxscript  # noqa: F401
    except ImportError as error:
        raise ExportError(f"pyfu export needs the 'export' extra (onnx, onnxscript, onnxruntime; {error.name} is "
                          f"missing): install it with `bash scripts/setup.sh export` in the repository, or "
                          f"`{sys.executable} -m pip install -e '.[export]'`") from None
    return onnxruntime


def export_log(target: Path) -> Path:
    """Where the exporter's own output goes: ``FILE.onnx.log`` beside the file."""
    return target.with_name(target.name + ".log")


def _torch_onnx_export(module: nn.Module, args: tuple[torch.Tensor, ...], input_names: Sequence[str],
                       output_names: Sequence[str], opset: int | None, optimize: bool) -> Any:
    with torch.no_grad():
        return torch.onnx.export(
            module, args, dynamo=True, input_names=list(input_names), output_names=list(output_names),
            dynamic_shapes=batch_dynamic_shapes(args), opset_version=opset, optimize=optimize, verbose=False,
            external_data=False,
        )


def _export_program(graph: ExportGraph, plan: GraphPlan, inputs: dict[str, torch.Tensor],
                    output_names: Sequence[str], opset: int | None, optimize: bool, onnxruntime: Any) -> Any:
    """The ONNX program; a failure is diagnosed to the plugin (or core module) and operation."""
    args = tuple(inputs.values())
    try:
        return _torch_onnx_export(graph, args, list(inputs), output_names, opset, optimize)
    except Exception as error:  # noqa: BLE001 - the exporter raises many kinds; all become one clear message
        raise _diagnose(graph, plan, args, error, onnxruntime) from None


def plugin_modules(plan: GraphPlan, model: PyFuModel) -> list[tuple[str, ResolvedPlugin]]:
    """Module paths inside the model of every plugin-built module, with the plugin behind it."""
    found = [("lidar_backbone", plan.lidar)]
    if plan.camera is not None and model.camera_backbone is not None:
        found.append(("camera_backbone", plan.camera))
    if model.fusion_network is not None:
        if model.fusion_network.head is not None and plan.head is not None:
            found.append(("fusion_network.head", plan.head))
        found += [(f"fusion_network.pfb.fusion_modules.{k}.block", m.block) for k, m in enumerate(plan.levels)]
        found += [(f"fusion_network.late_fusion.{k}.block", m.block) for k, m in enumerate(plan.late)]
    return found


def _diagnose(graph: ExportGraph, plan: GraphPlan, args: tuple[torch.Tensor, ...], error: BaseException,
              onnxruntime: Any) -> PyfuError:
    """Check every plugin module alone on the inputs it saw (exported with a dynamic batch at
    batch 2, run by onnxruntime at batch 3), to name the one that fails and how."""
    model = graph.model
    candidates = [(path, plugin) for path, plugin in plugin_modules(plan, model)
                  if graph.use_camera or path == "lidar_backbone"]
    seen: dict[str, tuple[Any, ...]] = {}

    def recorder(path: str):
        def record(_module: nn.Module, module_args: tuple[Any, ...]) -> None:
            seen.setdefault(path, module_args)
        return record

    hooks = [model.get_submodule(path).register_forward_pre_hook(recorder(path)) for path, _ in candidates]
    try:
        with torch.no_grad():
            graph(*args)
    finally:
        for hook in hooks:
            hook.remove()
    for path, plugin in candidates:
        if path not in seen:
            continue
        module = model.get_submodule(path)
        try:
            check_module(module, with_batch(seen[path], 2), with_batch(seen[path], 3), onnxruntime)
        except NotExportable as failure:
            return PluginError(f"{plugin.info.kind} plugin {plugin.info.qualified_name!r} ({plugin.where}) cannot be "
                               f"exported to ONNX: {failure} (`pyfu check-plugin {plugin.info.qualified_name}` "
                               f"runs the same export check)")
        except Exception:  # noqa: BLE001 - the module alone fails otherwise: not this plugin's export
            continue
    return ExportError(f"the PyFu model cannot be exported to ONNX (every plugin module exports alone; the "
                       f"failure is in the core modules around them): {failing_operation(error)}")


def failing_operation(error: BaseException) -> str:
    """The one line that says why an export failed (:func:`pyfu_registry.exportable.first_useful_line`)."""
    return first_useful_line(error)


# --------------------------------------------------------------------------- the check


def _eager(graph: ExportGraph, inputs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
    with torch.no_grad():
        return graph(*inputs.values())


def max_abs_difference(onnxruntime: Any, file: Path, graph: ExportGraph, inputs: dict[str, torch.Tensor]) -> float:
    """Largest absolute difference over all outputs between onnxruntime (CPU) and torch eager."""
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    options.inter_op_num_threads = 1
    session = onnxruntime.InferenceSession(str(file), options, providers=["CPUExecutionProvider"])
    got = session.run(None, {name: tensor.numpy() for name, tensor in inputs.items()})
    want = _eager(graph, inputs)
    if len(got) != len(want):
        raise ExportError(f"{file.name} has {len(got)} outputs, torch gives {len(want)}")
    diffs = [float((torch.from_numpy(g) - w).abs().max()) if w.numel() else 0.0 for g, w in zip(got, want)]
    return max(diffs)


def _tensor_infos(names: Sequence[str], tensors: Any) -> tuple[TensorInfo, ...]:
    return tuple(TensorInfo(n, ("batch", *t.shape[1:]), str(t.dtype).removeprefix("torch."))
                 for n, t in zip(names, tensors))


def _opset(program: Any) -> int:
    """The default-domain opset of an exported program."""
    return int(program.model.opset_imports.get("", 0))
