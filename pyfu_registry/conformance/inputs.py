"""Small default inputs per plugin kind, and the named outputs each kind promises.

Every case has a *reference size*: the input image for backbones, the overlap crop for
heads, and the range-view grid a fusion block's input lives on. Input tensors are sized from
their specs by the ceil rule, and the declared outputs are sized the same way, so a check
compares ``spec.size(reference)`` with what the module returned. The default sizes are odd
on purpose: a module that floors instead of ceiling is off by one there.
"""

from __future__ import annotations

from typing import Any

import torch

from ..contracts import InputSpec, tensors_in
from ..specs import BackboneInput, FeatureSpec, FusionBlockInput, HeadInput, Size, output_size

#: Two reference sizes, both with odd sides; the second is small enough for stride 32.
REFERENCE_SIZES: tuple[Size, ...] = ((33, 67), (20, 50))

#: Batch size of the checks (two, so batch independence and train-mode norms can be checked).
BATCH = 2

BACKBONE_CLASSES = 7


def default_input_spec(kind: str) -> InputSpec:
    """What a plugin of ``kind`` is given in the checks: small, with distinct channel counts."""
    if kind == "lidar_backbone":
        return BackboneInput(channels=5, num_classes=BACKBONE_CLASSES)
    if kind == "camera_backbone":
        return BackboneInput(channels=3, num_classes=BACKBONE_CLASSES)
    if kind == "fusion_block":
        return FusionBlockInput(FeatureSpec(24, (2, 4)), out_channels=16, primary_channels=8)
    if kind == "head":
        # The PFB's default output grids (DESIGN §4): one octave apart on both axes.
        return HeadInput((FeatureSpec(16, (2, 4)), FeatureSpec(24, (4, 8)), FeatureSpec(32, (8, 16))))
    if kind == "logger":
        return None  # a logger takes no tensors (its checks: conformance/logger_checks.py)
    raise ValueError(f"unknown plugin kind {kind!r}")


def input_summary(input_spec: InputSpec, sizes: tuple[Size, ...]) -> str:
    """The input the checks feed, in words (``pyfu check-plugin`` prints it before the results)."""
    if input_spec is None:
        return "a stage run's parameters and recipe, metrics of 3 steps, curves and a checkpoint path"
    cases = " and ".join(describe_input(input_spec, size) for size in sizes)
    if isinstance(input_spec, BackboneInput):
        return f"{input_spec.channels}-channel image, num_classes {input_spec.num_classes}; {cases}"
    if isinstance(input_spec, FusionBlockInput):
        total = input_spec.features.channels
        primary = input_spec.primary_channels
        layout = "one tensor" if primary is None else \
            f"channels 0-{primary - 1} primary, {primary}-{total - 1} aligned secondary"
        return f"{input_spec.features}: {layout}; expected output {input_spec.expected_output()}; {cases}"
    levels = ", ".join(str(level) for level in input_spec.pyramid)
    return f"PFB levels {levels}; {cases}"


def input_specs(input_spec: InputSpec) -> list[FeatureSpec]:
    """The input tensors as feature specs relative to the reference size."""
    if isinstance(input_spec, BackboneInput):
        return [FeatureSpec(input_spec.channels, (1, 1))]
    if isinstance(input_spec, FusionBlockInput):
        return [input_spec.features]
    return list(input_spec.pyramid)


def example_inputs(input_spec: InputSpec, size: Size, batch: int = BATCH, seed: int = 0) -> tuple[Any, ...]:
    """Positional arguments of ``forward`` for one case: random normal tensors, reproducible.

    Backbones and fusion blocks take one tensor; a head takes one list of pyramid tensors.
    """
    generator = torch.Generator().manual_seed(seed)
    tensors = [torch.randn(batch, s.channels, *s.size(size), generator=generator) for s in input_specs(input_spec)]
    return (tensors,) if isinstance(input_spec, HeadInput) else (tensors[0],)


def first_samples(args: tuple[Any, ...], count: int = 1) -> tuple[Any, ...]:
    """The same forward arguments cut to the first ``count`` samples of the batch."""
    return tuple([t[:count] for t in a] if isinstance(a, list) else a[:count] for a in args)


def describe_input(input_spec: InputSpec, size: Size) -> str:
    """How a case reads in a message: ``input 33×67``, or the pyramid sizes over a crop."""
    if isinstance(input_spec, HeadInput):
        levels = ", ".join(_hw(s.size(size)) for s in input_spec.pyramid)
        return f"crop {_hw(size)} (pyramid {levels})"
    return f"input {_hw(output_size(size, input_specs(input_spec)[0].stride))}"


#: Every tensor in a forward result (tensors, tuples, lists, dicts, nested).
output_tensors = tensors_in


def _hw(size: Size) -> str:
    return f"{size[0]}×{size[1]}"
