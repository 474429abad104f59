"""The run-time guard: plugins that lie about their outputs stop `pyfu train` (exit 2, plugin named,
no traceback) before any stage trains; the guard checks on the first call and on new input sizes,
every call when asked, never when off, and stays out of tracing and export."""

from __future__ import annotations

from pathlib import Path
import pytest
import torch
from torch import nn

from pyfu_registry.contracts import declared_outputs
from pyfu_registry.graph import build_model, validate_recipe
from pyfu_registry.graph.guard import ContractBroken, ContractGuard, attach_guard, guards
from pyfu_registry.recipe import load_recipe
from pyfu_registry.specs import FeatureSpec
from thirdparty_packages import InstalledPackage, activated, run_pyfu
from train_fixtures import tiny_recipe_data, tiny_root, write_recipe  # noqa: F401  (fixtures)

DIST = "pyfu-lying-plugins"
pytest_plugins = ["thirdparty_packages"]


def lying_recipe(root: Path, tmp_path: Path, lie: str) -> dict:
    """The tiny three-stage recipe with one liar in it."""
    data = tiny_recipe_data(root, tmp_path / "run")
    if lie.endswith("_block"):
        data["model"]["fusion"]["levels"][1]["block"] = {"name": lie}
    else:
        data["model"]["lidar_backbone"] = {"name": lie}
    return data


LIES = {
    "wide_tap_lidar": ("model.lidar_backbone", "pyramid[0]: declared 64ch@2x4 → 8×32 for range image 16×128, "
                                               "got 32 channels 8×32"),
    "strided_tap_lidar": ("model.lidar_backbone", "pyramid[1]: declared 32ch@4x8 → 4×16 for range image 16×128, "
                                                  "got 32 channels 4×32 (stride 4x4 instead of 4x8)"),
    "shrinking_block": ("model.fusion.levels[1].block", "output: declared 24ch@2x8 → 5×4 for crop 10×32 (input 5×4), "
                                                        "got 24 channels 3×2 (stride 4x16 instead of 2x8)"),
    # beyond shapes (issue 20): dtype, finite values, inputs left alone, sizes, batch > 1
    "float64_lidar": ("model.lidar_backbone", "pyramid[0]: dtype float64, expected float32 (the input's dtype)"),
    "nan_block": ("model.fusion.levels[1].block", "output: 48 of 960 values are not finite (NaN or inf) for a "
                                                  "finite input"),
    "inplace_block": ("model.fusion.levels[1].block", "modified its input in place:\n- input tensor 0 was written"),
    "fixed_pool_lidar": ("model.lidar_backbone", "pyramid[2]: declared 32ch@8x16 → 2×8 for range image 16×128, "
                                                 "got 32 channels 5×5"),
    "batch_one_block": ("model.fusion.levels[1].block", "output: batch of 2 in, batch of 1 out"),  # the pre-flight's 2
}


def _assert_stopped(lie: str, code: int, err: str, run: Path) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    recipe_path, numbers = LIES[lie]
    assert f"plugin {DIST}:{lie} " in err and recipe_path in err
    assert numbers in err, err
    assert not list(run.rglob("checkpoint.pt"))  # nothing trained on the wrong tensors


@pytest.mark.parametrize("lie", sorted(LIES))
def test_pyfu_train_stops_a_lying_plugin_before_any_stage_trains(lie: str, lying_plugins_site: InstalledPackage,
                                                                 tiny_root: Path, tmp_path: Path, capsys) -> None:
    """``pyfu train`` in this process (the CLI's own ``main``): one row per lie, seconds each; the
    installed console script runs the same path in the test below."""
    from pyfu_registry.cli.main import main

    path = write_recipe(tmp_path / "liar.yaml", lying_recipe(tiny_root, tmp_path, lie))
    with activated(lying_plugins_site):
        assert main(["recipe", "validate", str(path)]) == 0, capsys.readouterr().err  # invisible to the static side
        capsys.readouterr()
        code = main(["train", str(path)])
    _assert_stopped(lie, code, capsys.readouterr().err, tmp_path / "run")


def test_the_installed_pyfu_command_stops_a_lying_plugin(lying_plugins_site: InstalledPackage, tiny_root: Path,
                                                         tmp_path: Path) -> None:
    path = write_recipe(tmp_path / "liar.yaml", lying_recipe(tiny_root, tmp_path, "batch_one_block"))
    done = run_pyfu("train", str(path), packages=(lying_plugins_site,))
    _assert_stopped("batch_one_block", done.returncode, done.stdout + done.stderr, tmp_path / "run")


@pytest.mark.slow
def test_a_loss_gone_nan_names_the_plugin_whose_output_went_non_finite_first(
        lying_plugins_site: InstalledPackage, tiny_root: Path, tmp_path: Path, capsys) -> None:
    from pyfu_registry.cli.main import main

    # late_nan_block passes the pre-flight (its first forward) and yields NaN from then on
    path = write_recipe(tmp_path / "liar.yaml", lying_recipe(tiny_root, tmp_path, "late_nan_block"))
    with activated(lying_plugins_site):
        code = main(["train", str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    assert "stage 'fusion': loss is nan at iteration " in err, err
    assert (f"plugin {DIST}:late_nan_block (fusion_block at model.fusion.levels[1].block) gave the first non-finite "
            f"output, from a finite input" in err), err
    assert "lower the learning rate" not in err


def test_the_guard_also_catches_the_lie_at_the_plugins_first_forward(lying_plugins_site: InstalledPackage,
                                                                     tiny_root: Path, tmp_path: Path) -> None:
    with activated(lying_plugins_site):
        path = write_recipe(tmp_path / "liar.yaml", lying_recipe(tiny_root, tmp_path, "wide_tap_lidar"))
        model = build_model(load_recipe(path))
        with pytest.raises(ContractBroken, match=rf"plugin {DIST}:wide_tap_lidar \(lidar_backbone at "
                                                 r"model\.lidar_backbone\)"):
            model.lidar_backbone(torch.randn(2, 5, 16, 128))
        off = build_model(load_recipe(path, ["model.guard=off"]))
        assert not guards(off)
        assert len(off.lidar_backbone(torch.randn(2, 5, 16, 128)).pyramid[0][0]) == 32  # unguarded: the lie passes


class Shifty(nn.Module):
    """Keeps channels and size, except on inputs 9 pixels wide and on its third call: one column short."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        return x[..., :-1] if x.shape[-1] == 9 or self.calls == 3 else x * 2


def guarded(mode: str) -> tuple[nn.Module, ContractGuard]:
    guard = ContractGuard("fusion_block", "test:shifty", "model.late_fusion.block", FeatureSpec(4, (1, 1)), mode)
    return attach_guard(Shifty(), guard), guard


def test_first_mode_checks_once_per_input_size() -> None:
    module, guard = guarded("first")
    for _ in range(3):  # the third call lies, unseen: its input size was checked already
        module(torch.randn(1, 4, 5, 8))
    module(torch.randn(1, 4, 6, 8))
    assert len(guard.checked) == 2
    with pytest.raises(ContractBroken, match=r"got 4 channels 5×8 \(stride 1x1\.12 instead of 1x1\)"):
        module(torch.randn(1, 4, 5, 9))


def test_always_mode_checks_every_call() -> None:
    module, _ = guarded("always")
    module(torch.randn(1, 4, 5, 8))
    module(torch.randn(1, 4, 5, 8))
    with pytest.raises(ContractBroken, match="test:shifty"):
        module(torch.randn(1, 4, 5, 8))


def test_the_guard_stays_out_of_tracing_and_export() -> None:
    module, guard = guarded("always")
    liar = torch.randn(1, 4, 5, 9)
    traced = torch.jit.trace(module, (liar,), check_trace=False)  # would raise if the guard ran while tracing
    assert traced(liar).shape[-1] == 8
    exported = torch.export.export(module, (liar,))
    assert exported.module()(liar).shape[-1] == 8
    assert not guard.checked
    with pytest.raises(ContractBroken):
        module(liar)


def test_guards_cover_every_plugin_module_with_its_plan_spec() -> None:
    recipe = load_recipe(Path(__file__).parent.parent / "recipes" / "demo_cpu.yaml")
    plan = validate_recipe(recipe)
    model = build_model(recipe)
    by_path: dict[str, list[ContractGuard]] = {}
    for guard in guards(model):
        by_path.setdefault(guard.path, []).append(guard)
    assert sorted(by_path) == sorted({"model.lidar_backbone", "model.camera_backbone", "model.head",
                                      "model.late_fusion.block", *(f"model.fusion.levels[{k}].block" for k in range(3))})
    assert declared_outputs(by_path["model.lidar_backbone"][0].spec) == declared_outputs(plan.lidar_spec)
    assert len(by_path["model.late_fusion.block"]) == len(plan.late)
    # a guard is a hook: parameter names (and so checkpoints) are those of the unguarded model
    unguarded = build_model(load_recipe(Path(__file__).parent.parent / "recipes" / "demo_cpu.yaml",
                                        ["model.guard=off"]))
    assert list(model.state_dict()) == list(unguarded.state_dict())
