"""The typed ports (``specs``) and each kind's promise (``contracts``) by hand: every axis, the
batch, the dtype and partly non-finite outputs are each checked on their own, with the numbers
in the message."""

from __future__ import annotations

import pytest
import torch

from pyfu_registry.contracts import (Breach, Expect, backbone_spec_breaches, declared_outputs, fusion_block_spec_breaches,
                                     head_spec_breaches, named_outputs, output_breaches, spec_breaches,
                                     tensor_breaches, tensors_in)
from pyfu_registry.interfaces import BackboneFeatures
from pyfu_registry.specs import (BackboneInput, BackboneSpec, Crop, FeatureSpec, FusionBlockInput, HeadInput, HeadSpec,
                                 implied_stride, output_size)

# --- specs ----------------------------------------------------------------------------------


def test_output_size_takes_the_ceil_per_axis() -> None:
    assert output_size((33, 67), (2, 4)) == (17, 17)
    assert output_size((32, 64), (4, 2)) == (8, 32)
    assert output_size((1, 1), (8, 32)) == (1, 1)
    assert FeatureSpec(3, (2, 8)).size((45, 485)) == (23, 61)


def test_implied_stride_per_axis_and_ratios() -> None:
    assert implied_stride((32, 64), (16, 16)) == "2x4"
    assert implied_stride((33, 67), (17, 17)) == "2x4"
    assert implied_stride((10, 10), (6, 10)) == "1.67x1"  # no integer stride gives 6 of 10
    assert implied_stride((8, 8), (0, 8)) == "infx1"


def test_feature_spec_checks_and_normalises() -> None:
    assert FeatureSpec(8, (2, 4)).stride == (2, 4) and str(FeatureSpec(8, (2, 4))) == "8ch@2x4"
    assert FeatureSpec(1) == FeatureSpec(1, (1, 1))
    assert FeatureSpec(2, [3, 5]).stride == (3, 5) and isinstance(FeatureSpec(2, [3, 5]).stride, tuple)
    for bad in ({"channels": 0}, {"channels": 2, "stride": (0, 1)}, {"channels": 2, "stride": (1, 0)},
                {"channels": 2, "stride": (1, 1, 1)}):
        with pytest.raises(ValueError):
            FeatureSpec(**bad)


def test_block_input_head_input_and_backbone_spec() -> None:
    block = FusionBlockInput(FeatureSpec(48, (2, 8)), 36, primary_channels=24)
    assert block.expected_output() == FeatureSpec(36, (2, 8))
    assert FusionBlockInput(FeatureSpec(48), 5).primary_channels is None
    assert HeadInput([FeatureSpec(4)]).pyramid == (FeatureSpec(4),)
    spec = BackboneSpec([FeatureSpec(4, (2, 2))], FeatureSpec(8), FeatureSpec(3))
    assert spec.pyramid == (FeatureSpec(4, (2, 2)),) and isinstance(spec.pyramid, tuple)
    assert HeadSpec(FeatureSpec(4)).late_fusion is False


def test_crop_checks_and_fits_on_each_edge() -> None:
    crop = Crop(2, 3, 4, 5)
    assert crop.size == (4, 5)
    assert crop.fits((6, 8)) and not crop.fits((5, 8)) and not crop.fits((6, 7))
    assert Crop(0, 0, 1, 1).fits((1, 1))
    for bad in ((-1, 0, 1, 1), (0, -1, 1, 1), (0, 0, 0, 1), (0, 0, 1, 0)):
        with pytest.raises(ValueError, match="invalid crop"):
            Crop(*bad)


# --- static promises ------------------------------------------------------------------------

PYRAMID = (FeatureSpec(4, (2, 2)), FeatureSpec(8, (4, 4)))


def test_backbone_spec_promises() -> None:
    given = BackboneInput(5, 3)
    good = BackboneSpec(PYRAMID, FeatureSpec(8), FeatureSpec(3))
    assert backbone_spec_breaches(good, given) == [] and spec_breaches("lidar_backbone", good, given) == []
    assert [str(b) for b in backbone_spec_breaches("spec", given)] == [
        "result: a backbone's output_spec must return BackboneSpec, got str"]
    assert backbone_spec_breaches(BackboneSpec((), FeatureSpec(8), FeatureSpec(3)), given) == [
        Breach("pyramid", "declares no encoder taps")]
    for coarse in (FeatureSpec(8, (1, 4)), FeatureSpec(8, (4, 1))):  # finer on either axis alone
        (breach,) = backbone_spec_breaches(BackboneSpec((PYRAMID[0], coarse), FeatureSpec(8), FeatureSpec(3)), given)
        assert breach.port == "pyramid[1]" and f"stride {coarse.stride} is finer than pyramid[0] (2, 2)" in breach.message
    assert backbone_spec_breaches(BackboneSpec(PYRAMID, FeatureSpec(8), FeatureSpec(4)), given) == [
        Breach("logits", "declared 4 channels for num_classes=3")]
    assert spec_breaches("camera_backbone", BackboneSpec(PYRAMID, FeatureSpec(8), FeatureSpec(4)), given)


def test_fusion_block_and_head_spec_promises() -> None:
    given = FusionBlockInput(FeatureSpec(12, (2, 4)), 6)
    assert fusion_block_spec_breaches(FeatureSpec(6, (2, 4)), given) == []
    for wrong in (FeatureSpec(7, (2, 4)), FeatureSpec(6, (1, 4)), FeatureSpec(6, (2, 2)), "6ch"):
        (breach,) = spec_breaches("fusion_block", wrong, given)
        assert breach.port == "output" and "keeps the grid and emits out_channels (6ch@2x4)" in breach.message
    head_in = HeadInput(PYRAMID)
    assert head_spec_breaches(HeadSpec(FeatureSpec(5, (2, 2))), head_in) == []
    assert head_spec_breaches(FeatureSpec(5, (2, 2)), head_in)[0].message.endswith("got FeatureSpec")
    for stride in ((4, 4), (2, 4), (4, 2)):
        assert spec_breaches("head", HeadSpec(FeatureSpec(5, stride)), head_in) == [
            Breach("features", f"declared stride {stride}, the finest pyramid level has (2, 2)")]


# --- runtime promises -----------------------------------------------------------------------

def test_declared_and_named_outputs() -> None:
    spec = BackboneSpec(PYRAMID, FeatureSpec(8), FeatureSpec(3))
    assert list(declared_outputs(spec)) == ["pyramid[0]", "pyramid[1]", "final", "logits"]
    assert declared_outputs(HeadSpec(FeatureSpec(5))) == {"features": FeatureSpec(5)}
    assert declared_outputs(FeatureSpec(5)) == {"output": FeatureSpec(5)}
    with pytest.raises(TypeError, match="output_spec returned str"):
        declared_outputs("x")
    a, b, c, d = (torch.zeros(1) for _ in range(4))
    assert named_outputs("lidar_backbone", BackboneFeatures((a, b), c, d)) == {
        "pyramid[0]": a, "pyramid[1]": b, "final": c, "logits": d}
    assert named_outputs("camera_backbone", ([a], c, d))["final"] is c  # a plain triple is read too
    assert named_outputs("head", a) == {"features": a} and named_outputs("fusion_block", a) == {"output": a}
    for bad in ((a, c), (a, c, d), [[a], c]):
        with pytest.raises(TypeError, match="not BackboneFeatures"):
            named_outputs("lidar_backbone", bad)


def test_tensor_breaches_check_each_axis_the_batch_and_the_dtype() -> None:
    spec = FeatureSpec(4, (2, 4))  # over 8 x 16: 4 x 4
    good = torch.zeros(2, 4, 4, 4)
    assert tensor_breaches("output", spec, good, (8, 16), "input 8×16", batch=2) == []
    assert tensor_breaches("output", spec, [good], (8, 16), "x") == [Breach("output", "expected a tensor, got list")]
    (three_d,) = tensor_breaches("output", spec, torch.zeros(4, 4, 4), (8, 16), "input 8×16")
    assert "got a 3-d tensor (4, 4, 4) for input 8×16" in three_d.message
    channels = tensor_breaches("output", spec, torch.zeros(2, 5, 4, 4), (8, 16), "input 8×16")
    assert channels == [Breach("output", "declared 4ch@2x4 → 4×4 for input 8×16, got 5 channels 4×4")]
    height = tensor_breaches("output", spec, torch.zeros(2, 4, 8, 4), (8, 16), "input 8×16")
    assert height[0].message.endswith("got 4 channels 8×4 (stride 1x4 instead of 2x4)")
    width = tensor_breaches("output", spec, torch.zeros(2, 4, 4, 8), (8, 16), "input 8×16")
    assert width[0].message.endswith("got 4 channels 4×8 (stride 2x2 instead of 2x4)")
    assert tensor_breaches("output", spec, good, (8, 16), "x", batch=3) == [
        Breach("output", "batch of 3 in, batch of 2 out")]
    assert tensor_breaches("output", spec, good, (8, 16), "x") == []  # batch unchecked when not given
    integer = tensor_breaches("output", spec, good.long(), (8, 16), "x", expect=Expect((torch.int64,), True))
    assert integer == [Breach("output", "expected a floating-point tensor, got torch.int64")]


def test_value_promises_dtype_and_partly_non_finite() -> None:
    spec = FeatureSpec(2)
    out = torch.zeros(1, 2, 2, 2)
    expect = Expect((torch.float32,), finite=True)
    assert tensor_breaches("output", spec, out, (2, 2), "x", expect=expect) == []
    (dtype,) = tensor_breaches("output", spec, out.double(), (2, 2), "x", expect=expect)
    assert dtype.message.startswith("dtype float64, expected float32 (the input's dtype): compute in the input's dtype")
    under = Expect((torch.bfloat16, torch.float32), True)
    assert "expected bfloat16 or float32 (the input's dtype under autocast)" in \
        tensor_breaches("output", spec, out.half(), (2, 2), "x", expect=under)[0].message
    partly = out.clone()
    partly[0, 1, 1, 0] = float("inf")
    assert tensor_breaches("output", spec, partly, (2, 2), "x", expect=expect) == [
        Breach("output", "1 of 8 values are not finite (NaN or inf) for a finite input")]
    assert tensor_breaches("output", spec, partly, (2, 2), "x", expect=Expect((torch.float32,))) == []
    assert tensor_breaches("output", spec, partly.double(), (2, 2), "x") == []  # nothing asked beyond shapes


def test_expect_of_the_inputs() -> None:
    x = torch.zeros(2, 3)
    assert Expect.of(x) == Expect((torch.float32,), True)
    assert Expect.of(x, finite=False) == Expect((torch.float32,), False)
    nan = x.clone()
    nan[1, 2] = float("nan")
    assert Expect.of([x, nan]) == Expect((torch.float32,), False)  # one input partly non-finite
    assert Expect.of([x.double(), x]).dtypes == (torch.float64,)  # the first floating input's dtype
    assert Expect.of(torch.zeros(2, dtype=torch.long)) == Expect()
    assert Expect.of(torch.zeros(2, device="meta")) == Expect((torch.float32,), False)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert Expect.of(x).dtypes == (torch.bfloat16, torch.float32)
    assert Expect((torch.bfloat16, torch.float32)).describe() == "bfloat16 or float32"


def test_tensors_in_nested_results() -> None:
    a, b, c = torch.zeros(1), torch.ones(1), torch.full((1,), 2.0)
    assert [t.item() for t in tensors_in({"x": [a, (b, "s")], "y": c})] == [0.0, 1.0, 2.0]
    assert tensors_in("text") == [] and tensors_in(a)[0] is a


def test_backbone_output_breaches() -> None:
    spec = BackboneSpec((FeatureSpec(4, (2, 2)),), FeatureSpec(8), FeatureSpec(3))
    tap, final, logits = torch.zeros(2, 4, 4, 4), torch.zeros(2, 8, 8, 8), torch.zeros(2, 3, 8, 8)
    assert output_breaches("lidar_backbone", spec, BackboneFeatures((tap,), final, logits), (8, 8), "x", 2) == []
    plain = output_breaches("lidar_backbone", spec, ((tap,), final, logits), (8, 8), "x", 2)
    assert [b.port for b in plain] == ["result"]
    assert output_breaches("lidar_backbone", spec, "x", (8, 8), "x") == [Breach("result", "forward returned str; return "
                           "pyfu_registry.interfaces.BackboneFeatures(pyramid, final, logits)")]
    two = output_breaches("camera_backbone", spec, BackboneFeatures((tap, tap), final, logits), (8, 8), "x", 2)
    assert two == [Breach("pyramid", "declared 1 taps, got 2")]
    listed = output_breaches("lidar_backbone", spec, BackboneFeatures([tap], final, logits), (8, 8), "x", 2)
    assert listed == [Breach("pyramid", "a tuple of tensors, got a list")]
    wrong_final = output_breaches("lidar_backbone", spec, BackboneFeatures((tap,), final[:, :7], logits), (8, 8), "x", 2)
    assert [b.port for b in wrong_final] == ["final"]
    wrong_logits = output_breaches("lidar_backbone", spec, BackboneFeatures((tap,), final, logits[:1]), (8, 8), "x", 2)
    assert wrong_logits == [Breach("logits", "batch of 2 in, batch of 1 out")]
    wrong_tap = output_breaches("lidar_backbone", spec, BackboneFeatures((tap[..., :3],), final, logits), (8, 8), "x")
    assert [b.port for b in wrong_tap] == ["pyramid[0]"]


def test_block_and_head_output_breaches() -> None:
    assert output_breaches("fusion_block", FeatureSpec(3, (2, 2)), torch.zeros(1, 3, 2, 2), (4, 4), "x", 1) == []
    assert [b.port for b in output_breaches("fusion_block", FeatureSpec(3, (2, 2)), torch.zeros(1, 3, 2, 3),
                                            (4, 4), "x")] == ["output"]
    assert output_breaches("head", HeadSpec(FeatureSpec(5)), torch.zeros(2, 5, 4, 4), (4, 4), "x", 2) == []
    nan = torch.zeros(2, 5, 4, 4)
    nan[1, 4, 3, 3] = float("nan")
    assert output_breaches("head", HeadSpec(FeatureSpec(5)), nan, (4, 4), "x", 2, Expect((torch.float32,), True)) == [
        Breach("features", "1 of 160 values are not finite (NaN or inf) for a finite input")]
