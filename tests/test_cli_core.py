"""The core CLI: plugins, recipe and graph commands; bad input exits 2 with one clear message."""

import json
from pathlib import Path

import pytest

from pyfu_registry import build_model, load_recipe
from pyfu_registry.cli.main import main

REPO = Path(__file__).resolve().parent.parent
DEMO = str(REPO / "recipes" / "demo_cpu.yaml")


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for command in ("plugins", "recipe", "graph", "check-plugin"):
        assert command in out


def test_plugins_list_json_names_the_builtins(capsys):
    code, out, _ = run(capsys, "plugins", "list", "--json")
    assert code == 0
    names = {(p["kind"], p["name"]) for p in json.loads(out)["plugins"]}
    assert {("fusion_block", "irb"), ("fusion_block", "brb_bb"), ("head", "pyramid_fusion"),
            ("head", "lidar_semantic"), ("lidar_backbone", "small_rv"), ("camera_backbone", "small_camera")} <= names
    code, out, _ = run(capsys, "plugins", "list", "--kind", "head", "--json")
    assert {p["kind"] for p in json.loads(out)["plugins"]} == {"head"}


def test_plugins_show_prints_the_schema(capsys):
    code, out, _ = run(capsys, "plugins", "show", "irb")
    assert code == 0 and "repeats" in out and "pyfu-registry" in out
    code, out, _ = run(capsys, "plugins", "show", "irb", "--json")
    assert json.loads(out)["params_schema"]["additionalProperties"] is False
    code, _, err = run(capsys, "plugins", "show", "ibr")
    assert code == 2 and "did you mean 'irb'" in err


def test_recipe_validate_and_show(capsys):
    code, out, _ = run(capsys, "recipe", "validate", DEMO)
    assert code == 0 and "pfb_pfh" in out
    code, out, _ = run(capsys, "recipe", "show", DEMO, "--set", "model.fusion.channels=16")
    assert code == 0 and "channels: 16" in out


@pytest.mark.parametrize("overrides,path", [
    (["model.fusion.chanels=3"], "model.fusion.chanels"),
    (["model.fusion.levels[1].block.name=brb"], "model.fusion.levels[1].block.name"),
    (["model.fusion.levels[1].grid_stride=[16,16]"], "model.fusion.levels[1].grid_stride"),
    (["model.num_classes=5"], "model.num_classes"),
    (["train.seed=abc"], "train.seed"),
    (["model.head.params.channels=-1"], "model.head.params.channels"),
])
def test_bad_recipes_exit_2_naming_the_path(capsys, overrides, path):
    argv = ["recipe", "validate", DEMO]
    for override in overrides:
        argv += ["--set", override]
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert path in err and "Traceback" not in err


def test_bad_files_exit_2(capsys, tmp_path):
    broken = tmp_path / "broken.yaml"
    broken.write_text("model: [unclosed\n")
    code, _, err = run(capsys, "recipe", "validate", str(broken))
    assert code == 2 and "broken.yaml" in err and "line" in err
    code, _, err = run(capsys, "graph", str(tmp_path / "missing.yaml"))
    assert code == 2 and "missing.yaml" in err


def test_graph_json_counts_parameters_without_weights(capsys):
    code, out, _ = run(capsys, "graph", DEMO, "--json")
    assert code == 0
    graph = json.loads(out)
    model = build_model(load_recipe(DEMO))
    assert graph["parameters"] == sum(p.numel() for p in model.parameters())
    nodes = {n["name"]: n for n in graph["nodes"]}
    assert nodes["lidar_backbone"]["parameters"] == sum(p.numel() for p in model.lidar_backbone.parameters())
    crop = load_recipe(DEMO).data.overlap
    assert nodes["pfb.level1"]["outputs"]["fused"] == {
        "channels": 72, "stride": [2, 8], "size": [-(-crop.height // 2), -(-crop.width // 8)]}
    assert nodes["classifier"]["outputs"]["logits"]["size"] == [crop.height, crop.width]
    assert {"from": "camera_backbone.final", "to": "late_fusion.decoders"} in graph["edges"]
    assert {"from": "head.features", "to": "late_fusion.pyramid"} in graph["edges"]


def test_recipe_schema_narrows_plugin_references(capsys):
    code, out, _ = run(capsys, "recipe", "schema")
    schema = json.loads(out)
    heads = schema["$defs"]["head_ref"]["oneOf"]
    names = {n for variant in heads for n in variant["properties"]["name"]["enum"]}
    assert {"pyramid_fusion", "lidar_semantic"} <= names
    pfh = next(v for v in heads if "pyramid_fusion" in v["properties"]["name"]["enum"])
    assert "late_fusion" in pfh["properties"]["params"]["properties"]


def test_plugins_show_prints_the_name_note_only_when_there_is_one(capsys):
    code, out, _ = run(capsys, "plugins", "show", "irb")
    assert code == 0 and "qualified_name:" in out
    assert "name_note" not in out  # no empty `name_note:` line for a name nothing else uses


def test_plugins_new_suggests_the_environments_own_pip(capsys, tmp_path):
    import sys

    code, out, _ = run(capsys, "plugins", "new", "head", "foo_head", "--out", str(tmp_path / "pkg"))
    assert code == 0
    line = next(l for l in out.splitlines() if l.startswith("next:"))
    assert f"{Path(sys.prefix).name}/bin/pip install -e" in line or f"{sys.prefix}/bin/pip install -e" in line
    assert "check-plugin foo_head" in line and "activate" in out
