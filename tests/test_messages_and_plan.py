"""Messages that name the file holding a bad value, the input check-plugin fed, plain parameter
errors; and the validation plan carried forward to the modules (one grid list, no re-derivation)."""

from __future__ import annotations

from pathlib import Path

import pytest

from pyfu_registry import load_recipe, validate_recipe
from pyfu_registry.cli.main import main
from pyfu_registry.conformance import make_subject
from pyfu_registry.errors import PluginError, Problem
from pyfu_registry.graph import assemble
from pyfu_registry.registry import get_registry
from test_recipe_holes import validate

REPO = Path(__file__).resolve().parent.parent
DEMO = REPO / "recipes" / "demo_cpu.yaml"


@pytest.fixture()
def base_and_child(tmp_path: Path) -> tuple[Path, Path]:
    base = tmp_path / "bases" / "base.yaml"
    base.parent.mkdir()
    base.write_text(f"extends: {DEMO}\nmodel:\n  fusion:\n    channels: 0\n    levels:\n"
                    "      - {grid_stride: [2, 64], block: {name: brb_bb}}\n")
    child = tmp_path / "child.yaml"
    child.write_text("extends: bases/base.yaml\nname: child\ntrain: {seed: 3}\n")
    return base, child


def test_a_bad_value_from_a_base_names_the_base_file(capsys, base_and_child) -> None:
    base, child = base_and_child
    err = validate(capsys, "recipe", "validate", str(child))
    line = next(line for line in err.splitlines() if "model.fusion.channels:" in line)
    assert f"set in base recipe {base}" in line or f"set in base recipe {base.relative_to(Path.cwd())}" in line


def test_a_graph_problem_from_a_base_names_the_base_file(capsys, base_and_child) -> None:
    base, child = base_and_child
    err = validate(capsys, "recipe", "validate", str(child), "--set", "model.fusion.channels=8")
    line = next(line for line in err.splitlines() if "model.fusion.levels[0].grid_stride:" in line)
    assert "coarser than the lidar tap" in line and base.name in line
    # the child's own value, or a --set, is named as such
    err = validate(capsys, "recipe", "validate", str(child), "--set", "model.fusion.channels=8",
                   "--set", "model.fusion.levels[0].grid_stride=[2,32]")
    line = next(line for line in err.splitlines() if "model.fusion.levels[0].grid_stride:" in line)
    assert "set in --set model.fusion.levels[0].grid_stride=[2,32]" in line


def test_a_value_of_the_recipe_itself_gets_no_origin_note(capsys, tmp_path: Path) -> None:
    own = tmp_path / "own.yaml"
    own.write_text(f"extends: {DEMO}\nmodel:\n  fusion: {{channels: 0}}\n")
    err = validate(capsys, "recipe", "validate", str(own))
    assert "model.fusion.channels:" in err and "set in" not in err


def test_check_plugin_prints_the_input_it_fed_a_fusion_block(capsys) -> None:
    assert main(["check-plugin", "brb_bb"]) == 0
    out = capsys.readouterr().out
    line = next(line for line in out.splitlines() if line.startswith("input: "))
    assert "24ch@2x4" in line and "0-7 primary" in line and "8-23 aligned secondary" in line and "16ch@2x4" in line


def test_bad_conformance_params_are_plain_words() -> None:
    with pytest.raises(PluginError) as error:
        make_subject(get_registry().get("fusion_block", "brb_bb"), {"reduction": 0, "nrom": "batch"})
    message = str(error.value)
    assert "params.reduction:" in message and "params.nrom: unknown option; did you mean 'norm'?" in message
    assert "pydantic" not in message and "http" not in message


def test_problem_paths_are_tuples_formatted_once() -> None:
    assert Problem(("model", "fusion", "levels", 2, "grid_stride"), "x").path == "model.fusion.levels[2].grid_stride"
    assert Problem("--set", "x").path == "--set"


def test_the_fusion_network_uses_the_plans_grids() -> None:
    plan = validate_recipe(load_recipe(DEMO))
    assert plan.grids == ((1, 1), (2, 8), (4, 16))  # levels fine to coarse; late fusion on the finest
    model = assemble(plan, load_checkpoints=False)
    network = model.fusion_network
    assert network.grids == plan.grids
    modules = [*network.pfb.fusion_modules, *network.late_fusion]
    planned = [*plan.levels, *plan.late]
    assert [plan.grids[m.grid_index] for m in modules] == [m.grid_stride for m in planned]
    # the authors' late fusion: lidar final (cropped, resampled) + camera final, then the head's features
    assert [m.primary_stride is None for m in modules] == [m.primary_on_grid for m in planned] == [False] * 4 + [True]
