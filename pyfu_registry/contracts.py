"""Each plugin kind's promise, written once.

Two functions per kind: the *static* promise (what its ``output_spec`` may declare for a given
input spec) and the *runtime* promise (what its module's forward must return, compared with
the declared spec: result structure, channels, ceil-rule sizes and hence strides). Static
validation, the conformance kit and the run-time guard all call these, so "a fusion block
keeps its grid" or "the head emits at the finest stride" is stated in one place.

A problem is a :class:`Breach`: the output port it concerns (``pyramid[0]``, ``final``,
``logits``, ``output``, ``features``; ``result`` for the type of the whole result) and a
message with the numbers.

Beyond shapes, every kind promises two things of each output tensor: its **dtype** is the
dtype of the input (under autocast: the autocast dtype, or float32 for the ops autocast
keeps in float32), and its values are **finite** whenever the input's are.
:class:`Expect` says which of those a caller checks.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Union

import torch

from .interfaces import BackboneFeatures
from .specs import (BackboneInput, BackboneSpec, FeatureSpec, FusionBlockInput, HeadInput, HeadSpec, Size,
                    implied_stride)

InputSpec = Union[BackboneInput, FusionBlockInput, HeadInput]
OutputSpec = Union[BackboneSpec, FeatureSpec, HeadSpec]
BACKBONE_KINDS = ("lidar_backbone", "camera_backbone")


@dataclass(frozen=True)
class Expect:
    """The value promises to check beside shapes: the allowed dtypes (None: unchecked) and
    whether every value must be finite (only meaningful for finite inputs)."""

    dtypes: tuple[torch.dtype, ...] | None = None
    finite: bool = False

    @classmethod
    def of(cls, inputs: Any, *, finite: bool = True) -> Expect:
        """What outputs computed from ``inputs`` (a tensor, or a list of them) promise here and
        now: the input's dtype, plus the autocast dtype and float32 inside an autocast region;
        finiteness only when every input value is finite (meta tensors have no values: no finiteness)."""
        tensors = [t for t in (inputs if isinstance(inputs, (list, tuple)) else [inputs])
                   if isinstance(t, torch.Tensor) and t.is_floating_point()]
        if not tensors:
            return cls()
        finite = finite and not any(t.is_meta for t in tensors)
        return cls(allowed_dtypes(tensors[0]), finite and all(bool(t.isfinite().all()) for t in tensors))

    def describe(self) -> str:
        return " or ".join(dtype_name(d) for d in self.dtypes or ())


def tensors_in(value: Any) -> list[torch.Tensor]:
    """Every tensor in a forward's arguments or result (tensors, tuples, lists, dicts, nested)."""
    if isinstance(value, torch.Tensor):
        return [value]
    if isinstance(value, Mapping):
        value = list(value.values())
    return [t for v in value for t in tensors_in(v)] if isinstance(value, (tuple, list)) else []


def dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def autocast_on(device: str) -> bool:
    """Whether autocast is on for ``device`` (a type autocast does not know, e.g. meta: off)."""
    try:
        return torch.is_autocast_enabled(device)
    except RuntimeError:
        return False


def allowed_dtypes(tensor: torch.Tensor) -> tuple[torch.dtype, ...]:
    """The dtypes an output computed from ``tensor`` may have (autocast state of its device)."""
    device = tensor.device.type
    if autocast_on(device):
        return tuple(dict.fromkeys((torch.get_autocast_dtype(device), torch.float32, tensor.dtype)))
    return (tensor.dtype,)


@dataclass(frozen=True)
class Breach:
    """One way a declared spec or a forward result breaks its kind's promise."""

    port: str
    message: str

    def __str__(self) -> str:
        return f"{self.port}: {self.message}"


# -- static side ------------------------------------------------------------------------
def backbone_spec_breaches(spec: object, input_spec: BackboneInput) -> list[Breach]:
    """A backbone declares a BackboneSpec with taps fine to coarse and ``num_classes`` logits."""
    if not isinstance(spec, BackboneSpec):
        return [Breach("result", f"a backbone's output_spec must return BackboneSpec, got {type(spec).__name__}")]
    breaches = [] if spec.pyramid else [Breach("pyramid", "declares no encoder taps")]
    for i, (fine, coarse) in enumerate(zip(spec.pyramid, spec.pyramid[1:])):
        if coarse.stride[0] < fine.stride[0] or coarse.stride[1] < fine.stride[1]:
            breaches.append(Breach(f"pyramid[{i + 1}]", f"stride {coarse.stride} is finer than pyramid[{i}] "
                                                        f"{fine.stride} (taps go fine to coarse)"))
    if spec.logits.channels != input_spec.num_classes:
        breaches.append(Breach("logits", f"declared {spec.logits.channels} channels for "
                                         f"num_classes={input_spec.num_classes}"))
    return breaches


def fusion_block_spec_breaches(spec: object, input_spec: FusionBlockInput) -> list[Breach]:
    """A fusion block keeps the grid and emits ``out_channels``."""
    expected = input_spec.expected_output()
    if spec == expected:
        return []
    return [Breach("output", f"declared {spec} for input {input_spec.features} → {input_spec.out_channels} channels; "
                             f"a fusion block keeps the grid and emits out_channels ({expected})")]


def head_spec_breaches(spec: object, input_spec: HeadInput) -> list[Breach]:
    """A head declares a HeadSpec whose features lie at the finest pyramid level's stride."""
    if not isinstance(spec, HeadSpec):
        return [Breach("result", f"a head's output_spec must return HeadSpec, got {type(spec).__name__}")]
    finest = input_spec.pyramid[0].stride
    if spec.features.stride != finest:
        return [Breach("features", f"declared stride {spec.features.stride}, the finest pyramid level has {finest}")]
    return []


STATIC_PROMISES: dict[str, Callable[[Any, Any], list[Breach]]] = {
    "lidar_backbone": backbone_spec_breaches,
    "camera_backbone": backbone_spec_breaches,
    "fusion_block": fusion_block_spec_breaches,
    "head": head_spec_breaches,
}


def spec_breaches(kind: str, spec: object, input_spec: InputSpec) -> list[Breach]:
    """How ``spec`` (what a plugin of ``kind`` declared for ``input_spec``) breaks the kind's promise."""
    return STATIC_PROMISES[kind](spec, input_spec)


# -- runtime side -----------------------------------------------------------------------
def declared_outputs(output_spec: OutputSpec) -> dict[str, FeatureSpec]:
    """Every promised output by name: ``pyramid[i]``, ``final``, ``logits``; ``output``; ``features``."""
    if isinstance(output_spec, BackboneSpec):
        named = {f"pyramid[{i}]": s for i, s in enumerate(output_spec.pyramid)}
        return {**named, "final": output_spec.final, "logits": output_spec.logits}
    if isinstance(output_spec, HeadSpec):
        return {"features": output_spec.features}
    if isinstance(output_spec, FeatureSpec):
        return {"output": output_spec}
    raise TypeError(f"output_spec returned {type(output_spec).__name__}, not a pyfu_registry.specs spec")


def named_outputs(kind: str, result: Any) -> dict[str, Any]:
    """The forward result split into the names of :func:`declared_outputs` (values unchecked).

    Any ``(pyramid, final, logits)`` triple is read for a backbone, so that a plain tuple is
    one breach (of ``result``), not a breach of every output.
    """
    if kind in BACKBONE_KINDS:
        if not (isinstance(result, (tuple, list)) and len(result) == len(BackboneFeatures._fields)
                and isinstance(result[0], (tuple, list))):
            raise TypeError(f"forward returned {type(result).__name__}, not BackboneFeatures(pyramid, final, logits)")
        pyramid, final, logits = result
        return {**{f"pyramid[{i}]": t for i, t in enumerate(pyramid)}, "final": final, "logits": logits}
    return {"features" if kind == "head" else "output": result}


def _hw(size: Any) -> str:
    return "×".join(str(int(s)) for s in size)


def tensor_breaches(port: str, spec: FeatureSpec, tensor: Any, reference_hw: Size, context: str,
                    batch: int | None = None, expect: Expect = Expect()) -> list[Breach]:
    """How one output tensor differs from its declared spec over a reference grid of ``reference_hw``
    (and from the dtype and finiteness ``expect`` asks for)."""
    if not isinstance(tensor, torch.Tensor):
        return [Breach(port, f"expected a tensor, got {type(tensor).__name__}")]
    expected_hw = spec.size(reference_hw)
    if tensor.dim() != 4:
        return [Breach(port, f"declared {spec} → B×C×H×W, got a {tensor.dim()}-d tensor {tuple(tensor.shape)} "
                             f"for {context}")]
    breaches = []
    got_b, got_c, got_h, got_w = (int(s) for s in tensor.shape)
    if (got_c, got_h, got_w) != (spec.channels, *expected_hw):
        stride = "" if (got_h, got_w) == expected_hw else \
            f" (stride {implied_stride(reference_hw, (got_h, got_w))} instead of {spec.stride[0]}x{spec.stride[1]})"
        breaches.append(Breach(port, f"declared {spec} → {_hw(expected_hw)} for {context}, "
                                     f"got {got_c} channels {got_h}×{got_w}{stride}"))
    if batch is not None and got_b != batch:
        breaches.append(Breach(port, f"batch of {batch} in, batch of {got_b} out"))
    if not tensor.is_floating_point():
        breaches.append(Breach(port, f"expected a floating-point tensor, got {tensor.dtype}"))
        return breaches
    return breaches + value_breaches(port, tensor, expect)


def value_breaches(port: str, tensor: torch.Tensor, expect: Expect) -> list[Breach]:
    """The dtype and finiteness promises of one floating-point output."""
    breaches = []
    if expect.dtypes is not None and tensor.dtype not in expect.dtypes:
        where = " (the input's dtype)" if len(expect.dtypes) == 1 else " (the input's dtype under autocast)"
        breaches.append(Breach(port, f"dtype {dtype_name(tensor.dtype)}, expected {expect.describe()}{where}: "
                                     f"compute in the input's dtype, don't cast (no .double(), no float64 weights)"))
    if expect.finite:
        bad = int((~tensor.detach().isfinite()).sum())
        if bad:
            breaches.append(Breach(port, f"{bad} of {tensor.numel()} values are not finite (NaN or inf) for a "
                                         f"finite input"))
    return breaches


def backbone_output_breaches(spec: BackboneSpec, result: Any, reference_hw: Size, context: str,
                              batch: int | None = None, expect: Expect = Expect()) -> list[Breach]:
    """A backbone returns BackboneFeatures with the declared taps, ``final`` and ``logits``."""
    breaches = []
    if not isinstance(result, BackboneFeatures):
        breaches.append(Breach("result", f"forward returned {type(result).__name__}; return "
                                         f"pyfu_registry.interfaces.BackboneFeatures(pyramid, final, logits)"))
    try:
        outputs = named_outputs("lidar_backbone", result)
    except TypeError:
        return breaches
    taps_declared, taps_got = len(spec.pyramid), sum(n.startswith("pyramid") for n in outputs)
    if taps_declared != taps_got:
        breaches.append(Breach("pyramid", f"declared {taps_declared} taps, got {taps_got}"))
    elif isinstance(result, BackboneFeatures) and not isinstance(result.pyramid, tuple):
        breaches.append(Breach("pyramid", f"a tuple of tensors, got a {type(result.pyramid).__name__}"))
    return breaches + _declared_breaches(spec, outputs, reference_hw, context, batch, expect)


def fusion_block_output_breaches(spec: FeatureSpec, result: Any, reference_hw: Size, context: str,
                                 batch: int | None = None, expect: Expect = Expect()) -> list[Breach]:
    """A fusion block returns one tensor: the declared channels on its input's grid."""
    return _declared_breaches(spec, {"output": result}, reference_hw, context, batch, expect)


def head_output_breaches(spec: HeadSpec, result: Any, reference_hw: Size, context: str,
                         batch: int | None = None, expect: Expect = Expect()) -> list[Breach]:
    """A head returns one tensor: the declared feature channels at the finest level's size."""
    return _declared_breaches(spec, {"features": result}, reference_hw, context, batch, expect)


def _declared_breaches(spec: OutputSpec, outputs: dict[str, Any], reference_hw: Size, context: str,
                       batch: int | None, expect: Expect) -> list[Breach]:
    breaches = []
    for port, port_spec in declared_outputs(spec).items():
        if port in outputs:
            breaches += tensor_breaches(port, port_spec, outputs[port], reference_hw, context, batch, expect)
    return breaches


RUNTIME_PROMISES: dict[str, Callable[..., list[Breach]]] = {
    "lidar_backbone": backbone_output_breaches,
    "camera_backbone": backbone_output_breaches,
    "fusion_block": fusion_block_output_breaches,
    "head": head_output_breaches,
}


def output_breaches(kind: str, spec: OutputSpec, result: Any, reference_hw: Size, context: str,
                    batch: int | None = None, expect: Expect = Expect()) -> list[Breach]:
    """How a forward ``result`` of a plugin of ``kind`` breaks the ``spec`` it declared.

    Sizes follow the ceil rule over ``reference_hw`` (the input image for a backbone, the grid
    the input's strides are relative to for a fusion block or a head); ``context`` says in a
    message what that grid is (``input 33×67``); ``batch``, when given, is the input batch;
    ``expect`` adds the dtype and finiteness promises (:meth:`Expect.of` the input).
    """
    return RUNTIME_PROMISES[kind](spec, result, reference_hw, context, batch, expect)
