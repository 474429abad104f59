"""Is a module exportable? ``torch.export`` with a dynamic batch, ONNX, then onnxruntime at another
batch size against torch eager: the conformance kit's ``export`` check and ``pyfu export``'s
search for the plugin at fault share this one path.

The exporter is loud (progress lines, warnings, C++ logs, pages of advice on failure):
:func:`captured_output` sends all of it to a file, and :func:`first_useful_line` turns an
exception into the one line that says what is wrong. onnx, onnxscript and onnxruntime come
from the ``export`` extra and are imported only when used.
"""

from __future__ import annotations

import importlib.util
import os
import re
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .contracts import tensors_in

ONNX_MODULES = ("onnx", "onnxscript", "onnxruntime")
#: Largest |onnxruntime - torch| the module check accepts (float32, small tensors).
MODULE_TOLERANCE = 1e-3


class NotExportable(Exception):
    """A module failed one step of the export path; ``step`` says which, the message why."""

    def __init__(self, step: str, message: str) -> None:
        super().__init__(f"{step}: {message}")
        self.step = step


def missing_onnx() -> str | None:
    """The first of onnx, onnxscript, onnxruntime that is not installed (None when all are)."""
    return next((name for name in ONNX_MODULES if importlib.util.find_spec(name) is None), None)


@contextmanager
def captured_output(log: Path) -> Iterator[None]:
    """Everything written to stdout and stderr inside the block, by Python or by C++ code, and
    every warning, is appended to ``log`` instead of reaching the terminal."""
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        if stream is not None:
            stream.flush()
    with open(log, "a", encoding="utf-8", buffering=1) as text:
        saved_fds = [os.dup(1), os.dup(2)]
        saved_streams = sys.stdout, sys.stderr
        os.dup2(text.fileno(), 1)
        os.dup2(text.fileno(), 2)
        sys.stdout = sys.stderr = text
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                warnings.showwarning = lambda message, category, filename, lineno, *_: text.write(
                    f"{filename}:{lineno}: {category.__name__}: {message}\n")
                yield
        finally:
            for stream in (*saved_streams, sys.__stdout__, sys.__stderr__):
                if stream is not None:
                    stream.flush()
            text.flush()
            sys.stdout, sys.stderr = saved_streams
            os.dup2(saved_fds[0], 1)
            os.dup2(saved_fds[1], 2)
            for fd in saved_fds:
                os.close(fd)


def with_batch(args: tuple[Any, ...], batch: int) -> tuple[Any, ...]:
    """``args`` (tensors and lists of tensors) with ``batch`` copies of their first sample."""
    def grow(t: Any) -> Any:
        return torch.cat([t[:1]] * batch) if isinstance(t, torch.Tensor) else t
    return tuple([grow(t) for t in a] if isinstance(a, (list, tuple)) else grow(a) for a in args)


def batch_dynamic_shapes(args: tuple[Any, ...]) -> tuple[Any, ...]:
    """``dynamic_shapes`` for ``args``: dimension 0 of every tensor is the one dynamic ``batch``."""
    batch = torch.export.Dim("batch", min=1)

    def dims(a: Any) -> Any:
        if isinstance(a, (list, tuple)):
            return type(a)(dims(t) for t in a)
        return {0: batch} if isinstance(a, torch.Tensor) else None
    return tuple(dims(a) for a in args)


def check_module(module: nn.Module, args: tuple[Any, ...], check_args: tuple[Any, ...], onnxruntime: Any,
                 tolerance: float = MODULE_TOLERANCE) -> float:
    """Export ``module`` (eval mode) at ``args`` with a dynamic batch, run the ONNX model with
    onnxruntime at ``check_args`` (another batch size) and return the largest difference from
    torch eager; raises :class:`NotExportable` naming the step that failed."""
    module.eval()
    try:
        with torch.no_grad():
            program = torch.export.export(module, args, dynamic_shapes=batch_dynamic_shapes(args), strict=False)
    except Exception as error:  # noqa: BLE001 - torch.export raises many kinds
        raise NotExportable("torch.export with a dynamic batch", first_useful_line(error)) from None
    try:
        with torch.no_grad():
            onnx_program = torch.onnx.export(program, dynamo=True, optimize=False, verbose=False,
                                             external_data=False)
    except Exception as error:  # noqa: BLE001
        raise NotExportable("conversion to ONNX", first_useful_line(error)) from None
    try:
        session = onnxruntime.InferenceSession(onnx_program.model_proto.SerializeToString(),
                                               providers=["CPUExecutionProvider"])
        feeds = tensors_in(check_args)
        got = session.run(None, {i.name: t.numpy() for i, t in zip(session.get_inputs(), feeds)})
    except Exception as error:  # noqa: BLE001
        batch = int(tensors_in(check_args)[0].shape[0])
        raise NotExportable(f"onnxruntime at batch {batch}", first_useful_line(error)) from None
    with torch.no_grad():
        want = tensors_in(module(*check_args))
    if len(got) != len(want):
        raise NotExportable("onnxruntime", f"the ONNX model has {len(got)} outputs, torch eager {len(want)}")
    diff = max((float((torch.from_numpy(g).double() - w.double()).abs().max()) for g, w in zip(got, want)
                if w.numel()), default=0.0)
    if not diff <= tolerance:
        raise NotExportable("onnxruntime", f"differs from torch eager by up to {diff:.3g} (tolerance {tolerance:g})")
    return diff


_OP_PATTERNS = (
    re.compile(r"OpOverload\(op='([\w.]+)', overload='(\w+)'\)"),
    re.compile(r"target=torch\.ops\.([\w]+\.[\w]+)\.(\w+)"),
)
_SPECIALIZED = re.compile(r"specialized it to be a constant \((\d+)\)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def first_useful_line(error: BaseException) -> str:
    """What an export failure is, in one line: the operation without an ONNX translation
    (``aten.cummax.default``), a batch dimension the code pins to a constant, onnxruntime's
    complaint, else the root cause's first line."""
    chain: list[BaseException] = []
    current: BaseException | None = error
    while current is not None and current not in chain:
        chain.append(current)
        current = current.__cause__ or current.__context__
    text = _ANSI.sub("", "\n".join(str(e) for e in chain))
    for pattern in _OP_PATTERNS:
        match = pattern.search(text)
        if match:
            return f"no ONNX translation for operation {match.group(1)}.{match.group(2)}"
    pinned = _SPECIALIZED.search(text)
    if pinned:
        return (f"the batch dimension is not dynamic: the code fixes it to {pinned.group(1)} (a reshape or view "
                f"with a literal or stored batch size, or a branch on it)")
    root = chain[-1]
    lines = [line.strip() for line in _ANSI.sub("", str(root)).splitlines() if line.strip()]
    where = next((line for line in lines if line.startswith("Caused by:")), "")
    first = lines[0] if lines else type(root).__name__
    if len(lines) > 1 and "ONNXRuntimeError" in first:  # the second line holds the numbers
        first = f"{first} {lines[1]}"
    return f"{type(root).__name__}: {first}" + (f" ({where})" if where else "")
