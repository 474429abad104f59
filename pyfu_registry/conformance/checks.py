"""The conformance checks: each one tests one promise a plugin makes, on small real tensors.

A check gets a :class:`Subject` (the plugin, its parsed parameters, the input spec and the
reference sizes) and either returns a one-line success message or raises
:class:`PromiseBroken` with the numbers that show which promise was broken (or
:class:`CheckSkipped` saying why it cannot run here). Anything else the plugin raises is a
failure of that check too. Every runtime check runs at each reference size (one of them not
square) with a batch of :data:`~pyfu_registry.conformance.inputs.BATCH`. Checks that only
read the module share one build and its eval forwards (:meth:`Subject.module`,
:meth:`Subject.forward`); those that train, freeze or load build their own.
"""

from __future__ import annotations

import io
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError
from torch import nn

from ..contracts import (BACKBONE_KINDS, Breach, Expect, InputSpec, declared_outputs, named_outputs,
                         output_breaches, spec_breaches, value_breaches)
from ..interfaces import KINDS, MODEL_KINDS, Plugin, PluginParams
from ..specs import BackboneSpec, FeatureSpec, HeadSpec, Size
from ..train.freeze import apply_freeze, set_train_mode
from .inputs import BATCH, describe_input, example_inputs, first_samples, output_tensors
from .report import CheckResult

#: Two eval forwards of one input must agree to this (CPU kernels are deterministic).
REPEAT_ATOL = 1e-6
#: Batch of one vs. sample 0 of a batch of two: kernels may block differently per batch size.
BATCH_RTOL = 1e-4
#: The unknown key the schema check feeds in.
UNKNOWN_OPTION = "no_such_option"
#: The batch size the export check runs the ONNX model at (the export itself is at BATCH).
EXPORT_CHECK_BATCH = BATCH + 1


class PromiseBroken(AssertionError):
    """A check found that the plugin does not do what it declares; the message has the numbers."""


class CheckSkipped(Exception):
    """A check cannot run in this environment (a missing optional package); the message says why."""


@dataclass
class Subject:
    """A plugin under test: parsed parameters, the input it is given, the sizes to try."""

    label: str
    plugin: Plugin
    params: PluginParams
    input_spec: InputSpec
    sizes: tuple[Size, ...]
    _module: nn.Module | None = field(default=None, init=False, repr=False)
    _forwards: dict[Size, Any] = field(default_factory=dict, init=False, repr=False)

    @property
    def kind(self) -> str:
        return self.plugin.kind

    def build(self, seed: int = 0) -> nn.Module:
        """A fresh module, initialised under ``seed`` without touching the global RNG."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            module = self.plugin.build(self.params, self.input_spec)
        if not isinstance(module, nn.Module):
            raise PromiseBroken(f"build() returned {type(module).__name__}, not a torch.nn.Module")
        return module

    def module(self) -> nn.Module:
        """The shared eval-mode build (seed 0) of the checks that only read it: built once."""
        if self._module is None:
            self._module = self.build().eval()
        return self._module

    def forward(self, size: Size) -> Any:
        """The shared module's eval, no-grad result on :meth:`inputs` of ``size`` (computed once)."""
        if size not in self._forwards:
            with torch.no_grad():
                self._forwards[size] = self.module()(*self.inputs(size))
        return self._forwards[size]

    def output_spec(self) -> BackboneSpec | FeatureSpec | HeadSpec:
        return self.plugin.output_spec(self.params, self.input_spec)  # type: ignore[attr-defined]

    @cached_property
    def declared(self) -> dict[str, FeatureSpec]:
        return declared_outputs(self.output_spec())

    def inputs(self, size: Size | None = None, batch: int = BATCH) -> tuple[Any, ...]:
        """Fresh forward arguments (the same values on every call, so in-place changes don't carry over)."""
        return example_inputs(self.input_spec, size or self.sizes[0], batch)

    def outputs(self, module: nn.Module, args: tuple[Any, ...]) -> dict[str, Any]:
        """Forward and name the results as the spec names them."""
        return named_outputs(self.kind, module(*args))

    def breaches(self, result: Any, size: Size, expect: Expect = Expect()) -> list[Breach]:
        """How a forward result for reference ``size`` breaks the kind's promise (the shared contract)."""
        return output_breaches(self.kind, self.output_spec(), result, size, describe_input(self.input_spec, size),
                               BATCH, expect)

    def cases(self) -> str:
        return " and ".join(describe_input(self.input_spec, s) for s in self.sizes)


@dataclass(frozen=True)
class Check:
    """One promise: a name, a sentence, the kinds it applies to, and the function testing it."""

    name: str
    promise: str
    run: Callable[[Subject], str]
    kinds: tuple[str, ...] = MODEL_KINDS

    def applies_to(self, kind: str) -> bool:
        return kind in self.kinds

    def __call__(self, subject: Subject) -> CheckResult:
        """Run on ``subject``; never raises for a plugin's fault (that is a failed result)."""
        start = time.perf_counter()
        threads = torch.get_num_threads()
        # The tensors are tiny: one thread is as fast alone and far faster on a busy machine,
        # where several processes' thread pools otherwise fight over the cores.
        torch.set_num_threads(1)
        skipped = False
        try:
            message, passed, detail = self.run(subject), True, ""
        except PromiseBroken as broken:
            message, passed, detail = str(broken), False, ""
        except CheckSkipped as skip:
            message, passed, detail, skipped = str(skip), True, "", True
        except Exception as error:  # noqa: BLE001 - whatever the plugin raises fails this check
            message = f"{self.promise}: raised {type(error).__name__}: {error}"
            passed, detail = False, traceback.format_exc()
        finally:
            torch.set_num_threads(threads)
        return CheckResult(self.name, passed, message, time.perf_counter() - start, detail, skipped)


CHECKS: dict[str, Check] = {}


def _check(name: str, promise: str, kinds: Iterable[str] = MODEL_KINDS) -> Callable[[Callable[[Subject], str]], Callable[[Subject], str]]:
    def register(run: Callable[[Subject], str]) -> Callable[[Subject], str]:
        CHECKS[name] = Check(name, promise, run, tuple(kinds))
        return run
    return register


def _hw(size: Iterable[int]) -> str:
    return "×".join(str(int(s)) for s in size)


def _max_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.detach().double() - b.detach().double()).abs().max()) if a.numel() else 0.0


def _joined(breaches: Iterable[Breach]) -> str:
    return "; ".join(map(str, breaches))


def _limited(problems: list[str], most: int = 6) -> str:
    return "; ".join(problems[:most]) + (f"; … {len(problems) - most} more" if len(problems) > most else "")

# -- static side ----------------------------------------------------------------------
@_check("params_schema", "the parameter model rejects unknown options", KINDS)
def check_params_schema(subject: Subject) -> str:
    raw = {**subject.params.model_dump(), UNKNOWN_OPTION: 1}
    try:
        type(subject.params).model_validate(raw)
    except ValidationError as error:
        if any(e["loc"] == (UNKNOWN_OPTION,) for e in error.errors()):
            return f"{{{UNKNOWN_OPTION!r}: 1}} is rejected"
        raise PromiseBroken(f"parsing the parameters plus {UNKNOWN_OPTION!r} failed, but not on that key: {error}") from None
    raise PromiseBroken(f"{type(subject.params).__name__} accepted the unknown option {{{UNKNOWN_OPTION!r}: 1}}; "
                        f"derive it from pyfu_registry.interfaces.PluginParams (extra='forbid')")


@_check("static_spec", "output_spec is pure and keeps the kind's contract")
def check_static_spec(subject: Subject) -> str:
    spec, again = subject.output_spec(), subject.output_spec()
    if spec != again:
        raise PromiseBroken(f"output_spec gave {spec} then {again} for the same input")
    breaches = spec_breaches(subject.kind, spec, subject.input_spec)
    if breaches:
        raise PromiseBroken(_joined(breaches))
    return f"declares {', '.join(f'{n} {s}' for n, s in subject.declared.items())}"




# -- runtime side ---------------------------------------------------------------------
@_check("backbone_features", "forward returns BackboneFeatures with the declared taps", BACKBONE_KINDS)
def check_backbone_features(subject: Subject) -> str:
    structure = [b for size in subject.sizes for b in subject.breaches(subject.forward(size), size)
                 if b.port in ("result", "pyramid")]
    if structure:
        raise PromiseBroken(_joined(dict.fromkeys(structure)))
    declared = sum(n.startswith("pyramid") for n in subject.declared)
    return f"BackboneFeatures with {declared} pyramid taps"


@_check("output_shapes", "every output has the declared channels and ceil-rule size")
def check_output_shapes(subject: Subject) -> str:
    breaches = [b for size in subject.sizes for b in subject.breaches(subject.forward(size), size)
                if b.port != "result"]  # the type of the result: backbone_features
    if breaches:
        raise PromiseBroken(_joined(breaches))
    return f"{len(subject.declared)} output(s) as declared for {subject.cases()}"


def _value_problems(subject: Subject, *, finite: bool) -> list[str]:
    """Dtype (``finite=False``) or finiteness breaches of the shared eval forwards at every size."""
    problems = []
    for size in subject.sizes:
        of_input = Expect.of(subject.inputs(size)[0])
        expect = Expect(None, of_input.finite) if finite else Expect(of_input.dtypes)
        outputs = named_outputs(subject.kind, subject.forward(size))
        problems += [f"{b} ({describe_input(subject.input_spec, size)})" for port, tensor in outputs.items()
                     if isinstance(tensor, torch.Tensor) and tensor.is_floating_point()
                     for b in value_breaches(port, tensor, expect)]
    return problems


@_check("output_dtype", "outputs are in the input's dtype (float32 in, float32 out)")
def check_output_dtype(subject: Subject) -> str:
    problems = _value_problems(subject, finite=False)
    if problems:
        raise PromiseBroken(_limited(problems))
    return f"float32 outputs for float32 inputs, {subject.cases()}"


@_check("finite_outputs", "finite inputs give finite outputs")
def check_finite_outputs(subject: Subject) -> str:
    problems = _value_problems(subject, finite=True)
    if problems:
        raise PromiseBroken(_limited(problems))
    return f"every output value finite for {subject.cases()}"


def _input_changes(before: list[torch.Tensor], versions: list[int], after: list[torch.Tensor]) -> list[str]:
    problems = []
    for i, (old, version, new) in enumerate(zip(before, versions, after)):
        shape = "×".join(map(str, new.shape))
        if new._version != version:
            problems.append(f"input tensor {i} ({shape}) was written in place (version counter {version} → "
                            f"{new._version})")
        elif new.shape != old.shape or not torch.equal(new, old):
            problems.append(f"input tensor {i} ({shape}) changed its values (by up to {_max_diff(old, new):.3g})")
    return problems


@_check("inputs_unchanged", "forward leaves its inputs alone (no in-place modification)")
def check_inputs_unchanged(subject: Subject) -> str:
    module = subject.build()
    problems = []
    for training in (True, False):
        module.train(training)
        for size in subject.sizes:
            args = subject.inputs(size)
            tensors = output_tensors(args)
            before, versions = [t.clone() for t in tensors], [t._version for t in tensors]
            with torch.set_grad_enabled(training):
                module(*args)
            mode = "train" if training else "eval"
            problems += [f"{mode} mode, {describe_input(subject.input_spec, size)}: {p}"
                         for p in _input_changes(before, versions, output_tensors(args))]
            if len(output_tensors(args)) != len(tensors):
                problems.append(f"{mode} mode: the input list changed length ({len(tensors)} → "
                                f"{len(output_tensors(args))})")
    if problems:
        raise PromiseBroken("forward modified its input in place: " + _limited(problems, 3) +
                            "; the engine feeds one tensor to several modules, so compute into new tensors "
                            "(y = x + b, not x += b; no inplace=True activation on the input)")
    return f"inputs unchanged by train and eval forwards, {subject.cases()}"


@_check("gradients", "gradients reach every trainable parameter")
def check_gradients(subject: Subject) -> str:
    module = subject.build().train()
    trainable = [(n, p) for n, p in module.named_parameters() if p.requires_grad]
    if not trainable:
        return "no trainable parameters"
    problems = []
    for size in subject.sizes:
        module.zero_grad(set_to_none=True)
        outputs = output_tensors(module(*subject.inputs(size)))
        loss = sum(t.float().mean() for t in outputs if t.is_floating_point() and t.requires_grad)
        if not isinstance(loss, torch.Tensor):
            raise PromiseBroken(f"{len(trainable)} trainable parameters, but no output requires grad")
        loss.backward()
        case = describe_input(subject.input_spec, size)
        missing = [n for n, p in trainable if p.grad is None]
        nonfinite = [n for n, p in trainable if p.grad is not None and not bool(p.grad.isfinite().all())]
        if missing:
            problems.append(f"{len(missing)} of {len(trainable)} trainable parameters get no gradient from the "
                            f"outputs ({case}): {', '.join(missing[:8])}{' …' if len(missing) > 8 else ''}")
        if nonfinite:
            problems.append(f"{len(nonfinite)} parameters get non-finite gradients ({case}): "
                            f"{', '.join(nonfinite[:8])}")
        if problems:
            raise PromiseBroken("; ".join(problems))
    return f"all {len(trainable)} trainable parameters get a gradient, {subject.cases()}"


@_check("eval_deterministic", "eval mode is deterministic")
def check_eval_deterministic(subject: Subject) -> str:
    problems = []
    for size in subject.sizes:
        first = named_outputs(subject.kind, subject.forward(size))
        with torch.no_grad():
            second = subject.outputs(subject.module(), subject.inputs(size))
        for name, a in first.items():
            b = second[name]
            if a.shape != b.shape:
                problems.append(f"{name}: two eval forwards of one input gave shapes {tuple(a.shape)} and "
                                f"{tuple(b.shape)}")
            elif not torch.allclose(a, b, rtol=0.0, atol=REPEAT_ATOL):
                problems.append(f"{name}: two eval forwards of one input differ by up to {_max_diff(a, b):.3g} "
                                f"(tolerance {REPEAT_ATOL:.0e})")
        if problems:
            raise PromiseBroken("; ".join(problems))
    return f"two eval forwards agree, {subject.cases()}"


@_check("batch_independent", "in eval mode a sample's output does not depend on the rest of its batch")
def check_batch_independent(subject: Subject) -> str:
    problems = []
    for size in subject.sizes:
        batched = named_outputs(subject.kind, subject.forward(size))
        with torch.no_grad():
            single = subject.outputs(subject.module(), first_samples(subject.inputs(size)))
        for name, b in batched.items():
            a, s = b[:1], single[name]
            if a.shape != s.shape:
                problems.append(f"{name}: batch of {BATCH} gives sample shape {tuple(a.shape)}, batch of 1 gives "
                                f"{tuple(s.shape)}")
                continue
            tolerance = BATCH_RTOL * max(1.0, float(s.abs().max()) if s.numel() else 1.0)
            if not torch.allclose(a, s, rtol=0.0, atol=tolerance):
                problems.append(f"{name}: sample 0 of a batch of {BATCH} differs from the batch-of-1 result by up "
                                f"to {_max_diff(a, s):.3g} (tolerance {tolerance:.1e})")
        if problems:
            raise PromiseBroken("; ".join(problems))
    return f"sample 0 of a batch of {BATCH} equals the batch-of-1 result, {subject.cases()}"


class _Host(nn.Module):
    """The surrounding model of the freeze check: it is in train mode, its child is frozen."""

    def __init__(self, frozen: nn.Module) -> None:
        super().__init__()
        self.frozen = frozen


@_check("freeze", "a frozen module (no grad, eval) keeps its state while the model trains")
def check_freeze(subject: Subject) -> str:
    module = subject.build()
    host = _Host(module)
    # The training engine's own freezing (train/freeze.py): nothing of the host is trainable,
    # so the whole model goes to train mode and the frozen child back to eval, without grad.
    apply_freeze(host, trainable=())
    set_train_mode(host, trainable=())
    before = {n: t.detach().clone() for n, t in module.state_dict().items()}
    outputs = [t for size in subject.sizes for t in output_tensors(module(*subject.inputs(size)))]
    problems = []
    training = [n or "<root>" for n, m in module.named_modules() if m.training]
    if training:
        problems.append(f"after module.eval() {len(training)} submodule(s) are in train mode: {', '.join(training[:5])}"
                        f" (does the plugin override train()/eval() or switch modes in forward?)")
    with_grad = sum(t.requires_grad for t in outputs)
    if with_grad:
        problems.append(f"{with_grad} output(s) still require grad with every parameter frozen")
    after = module.state_dict()
    for name, old in before.items():
        new = after.get(name)
        if new is None or new.shape != old.shape:
            problems.append(f"{name}: disappeared or changed shape during a frozen forward")
        elif not torch.equal(new, old):
            if old.is_floating_point():
                problems.append(f"{name}: changed by up to {_max_diff(old, new):.3g} during a frozen forward")
            else:
                problems.append(f"{name}: {old.flatten()[:1].tolist()} → {new.flatten()[:1].tolist()} during a frozen forward")
    if problems:
        raise PromiseBroken(_limited(problems))
    return f"no gradients, {len(before)} state entries unchanged by frozen forwards in a training model"


@_check("state_dict", "a fresh build loads the state_dict strictly and gives identical eval outputs")
def check_state_dict(subject: Subject) -> str:
    trained = subject.build(seed=0).train()
    with torch.no_grad():  # one train-mode forward so normalisation statistics move off their defaults
        trained(*subject.inputs())
    buffer = io.BytesIO()
    torch.save(trained.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    fresh = subject.build(seed=1)
    try:
        fresh.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise PromiseBroken(f"a fresh build does not load the state_dict strictly: {error}") from None
    trained.eval()
    fresh.eval()
    problems = []
    for size in subject.sizes:
        with torch.no_grad():  # fresh inputs for each module: an in-place change is inputs_unchanged's to report
            want, got = subject.outputs(trained, subject.inputs(size)), subject.outputs(fresh, subject.inputs(size))
        problems += [f"{n}: differs by up to {_max_diff(want[n], got[n]):.3g}" for n in want
                     if want[n].shape != got[n].shape or not torch.allclose(want[n], got[n], rtol=0.0,
                                                                             atol=REPEAT_ATOL)]
    if problems:
        raise PromiseBroken("a fresh build loaded with the state_dict gives other eval outputs (state kept outside "
                            "the state_dict: a non-persistent buffer or a plain attribute?): " + _limited(problems))
    return f"{len(state)} entries round-trip through torch.save/torch.load(weights_only=True)"


@_check("bf16_autocast", "a bf16 autocast forward on the CPU gives finite outputs of the declared shapes and dtype")
def check_bf16_autocast(subject: Subject) -> str:
    module = subject.module()
    problems: list[str] = []
    dtypes: set[str] = set()
    for size in subject.sizes:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            args = subject.inputs(size)
            expect = Expect.of(args[0])  # inside the region: bfloat16 or float32
            result = module(*args)
        problems += [str(b) for b in subject.breaches(result, size, expect) if b.port != "result"]
        dtypes |= {str(t.dtype).removeprefix("torch.") for t in named_outputs(subject.kind, result).values()
                   if isinstance(t, torch.Tensor)}
    if problems:
        raise PromiseBroken("under bf16 autocast: " + _limited(problems))
    return f"finite outputs as declared ({', '.join(sorted(dtypes))}), {subject.cases()}"


@_check("export", "torch.export with a dynamic batch, ONNX, and onnxruntime at another batch agree with torch")
def check_export(subject: Subject) -> str:
    from ..exportable import NotExportable, captured_output, check_module, missing_onnx

    missing = missing_onnx()
    if missing is not None:
        raise CheckSkipped(f"skipped: {missing} is not installed (pip install -e '.[export]' for the export extra)")
    import onnxruntime

    size = subject.sizes[-1]
    with tempfile.TemporaryDirectory() as folder:
        log = Path(folder) / "export.log"
        try:
            with captured_output(log):
                diff = check_module(subject.module(), subject.inputs(size),
                                    subject.inputs(size, EXPORT_CHECK_BATCH), onnxruntime)
        except NotExportable as error:
            raise PromiseBroken(f"not exportable: {error} ({describe_input(subject.input_spec, size)}); see "
                                f"'Exportable plugins' in docs/plugins.md") from None
    return (f"exported at batch {BATCH} with a dynamic batch; onnxruntime at batch {EXPORT_CHECK_BATCH} agrees "
            f"(max |diff| {diff:.1g})")
