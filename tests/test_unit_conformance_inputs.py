"""What the conformance kit feeds each kind, by hand: the default specs, the input in words
exactly as ``pyfu check-plugin`` prints it, the tensors' sizes by the ceil rule, the batch cut
to its first samples, and the same random inputs for the same seed."""

from __future__ import annotations

import pytest
import torch

from pyfu_registry.conformance.inputs import (BATCH, REFERENCE_SIZES, default_input_spec, describe_input,
                                              example_inputs, first_samples, input_specs, input_summary)
from pyfu_registry.specs import BackboneInput, FeatureSpec, FusionBlockInput, HeadInput


def test_the_default_specs_per_kind() -> None:
    assert default_input_spec("lidar_backbone") == BackboneInput(channels=5, num_classes=7)
    assert default_input_spec("camera_backbone") == BackboneInput(channels=3, num_classes=7)
    assert default_input_spec("fusion_block") == FusionBlockInput(FeatureSpec(24, (2, 4)), 16, 8)
    assert default_input_spec("head") == HeadInput((FeatureSpec(16, (2, 4)), FeatureSpec(24, (4, 8)),
                                                    FeatureSpec(32, (8, 16))))
    assert default_input_spec("logger") is None
    with pytest.raises(ValueError, match="unknown plugin kind 'neck'"):
        default_input_spec("neck")
    assert REFERENCE_SIZES == ((33, 67), (20, 50)) and BATCH == 2


def test_the_input_in_words_for_each_kind() -> None:
    sizes = REFERENCE_SIZES
    assert input_summary(default_input_spec("lidar_backbone"), sizes) == (
        "5-channel image, num_classes 7; input 33×67 and input 20×50")
    assert input_summary(default_input_spec("fusion_block"), sizes) == (
        "24ch@2x4: channels 0-7 primary, 8-23 aligned secondary; expected output 16ch@2x4; input 17×17 and "
        "input 10×13")
    one = FusionBlockInput(FeatureSpec(6, (1, 1)), 4)
    assert input_summary(one, sizes[:1]).startswith("6ch@1x1: one tensor; ")
    assert input_summary(default_input_spec("head"), sizes[1:]) == (
        "PFB levels 16ch@2x4, 24ch@4x8, 32ch@8x16; crop 20×50 (pyramid 10×13, 5×7, 3×4)")
    assert input_summary(None, sizes).startswith("a stage run's parameters and recipe")


def test_inputs_are_sized_by_the_ceil_rule_and_a_head_gets_one_list() -> None:
    (image,) = example_inputs(default_input_spec("camera_backbone"), (33, 67))
    assert image.shape == (2, 3, 33, 67)
    (block,) = example_inputs(default_input_spec("fusion_block"), (33, 67), batch=3)
    assert block.shape == (3, 24, 17, 17)
    (levels,) = example_inputs(default_input_spec("head"), (20, 50))
    assert isinstance(levels, list) and [tuple(t.shape) for t in levels] == [(2, 16, 10, 13), (2, 24, 5, 7),
                                                                             (2, 32, 3, 4)]
    assert input_specs(default_input_spec("lidar_backbone")) == [FeatureSpec(5, (1, 1))]


def test_the_same_seed_gives_the_same_inputs_and_another_seed_others() -> None:
    spec = default_input_spec("head")
    a, b, c = (example_inputs(spec, (20, 50), seed=s)[0] for s in (0, 0, 1))
    assert all(torch.equal(x, y) for x, y in zip(example_inputs(spec, (20, 50))[0], a))  # seed 0 by default
    assert all(torch.equal(x, y) for x, y in zip(a, b)) and not torch.equal(a[0], c[0])
    assert not torch.equal(a[0][0], a[0][1])  # the samples of a batch differ


def test_first_samples_cut_tensors_and_lists_alike() -> None:
    levels = [torch.arange(6).reshape(3, 2), torch.arange(9).reshape(3, 3)]
    (cut,) = first_samples((levels,), 2)
    assert [t.shape[0] for t in cut] == [2, 2] and torch.equal(cut[1], levels[1][:2])
    (one,) = first_samples((torch.arange(4).reshape(4, 1),))
    assert one.tolist() == [[0]]


def test_a_case_in_words_names_the_input_or_the_crop_and_its_pyramid() -> None:
    assert describe_input(default_input_spec("lidar_backbone"), (33, 67)) == "input 33×67"
    assert describe_input(default_input_spec("fusion_block"), (33, 67)) == "input 17×17"
    assert describe_input(default_input_spec("head"), (33, 67)) == "crop 33×67 (pyramid 17×17, 9×9, 5×5)"
