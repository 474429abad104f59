"""Conformance kit: every installed plugin passes; deliberately broken plugins fail the check for
the promise they break, with the numbers; the CLI and the pytest plugin report the same."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import pytest
import torch
import torch.nn.functional as F
from pydantic import ConfigDict
from torch import nn

from pyfu_registry.cli.main import main
from pyfu_registry.conformance import CHECKS, ConformanceReport, run_checks
from pyfu_registry.errors import PluginError
from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import BackboneFeatures, FusionBlock, LidarBackbone, PluginParams
from pyfu_registry.registry import PluginInfo, Registry, Source, get_registry
from pyfu_registry.specs import BackboneInput, BackboneSpec, FeatureSpec, FusionBlockInput

if TYPE_CHECKING:
    from thirdparty_packages import InstalledPackage

pytest_plugins = ["pytester", "thirdparty_packages"]

@pytest.mark.parametrize("info", get_registry().all(), ids=lambda i: i.qualified_name)
def test_every_installed_plugin_conforms(info: PluginInfo) -> None:
    if info.kind == "logger" and info.name in ("tensorboard", "mlflow"):  # the built-ins' optional extras
        pytest.importorskip(info.name, reason=f'needs the {info.name} extra: pip install -e ".[{info.name}]"')
    report = run_checks(info, skip=["export"])  # with the plugin's conformance_params, else its defaults
    assert report.passed, str(report)
    kind_checks = {"backbone_features"} if info.kind.endswith("backbone") else set()
    logger_checks = {"logger_session", "logger_early_close"}
    if info.kind == "logger":  # no tensors: its parameter schema and a whole session
        assert {r.name for r in report.results} == {"params_schema"} | logger_checks
        return
    assert {r.name for r in report.results} == set(CHECKS) - {"backbone_features", "export"} - logger_checks | kind_checks


@pytest.mark.exhaustive  # 26 min for the 11 built-ins on a loaded 2-core machine: run with -m exhaustive
@pytest.mark.parametrize("info", [i for i in get_registry().all() if i.kind != "logger"], ids=lambda i: i.qualified_name)
def test_every_installed_plugin_exports(info: PluginInfo) -> None:
    report = run_checks(info, checks=["export"])  # seconds to tens of seconds each: the ONNX conversion
    assert report.passed, str(report)


def fast(plugin: Any, *args: Any, **options: Any) -> ConformanceReport:
    """Every check but the slow ``export`` (which its own tests and the one above run)."""
    return run_checks(plugin, *args, skip=["export"], **options)


# -- deliberately broken plugins -------------------------------------------------------
class Width(PluginParams):
    width: int = 8


class GoodFusion(FusionBlock[Width]):
    """A correct fusion block; the broken ones below change one thing each."""

    name = "good_fusion"
    Params = Width

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return nn.Sequential(nn.Conv2d(input_spec.features.channels, params.width, 3, padding=1),
                             nn.BatchNorm2d(params.width), nn.ReLU(),
                             nn.Conv2d(params.width, input_spec.out_channels, 1))


class FloorFusion(GoodFusion):
    """A stride-2 conv and a x2 upsample: even sizes survive, odd ones lose a pixel."""

    name = "floor_fusion"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return nn.Sequential(nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 2, stride=2),
                             nn.Upsample(scale_factor=2))


class UnusedLayerNet(nn.Module):
    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.body = nn.Conv2d(in_ch, out_ch, 1)
        self.forgotten = nn.Conv2d(out_ch, out_ch, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class UnusedLayerFusion(GoodFusion):
    name = "unused_layer_fusion"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return UnusedLayerNet(input_spec.features.channels, input_spec.out_channels)


class StubbornBatchNorm(nn.BatchNorm2d):
    """Ignores eval(): keeps batch statistics, and updates its running statistics, always."""

    def train(self, mode: bool = True) -> StubbornBatchNorm:
        return super().train(True)


class StubbornFusion(GoodFusion):
    name = "stubborn_fusion"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return nn.Sequential(nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 1),
                             StubbornBatchNorm(input_spec.out_channels))


class AlwaysDropout(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.dropout(x, 0.5, training=True)


class DropoutFusion(GoodFusion):
    name = "dropout_fusion"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return nn.Sequential(nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 1), AlwaysDropout())


class BatchMean(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x - x.mean(dim=0, keepdim=True)


class BatchMeanFusion(GoodFusion):
    name = "batch_mean_fusion"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return nn.Sequential(nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 1), BatchMean())


class HiddenStateNet(nn.Module):
    """Its offset is a non-persistent buffer: it never reaches the state_dict."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.body = nn.Conv2d(in_ch, out_ch, 1)
        self.register_buffer("offset", torch.randn(1, out_ch, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + self.offset


class HiddenStateFusion(GoodFusion):
    name = "hidden_state_fusion"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return HiddenStateNet(input_spec.features.channels, input_spec.out_channels)


class Float32Only(nn.Module):
    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.body = nn.Conv2d(in_ch, out_ch, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.body(x)
        if y.dtype != torch.float32:
            raise TypeError(f"expected float32 features, got {y.dtype}")
        return y


class Float32Fusion(GoodFusion):
    name = "float32_fusion"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        return Float32Only(input_spec.features.channels, input_spec.out_channels)


class LaxParams(PluginParams):
    model_config = ConfigDict(extra="ignore")
    width: int = 8


class LaxFusion(GoodFusion):
    name = "lax_fusion"
    Params = LaxParams  # type: ignore[assignment]


class HalfStrideSpec(GoodFusion):
    """Declares a grid of its own instead of keeping the input's."""

    name = "half_stride_spec"

    def output_spec(self, params: Width, input_spec: FusionBlockInput) -> FeatureSpec:
        return FeatureSpec(input_spec.out_channels, (1, 1))


class TinyNet(nn.Module):
    """Taps at strides (2,4), (4,8), (8,8); decoder = first tap; logits upsampled."""

    def __init__(self, in_ch: int, classes: int, taps: int = 3, plain_tuple: bool = False) -> None:
        super().__init__()
        strides = [(2, 4), (2, 2), (2, 1)][:taps]
        chans = [in_ch, 8, 16, 32][:taps + 1]
        self.stages = nn.ModuleList(nn.Conv2d(i, o, 3, s, 1) for i, o, s in zip(chans, chans[1:], strides))
        self.classifier = nn.Conv2d(8, classes, 1)
        self.plain_tuple = plain_tuple

    def forward(self, x: torch.Tensor) -> Any:
        taps, f = [], x
        for stage in self.stages:
            f = stage(f)
            taps.append(f)
        logits = F.interpolate(self.classifier(taps[0]), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return (tuple(taps), taps[0], logits) if self.plain_tuple else BackboneFeatures(tuple(taps), taps[0], logits)


class WrongStrideLidar(LidarBackbone[PluginParams]):
    """Declares the last tap at (8, 16) but its third stage keeps columns: (8, 8)."""

    name = "wrong_stride_lidar"
    taps = 3
    plain_tuple = False

    def output_spec(self, params: PluginParams, input_spec: BackboneInput) -> BackboneSpec:
        return BackboneSpec((FeatureSpec(8, (2, 4)), FeatureSpec(16, (4, 8)), FeatureSpec(32, (8, 16))),
                            FeatureSpec(8, (2, 4)), FeatureSpec(input_spec.num_classes, (1, 1)))

    def build(self, params: PluginParams, input_spec: BackboneInput) -> nn.Module:
        return TinyNet(input_spec.channels, input_spec.num_classes, self.taps, self.plain_tuple)


class TwoTapLidar(WrongStrideLidar):
    name = "two_tap_lidar"
    taps = 2


class PlainTupleLidar(WrongStrideLidar):
    name = "plain_tuple_lidar"
    plain_tuple = True

    def output_spec(self, params: PluginParams, input_spec: BackboneInput) -> BackboneSpec:
        spec = super().output_spec(params, input_spec)
        return BackboneSpec(spec.pyramid[:2] + (FeatureSpec(32, (8, 8)),), spec.final, spec.logits)


def failing(report: ConformanceReport) -> dict[str, str]:
    return {r.name: r.message for r in report.failures}


def test_a_correct_plugin_passes_every_check() -> None:
    report = run_checks(GoodFusion)
    assert report.passed, str(report)


def test_wrong_declared_stride_fails_output_shapes_with_the_numbers() -> None:
    report = fast(WrongStrideLidar)
    failures = failing(report)
    assert set(failures) == SHAPES
    assert ("pyramid[2]: declared 32ch@8x16 → 5×5 for input 33×67, got 32 channels 5×9" in failures["output_shapes"])
    assert "pyramid[2]: declared 32ch@8x16 → 3×4 for input 20×50, got 32 channels 3×7" in failures["output_shapes"]


def test_floor_instead_of_ceil_fails_on_odd_sizes() -> None:
    failures = failing(fast(FloorFusion))
    assert "output_shapes" in failures
    assert "output: declared 16ch@2x4 → 17×17 for input 17×17, got 16 channels 16×16" in failures["output_shapes"]
    assert "10×13 for input 10×13, got 16 channels 10×12" in failures["output_shapes"]


def test_missing_taps_and_a_plain_tuple_fail_backbone_features() -> None:
    two = failing(fast(TwoTapLidar))
    assert "backbone_features" in two and "pyramid: declared 3 taps, got 2" in two["backbone_features"]
    assert "pyramid: declared 3 taps, got 2" in two["output_shapes"]
    plain = failing(fast(PlainTupleLidar))
    assert set(plain) == {"backbone_features"}, plain
    assert "forward returned tuple" in plain["backbone_features"]


SHAPES = {"output_shapes", "bf16_autocast"}


@pytest.mark.parametrize(("plugin", "check", "fragments", "also"), [
    (UnusedLayerFusion, "gradients", ["2 of 4 trainable parameters get no gradient", "forgotten.weight",
                                      "forgotten.bias"], set()),
    # a norm that stays in train mode also makes a sample depend on its batch
    (StubbornFusion, "freeze", ["1 submodule(s) are in train mode: 1", "1.running_mean: changed by up to",
                                "1.num_batches_tracked: [0] → [2]"], {"batch_independent"}),
    # randomness in eval mode breaks every comparison of eval outputs
    (DropoutFusion, "eval_deterministic", ["output: two eval forwards of one input differ by up to"],
     {"batch_independent", "state_dict"}),
    (BatchMeanFusion, "batch_independent",
     ["output: sample 0 of a batch of 2 differs from the batch-of-1 result by up to"], set()),
    (HiddenStateFusion, "state_dict", ["gives other eval outputs", "output: differs by up to"], set()),
    (Float32Fusion, "bf16_autocast", ["raised TypeError: expected float32 features, got torch.bfloat16"], set()),
    (LaxFusion, "params_schema", ["LaxParams accepted the unknown option {'no_such_option': 1}"], set()),
    (HalfStrideSpec, "static_spec", ["output: declared 16ch@1x1 for input 24ch@2x4 → 16 channels"], SHAPES),
])
def test_a_broken_promise_fails_its_own_check(plugin: type, check: str, fragments: list[str], also: set[str]) -> None:
    failures = failing(fast(plugin))
    assert check in failures, failures
    for fragment in fragments:
        assert fragment in failures[check]
    assert set(failures) == {check} | also, failures


def test_numbers_in_a_difference_message_are_real() -> None:
    message = failing(run_checks(DropoutFusion, checks=["eval_deterministic"]))["eval_deterministic"]
    difference = float(message.split("differ by up to ")[1].split(" ")[0])
    assert difference > 1e-3


# -- the API ---------------------------------------------------------------------------
class Exploding(GoodFusion):
    name = "exploding"

    def build(self, params: Width, input_spec: FusionBlockInput) -> nn.Module:
        raise RuntimeError("CUDA required")


def test_a_raising_plugin_fails_each_runtime_check_with_the_error() -> None:
    report = fast(Exploding)
    assert {"params_schema", "static_spec"} <= {r.name for r in report.results if r.passed}
    for result in report.failures:
        assert "raised RuntimeError: CUDA required" in result.message
        assert "Traceback" in result.detail


def test_run_checks_takes_info_class_or_instance_params_sizes_and_names() -> None:
    info = get_registry().get("fusion_block", "irb")
    assert fast(info).plugin == "pyfu-registry:irb"
    report = run_checks(GoodFusion(), {"width": 3}, sizes=[(7, 9)], checks=["output_shapes", "gradients"])
    assert report.params == {"width": 3} and [r.name for r in report.results] == ["output_shapes", "gradients"]
    assert "input 4×3" in report.result("output_shapes").message  # 7×9 at stride (2, 4)
    with pytest.raises(PluginError, match="good_fusion: invalid parameters"):
        run_checks(GoodFusion, {"width": "wide"})
    with pytest.raises(PluginError, match="good_fusion: invalid parameters"):
        run_checks(GoodFusion, {"no_such_option": 1})
    with pytest.raises(ValueError, match="unknown conformance check 'speed'"):
        run_checks(GoodFusion, checks=["speed"])
    with pytest.raises(ValueError, match="does not apply to a fusion_block"):
        run_checks(GoodFusion, checks=["backbone_features"])


def test_report_is_json_ready_and_prints_one_line_per_check() -> None:
    report = fast(UnusedLayerFusion)
    data = json.loads(json.dumps(report.to_dict()))
    assert data["passed"] is False and data["kind"] == "fusion_block"
    lines = str(report).splitlines()
    assert len(lines) == len(report.results) + 2
    assert any(line.startswith("FAIL  gradients") for line in lines)
    assert lines[-1] == "unused_layer_fusion: 11 passed, 1 failed"


def test_the_global_rng_is_untouched() -> None:
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    run_checks(GoodFusion, checks=["gradients", "state_dict"])
    assert torch.equal(torch.rand(3), expected)


# -- pyfu check-plugin -----------------------------------------------------------------
def _module(*classes: type) -> Any:
    class Module:
        @staticmethod
        @hookimpl
        def pyfu_plugins() -> list[type]:
            return list(classes)
    return Module


def test_check_plugin_cli_exit_codes(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    registry = Registry()
    registry.register_module(_module(GoodFusion, UnusedLayerFusion), Source("test = test", "test-dist", "1.0"))
    monkeypatch.setattr("pyfu_registry.registry.get_registry", lambda: registry)  # check_cmd imports it per call

    assert main(["check-plugin", "good_fusion", "--skip", "export"]) == 0
    out = capsys.readouterr().out
    assert out.count("PASS") == 12 and "test-dist:good_fusion 1.0" in out

    assert main(["check-plugin", "test-dist:unused_layer_fusion", "--params", '{"width": 4}', "--skip", "export"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  gradients" in out and "forgotten.weight" in out and "11 passed, 1 failed" in out
    assert 'params: {"width": 4}' in out

    assert main(["check-plugin", "unused_layer_fusion", "--json", "--skip", "export"]) == 1
    assert json.loads(capsys.readouterr().out)["results"][0]["name"] == "params_schema"

    assert main(["check-plugin", "good_fusoin"]) == 2
    assert "did you mean 'good_fusion'" in capsys.readouterr().err
    assert main(["check-plugin", "good_fusion", "--params", "{width: 4}"]) == 2
    assert "--params is not valid JSON" in capsys.readouterr().err
    assert main(["check-plugin", "good_fusion", "--params", '{"widht": 4}']) == 2
    assert "test-dist:good_fusion: invalid parameters" in capsys.readouterr().err
    assert main(["check-plugin", "good_fusion", "--kind", "head"]) == 2
    assert "no head named 'good_fusion'" in capsys.readouterr().err
    assert main(["check-plugin", "good_fusion", "--skip", "speed"]) == 2
    assert "--skip: unknown conformance check 'speed'" in capsys.readouterr().err


# -- the pytest plugin -----------------------------------------------------------------
def test_without_the_option_the_pytest_plugin_adds_nothing(pytester: pytest.Pytester) -> None:
    pytester.makepyfile("def test_one():\n    pass\n")
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1)


def test_option_generates_one_item_per_plugin_and_check(pytester: pytest.Pytester) -> None:
    result = pytester.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=irb,pyfu-registry:brb_bb",
                                "--collect-only", "-q")
    lines = [line for line in result.outlines if line.startswith("pyfu-conformance::")]
    assert len(lines) == 2 * 13
    assert "pyfu-conformance::pyfu-registry:irb::gradients" in lines
    assert "pyfu-conformance::pyfu-registry:irb::export" in lines
    result = pytester.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=irb", "-k", "freeze or static_spec")
    result.assert_outcomes(passed=2, deselected=11)
    result = pytester.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=irb", "--pyfu-conformance-skip=export",
                                "--collect-only", "-q")
    assert len([line for line in result.outlines if line.startswith("pyfu-conformance::")]) == 12


def test_unknown_selection_is_a_usage_error(pytester: pytest.Pytester) -> None:
    result = pytester.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=no_such_dist")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*--pyfu-conformance=no_such_dist: no plugin named 'no_such_dist'*"])


def test_the_fixture_fails_a_test_with_the_report(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        """
        from torch import nn
        from pyfu_registry.interfaces import FusionBlock, PluginParams

        class Shrinking(FusionBlock[PluginParams]):
            name = "shrinking"

            def build(self, params, input_spec):
                return nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 3)

        def test_builtin(pyfu_conformance):
            assert pyfu_conformance("irb", {"repeats": 2}, checks=["output_shapes"]).passed

        def test_mine(pyfu_conformance):
            pyfu_conformance(Shrinking, skip=["export"])
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*output: declared 16ch@2x4 → 17×17 for input 17×17, got 16 channels 15×15*"])


def test_pytest_conformance_on_the_installed_distribution(example_plugins_site: InstalledPackage,
                                                          pytester: pytest.Pytester,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONPATH", str(example_plugins_site.site))
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--pyfu-conformance=pyfu-example-plugins",
                                           "--pyfu-conformance-skip=export")
    result.assert_outcomes(passed=37)  # tiny_lidar 13 checks, tiny_fusion 12, tiny_head 12


@pytest.mark.slow
def test_pytest_conformance_reports_broken_entry_points(example_plugins_site: InstalledPackage,
                                                        conflicting_plugins_site: InstalledPackage,
                                                        pytester: pytest.Pytester,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONPATH", str(conflicting_plugins_site.site))
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-q",
                                           "--pyfu-conformance=pyfu-conflicting-plugins",
                                           "--pyfu-conformance-skip=export")
    # its irb conforms but is shadowed by the built-in irb (issue 8: the kit reports the name conflict);
    # broken and future_lidar do not load
    result.assert_outcomes(passed=12, failed=3)
    result.stdout.fnmatch_lines(["*pyfu_missing_dependency*", "*targets plugin API version 99*"], consecutive=False)
    result.stdout.fnmatch_lines(["*shadowed by the built-in pyfu-registry:irb*"], consecutive=False)
