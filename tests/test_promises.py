"""Promises beyond shapes (issue 20): dtype, finite values, inputs left alone, valid defaults,
sizes, batch > 1 and export. Each lie is a plugin of ``pyfu-lying-plugins``, installed for real
with pip; the kit fails the check for the promise it breaks, naming it, the registry refuses a
broken default, and ``pyfu export`` names the plugin that pins the batch."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import torch
from torch import nn

from pyfu_registry.conformance import run_checks
from pyfu_registry.contracts import Expect, output_breaches
from pyfu_registry.errors import PluginError
from pyfu_registry.exportable import missing_onnx
from pyfu_registry.graph.guard import ContractBroken, ContractGuard, attach_guard, first_nonfinite
from pyfu_registry.registry import get_registry
from pyfu_registry.specs import FeatureSpec
from thirdparty_packages import activated

if TYPE_CHECKING:
    from thirdparty_packages import InstalledPackage, PyfuCli

pytest_plugins = ["thirdparty_packages"]

DIST = "pyfu-lying-plugins"
ROOT = Path(__file__).parent.parent

#: lie -> (the check it fails, a fragment of the message with the numbers)
KIT_LIES = {
    "float64_lidar": ("output_dtype", "pyramid[0]: dtype float64, expected float32 (the input's dtype)"),
    "nan_block": ("finite_outputs", "output: 32 of 9248 values are not finite (NaN or inf) for a finite input "
                                    "(input 17×17)"),
    "inplace_block": ("inputs_unchanged", "forward modified its input in place: train mode, input 17×17: input "
                                          "tensor 0 (2×24×17×17) was written in place (version counter 0 → 1)"),
    "fixed_pool_lidar": ("output_shapes", "pyramid[2]: declared 32ch@8x16 → 3×4 for input 20×50, got 32 channels "
                                          "5×5"),
    "batch_one_block": ("output_shapes", "output: batch of 2 in, batch of 1 out"),
}


@pytest.fixture
def lying_plugins(lying_plugins_site: InstalledPackage):
    with activated(lying_plugins_site):
        yield lying_plugins_site


@pytest.mark.parametrize("lie", sorted(KIT_LIES))
def test_the_kit_fails_the_check_of_the_broken_promise(lie: str, lying_plugins: InstalledPackage) -> None:
    info = get_registry().lookup(lie)
    report = run_checks(info, skip=["export"])
    check, numbers = KIT_LIES[lie]
    failed = {r.name: r.message for r in report.failures}
    assert check in failed, str(report)
    assert numbers in failed[check], failed[check]
    if lie == "inplace_block":  # in-place is said in those words, and blamed on nothing else
        assert set(failed) == {"inputs_unchanged"}, failed


def test_check_plugin_cli_names_the_broken_promise(lying_plugins_site: InstalledPackage, pyfu_cli: PyfuCli) -> None:
    done = pyfu_cli("check-plugin", "inplace_block", "--skip", "export", packages=(lying_plugins_site,))
    assert done.returncode == 1, done.stdout + done.stderr
    assert "FAIL  inputs_unchanged     forward modified its input in place" in done.stdout
    assert "Traceback" not in done.stdout + done.stderr
    assert "input: 24ch@2x4" in done.stdout  # what the checks fed it


# -- defaults ----------------------------------------------------------------------------
def test_a_default_that_breaks_its_bound_is_a_broken_plugin(lying_plugins: InstalledPackage) -> None:
    registry = get_registry()
    broken = [b for b in registry.broken if b.plugin == "zero_depth_lidar"]
    assert len(broken) == 1 and "depth = 0: Input should be greater than or equal to 1" in broken[0].error
    with pytest.raises(PluginError, match=r"lidar_backbone 'zero_depth_lidar' failed to load: .*depth = 0"):
        registry.get("lidar_backbone", "zero_depth_lidar")
    assert registry.find("fixed_pool_lidar")  # the rest of the distribution loads


@pytest.mark.slow
def test_doctor_and_recipe_validate_say_why(lying_plugins_site: InstalledPackage, pyfu_cli: PyfuCli) -> None:
    doctor = pyfu_cli("plugins", "doctor", packages=(lying_plugins_site,))
    assert doctor.returncode == 1
    assert "ZeroDepthLidar.Params() defaults are invalid: depth = 0: Input should be greater than or equal to 1" \
        in doctor.stdout + doctor.stderr
    done = pyfu_cli("recipe", "validate", str(ROOT / "recipes" / "demo_lidar_only.yaml"), "--set",
                    "model.lidar_backbone={name: zero_depth_lidar}", packages=(lying_plugins_site,))
    assert done.returncode == 2, done.stdout + done.stderr
    assert ("model.lidar_backbone.name: lidar_backbone 'zero_depth_lidar' failed to load: bad_defaults = "
            "pyfu_lying_plugins.bad_defaults [ZeroDepthLidar]") in done.stderr, done.stderr
    assert "depth = 0: Input should be greater than or equal to 1" in done.stderr and "Traceback" not in done.stderr


# -- the guard's dtype and finiteness ---------------------------------------------------------
class Scale(nn.Module):
    def __init__(self, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.conv = nn.Conv2d(4, 4, 1)
        self.dtype = dtype

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv(x)
        return out if self.dtype is None else out.to(self.dtype)


def guarded(module: nn.Module, mode: str = "first") -> nn.Module:
    return attach_guard(module, ContractGuard("fusion_block", "test:scale", "model.late_fusion.block",
                                              FeatureSpec(4, (1, 1)), mode))


def test_the_guard_takes_the_autocast_dtype_and_refuses_float64() -> None:
    x = torch.randn(2, 4, 5, 7)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert guarded(Scale())(x).dtype == torch.bfloat16  # a bf16 region: bf16 out is kept
    with pytest.raises(ContractBroken, match=r"test:scale \(fusion_block at model\.late_fusion\.block\).*\n- output: "
                                             r"dtype float64, expected float32 \(the input's dtype\)"):
        guarded(Scale(torch.float64))(x)


def test_the_guard_checks_finiteness_only_for_finite_inputs() -> None:
    x = torch.randn(1, 4, 5, 7)
    x[0, 0, 0, 0] = float("nan")
    guarded(Scale())(x)  # NaN in, NaN out: not the module's fault
    assert Expect.of(x).finite is False
    bad = torch.full((1, 4, 5, 7), float("inf"))
    assert [str(b) for b in output_breaches("fusion_block", FeatureSpec(4, (1, 1)), bad, (5, 7), "input 5×7", 1,
                                            Expect.of(torch.zeros(1, 4, 5, 7)))] == [
        "output: 140 of 140 values are not finite (NaN or inf) for a finite input"]


class Diverging(nn.Module):
    """Finite on its first call, NaN from the second on."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        return x * (float("nan") if self.calls > 1 else 1.0)


def test_first_nonfinite_names_the_first_plugin_whose_output_went_non_finite() -> None:
    first, second = guarded(Diverging()), guarded(Scale())
    model = nn.Sequential(first, second)
    x = torch.randn(1, 4, 5, 7)
    model(x)  # checked, finite
    assert not bool(model(x).isfinite().all())  # the size was checked: the guard lets it pass
    message = first_nonfinite(model, lambda: model(x))
    assert message is not None and message.startswith("plugin test:scale (fusion_block at model.late_fusion.block) "
                                                       "gave the first non-finite output, from a finite input")
    assert first_nonfinite(nn.Sequential(guarded(Scale())), lambda: None) is None


# -- export ---------------------------------------------------------------------------------
needs_onnx = pytest.mark.skipif(missing_onnx() is not None, reason="the export extra is not installed")


@needs_onnx
def test_the_export_check_names_a_pinned_batch(lying_plugins: InstalledPackage) -> None:
    result = run_checks(get_registry().lookup("pinned_batch_lidar"), checks=["export"]).results[0]
    assert not result.passed
    assert result.message.startswith("not exportable: torch.export with a dynamic batch: the batch dimension is not "
                                     "dynamic: the code fixes it to 2"), result.message


def test_without_onnx_the_export_check_is_skipped_saying_why(monkeypatch: pytest.MonkeyPatch) -> None:
    import pyfu_registry.exportable as exportable

    monkeypatch.setattr(exportable, "missing_onnx", lambda: "onnxruntime")
    report = run_checks(get_registry().lookup("irb"), checks=["export"])
    assert report.passed and report.skipped and report.results[0].line().startswith(
        "SKIP  export               skipped: onnxruntime is not installed (pip install -e '.[export]'")
    assert report.summary().endswith("0 passed, 0 failed, 1 skipped")


@needs_onnx
@pytest.mark.slow
def test_pyfu_export_names_the_plugin_that_pins_the_batch(lying_plugins_site: InstalledPackage, pyfu_cli: PyfuCli,
                                                         tmp_path: Path) -> None:
    out = tmp_path / "pinned.onnx"
    done = pyfu_cli("export", str(ROOT / "recipes" / "demo_lidar_only.yaml"), "--set",
                    "model.lidar_backbone={name: pinned_batch_lidar}", "--no-camera", "--no-optimize", "--out",
                    str(out), packages=(lying_plugins_site,))
    assert done.returncode == 2, done.stdout + done.stderr
    assert "Traceback" not in done.stderr and "torch.onnx" not in done.stdout + done.stderr
    assert (f"lidar_backbone plugin '{DIST}:pinned_batch_lidar' (model.lidar_backbone) cannot be exported to ONNX: "
            f"torch.export with a dynamic batch: the batch dimension is not dynamic") in done.stderr, done.stderr
    assert f"the exporter's log: {out}.log" in done.stderr and len(done.stderr.splitlines()) <= 6, done.stderr
    assert not out.exists() and (tmp_path / "pinned.onnx.log").stat().st_size > 0


# -- docs gaps found on the way ---------------------------------------------------------------
def test_a_late_fusion_block_problem_is_reported_once() -> None:
    from pyfu_registry.errors import RecipeError
    from pyfu_registry.graph import validate_recipe
    from pyfu_registry.recipe import load_recipe

    recipe = load_recipe(ROOT / "recipes" / "demo_cpu.yaml", ["model.late_fusion.block={name: irb, params: {x: 1}}"])
    with pytest.raises(RecipeError) as caught:
        validate_recipe(recipe)  # both late-fusion modules resolve the one block
    assert [p.path for p in caught.value.problems] == ["model.late_fusion.block.params.x"]


class Halving(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.mul_(0.5)


def test_the_guard_refuses_an_input_written_in_place_and_runs_under_inference_mode() -> None:
    with pytest.raises(ContractBroken, match=r"test:scale .* modified its input in place:\n- input tensor 0 was "
                                             r"written during forward"):
        guarded(Halving())(torch.randn(1, 4, 5, 7))
    with torch.inference_mode():  # inference tensors have no version counter: nothing to compare, no error
        assert guarded(Scale())(torch.randn(1, 4, 5, 7)).shape == (1, 4, 5, 7)
