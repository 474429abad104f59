"""Training / inference precision, parsed once from the recipe into a typed value.

``fp32``: no autocast; ``bf16``: autocast to bfloat16 on CPU or CUDA; ``fp16``: CUDA autocast
with a gradient scaler (refused elsewhere). Training, evaluation and prediction use the same value.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import ContextManager

import torch

from ..errors import PyfuError


@dataclass(frozen=True)
class Precision:
    """A precision: its autocast dtype (None for fp32), whether training needs a gradient scaler,
    and the device types that allow it."""

    name: str
    dtype: torch.dtype | None
    needs_scaler: bool
    device_types: frozenset[str]

    def autocast(self, device: torch.device) -> ContextManager:
        """Autocast context on ``device`` (a no-op for fp32)."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=device.type, dtype=self.dtype)

    def scaler(self) -> torch.amp.GradScaler:
        """The gradient scaler of a training step (disabled unless the precision needs one)."""
        return torch.amp.GradScaler("cuda", enabled=self.needs_scaler)

    def for_inference(self) -> Precision:
        """What evaluation and prediction run in: bf16 stays bf16, fp16 and fp32 give fp32."""
        return self if self.name == "bf16" else PRECISIONS["fp32"]


PRECISIONS: dict[str, Precision] = {
    "fp32": Precision("fp32", None, False, frozenset({"cpu", "cuda"})),
    "bf16": Precision("bf16", torch.bfloat16, False, frozenset({"cpu", "cuda"})),
    "fp16": Precision("fp16", torch.float16, True, frozenset({"cuda"})),
}


def parse_precision(name: str, device: torch.device) -> Precision:
    """The precision called ``name`` on ``device``; a clear error when that device does not allow it."""
    if name not in PRECISIONS:
        raise PyfuError(f"unknown precision {name!r}; use one of {', '.join(PRECISIONS)}")
    precision = PRECISIONS[name]
    if device.type not in precision.device_types:
        raise PyfuError(f"train.precision {name} needs a CUDA device (autocast + GradScaler); "
                        "on CPU use bf16 or fp32")
    return precision
