"""The run-time guard: a plugin's module keeps the spec its static side declared, or the run stops.

The resolver attaches a :class:`ContractGuard` (a forward hook, so parameter names and
checkpoints stay as they are) to every plugin module it builds. The guard compares the
module's result with its declared spec through the kind's contract
(:mod:`pyfu_registry.contracts`) on the first forward and whenever the input size changes
(``model.guard: first``), on every call (``always``, for debugging) or never (``off``). A
check covers the shapes, the dtype (the input's, or the autocast region's) and, for a finite
input, finite values. A broken promise raises :class:`ContractBroken` before anything uses
the wrong tensors. When a loss is not finite, :func:`first_nonfinite` reruns the forward and
names the plugin module whose output first went non-finite.

Under tracing (``torch.jit.trace``, ``torch.onnx.export``, ``torch.export``, ``torch.compile``,
``torch.fx``) the guard does nothing, so exported graphs carry no checks.

:func:`preflight` runs one batch of two samples through the whole model without gradient
before training (the engine's :mod:`pyfu_registry.train.preflight` builds the model and the
batch), so that a fusion block that breaks its promise (also one that shows only at batch > 1)
is found before the lidar stage has trained.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from ..contracts import Expect, OutputSpec, autocast_on, output_breaches, tensors_in
from ..errors import PyfuError
from ..specs import Size

GUARD_MODES = ("first", "always", "off")
#: Samples the pre-flight batch holds (two, so that a lie showing only at batch > 1 is seen).
PREFLIGHT_BATCH = 2


class ContractBroken(PyfuError):
    """A plugin's module returned something its declared spec does not allow."""


def tracing() -> bool:
    """True while torch traces, exports or compiles the model (the guard then stays out of the graph)."""
    fx_tracing = getattr(getattr(torch.fx, "_symbolic_trace", None), "is_fx_symbolic_tracing", None)
    return bool(torch.jit.is_tracing() or torch.compiler.is_compiling() or torch.compiler.is_exporting()
                or (fx_tracing is not None and fx_tracing()))


def _shapes(value: Any) -> tuple:
    """Shapes of the tensors in a forward's arguments: the key of "the input size changed"."""
    if isinstance(value, torch.Tensor):
        return tuple(value.shape)
    if isinstance(value, (tuple, list)):
        return tuple(_shapes(v) for v in value)
    return ()


def _version(tensor: torch.Tensor) -> int | None:
    """The tensor's version counter (bumped by every in-place write); None for an inference tensor,
    which has none (under ``torch.inference_mode`` nothing can be checked, nor needs to be for autograd)."""
    return None if tensor.is_inference() else tensor._version


def _first_tensor(args: tuple[Any, ...]) -> Any:
    return args[0][0] if isinstance(args[0], (list, tuple)) else args[0]


def _hw(size: Iterable[int]) -> str:
    return "×".join(str(int(s)) for s in size)


@dataclass
class ContractGuard:
    """Forward hook that checks one plugin module against its declared spec.

    ``reference`` is the grid the spec's strides are relative to: None for a backbone (its own
    input image), the overlap crop's size for a fusion block or a head.
    """

    kind: str
    plugin: str
    path: str
    spec: OutputSpec
    mode: str = "first"
    reference: Size | None = None
    input_name: str = "input"
    checked: set[tuple] = field(default_factory=set)
    _pending: tuple | None = field(default=None, repr=False)

    def key(self, args: tuple[Any, ...]) -> tuple | None:
        """The case of a call (a new size, dtype or autocast state is a new one); None when the
        guard does not check this call."""
        if self.mode == "off" or tracing() or not args:
            return None
        first = _first_tensor(args)
        key = (_shapes(args), first.dtype, autocast_on(first.device.type))
        return None if self.mode == "first" and key in self.checked else key

    def before(self, module: nn.Module, args: tuple[Any, ...]) -> None:
        """Forward pre-hook: the call's case (worked out once per call) and, when it is checked,
        the inputs' version counters, to see an in-place change afterwards."""
        key = self.key(args)
        self._pending = (key, [_version(t) for t in tensors_in(args)] if key is not None else None)

    def __call__(self, module: nn.Module, args: tuple[Any, ...], result: Any) -> None:
        pending, self._pending = self._pending, None
        key, versions = pending if pending is not None else (self.key(args), None)
        if key is None:
            return None
        first = _first_tensor(args)
        changed = [i for i, (t, v) in enumerate(zip(tensors_in(args), versions or ()))
                   if v is not None and _version(t) != v]
        if changed:
            raise ContractBroken(self.message(
                "modified its input in place", [f"input tensor {i} was written during forward" for i in changed],
                "the engine feeds one tensor to several modules, and autograd needs it unchanged: compute into "
                "new tensors (y = x * s, not x.mul_(s))"))
        reference = self.reference or tuple(first.shape[-2:])
        context = f"{self.input_name} {_hw(reference)}"
        if self.reference is not None:
            context += f" (input {_hw(first.shape[-2:])})"
        breaches = output_breaches(self.kind, self.spec, result, reference, context, int(first.shape[0]),
                                   Expect.of(args[0]))
        if breaches:
            raise ContractBroken(self.message("broke its declared output spec at run time", breaches))
        self.checked.add(key)
        return None

    def message(self, what: str, problems: Iterable[object],
                hint: str = "its output_spec and its module's forward disagree") -> str:
        """``plugin NAME (KIND at PATH) WHAT:`` with one line per problem and the check-plugin hint."""
        lines = "\n".join(f"- {p}" for p in problems)
        return (f"plugin {self.plugin} ({self.kind} at {self.path}) {what}:\n{lines}\n  hint: {hint}; "
                f"`pyfu check-plugin {self.plugin}` shows every broken promise")


def attach_guard(module: nn.Module, guard: ContractGuard) -> nn.Module:
    """``module`` with ``guard`` as a forward hook (none for mode ``off``); returns the module."""
    if guard.mode not in GUARD_MODES:
        raise ValueError(f"guard mode must be one of {GUARD_MODES}, got {guard.mode!r}")
    if guard.mode != "off":
        module.register_forward_pre_hook(guard.before)
        module.register_forward_hook(guard)
    return module


def guards(model: nn.Module) -> list[ContractGuard]:
    """The guards attached to the modules of ``model``."""
    return [h for m in model.modules() for h in m._forward_hooks.values() if isinstance(h, ContractGuard)]


def first_nonfinite(model: nn.Module, forward: Callable[[], Any]) -> str | None:
    """Run ``forward`` (a forward of ``model``, e.g. the step whose loss was not finite) again and
    say which guarded plugin module's output first went non-finite from a finite input (None
    when every plugin's output stays finite: then the core modules or the loss are at fault)."""
    found: list[str] = []

    def watch(guard: ContractGuard) -> Callable[..., None]:
        def hook(_module: nn.Module, args: tuple[Any, ...], result: Any) -> None:
            if found or not args:
                return
            expect = Expect.of(args[0])
            if not expect.finite:
                return
            bad = [t for t in tensors_in(result) if t.is_floating_point() and not bool(t.isfinite().all())]
            if bad:
                count = sum(int((~t.isfinite()).sum()) for t in bad)
                found.append(guard.message("gave the first non-finite output, from a finite input",
                                           [f"{count} of {sum(t.numel() for t in bad)} values are NaN or inf"],
                                           "a division, log or sqrt without an epsilon, or an overflow, in its "
                                           "forward"))
        return hook

    handles = [m.register_forward_hook(watch(h)) for m in model.modules()
               for h in list(m._forward_hooks.values()) if isinstance(h, ContractGuard)]
    try:
        with torch.no_grad():
            forward()
    except ContractBroken as broken:  # a guard in mode ``always`` saw it first
        return str(broken)
    finally:
        for handle in handles:
            handle.remove()
    return found[0] if found else None


def preflight(model: nn.Module, batch: Mapping[str, Any]) -> None:
    """One batch through the whole ``model`` in eval mode without gradient, every guard checking.

    Nothing of the model changes: modes are restored, and eval mode leaves normalisation
    statistics alone.
    """
    modes = {m: m.training for m in model.modules()}
    model.eval()
    try:
        with torch.no_grad():
            model(batch["range_image"], batch.get("camera_image"), batch.get("mapping"))
    finally:
        for module, training in modes.items():
            module.training = training
