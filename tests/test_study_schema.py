"""Study files: schema, variants over the base, seeds, and errors that name the key (exit 2)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pyfu_registry.cli.main import main
from pyfu_registry.errors import PyfuError
from pyfu_registry.study import StudyError, load_study, parse_seeds

from study_fixtures import write_tiny_study

REPO = Path(__file__).resolve().parent.parent


def _edit(path: Path, **changes) -> Path:
    data = yaml.safe_load(path.read_text())
    data.update(changes)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_variants_resolve_against_the_study_file(tmp_path, monkeypatch):
    path = write_tiny_study(tmp_path / "s", tmp_path / "data")
    monkeypatch.chdir(tmp_path)  # not the study's folder: paths still resolve against the file
    study = load_study(path)
    assert [v.name for v in study.variants] == ["lidar only", "LF", "PyFu"]
    assert study.variants[2].recipe_path == (tmp_path / "s" / "base.yaml").resolve()
    recipe = study.variants[0].recipe(3, tmp_path / "out")
    assert recipe.train.seed == 3 and recipe.model.camera_backbone is None
    assert recipe.train.out_dir == str(tmp_path / "out") and recipe.train.progress is False


def test_set_layers_apply_in_order_and_cli_seeds_replace(tmp_path):
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"), set={"model.fusion.channels": 16},
                 variants={"wide": {"set": {"model.fusion.channels": 12}}, "base": {}})
    study = load_study(path, seeds=[5, 7], sets=["train.stages[0].iterations=2"])
    assert study.seeds == (5, 7)
    wide, base = (v.recipe(0, tmp_path / "o") for v in study.variants)
    assert (wide.model.fusion.channels, base.model.fusion.channels) == (12, 16)
    assert wide.train.stages[0].iterations == base.train.stages[0].iterations == 2


@pytest.mark.parametrize(("change", "key"), [
    ({"seedz": [1]}, "seedz"),
    ({"seeds": []}, "seeds"),
    ({"seeds": [1, 1]}, "seeds"),
    ({"variants": {}}, "variants"),
    ({"variants": {"A": {"recipe": "missing.yaml"}}}, "variants.A.recipe"),
    ({"variants": {"A": {"sett": {}}}}, "variants.A.sett"),
    ({"variants": {"A": {"set": {"model.fusion.levels[0].block.name": "nosuch"}}}},
     "variants.A.set[model.fusion.levels[0].block.name]"),
    ({"variants": {"A": {"set": {"train.stages[0].iterations": -1}}}}, "variants.A.set[train.stages[0].iterations]"),
    ({"set": {"model.no_such_key": 1}}, "set[model.no_such_key]"),
])
def test_bad_study_names_the_key(tmp_path, change, key):
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"), **change)
    with pytest.raises(StudyError) as error:
        load_study(path)
    assert any(p.path == key for p in error.value.problems), error.value.problems
    assert str(path) in str(error.value)


def test_a_variant_needs_a_recipe_or_a_base(tmp_path):
    path = write_tiny_study(tmp_path, tmp_path / "data")
    data = yaml.safe_load(path.read_text())
    del data["base"]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(StudyError, match=r"variants\.PyFu: names no recipe"):
        load_study(path)


def test_cli_exits_2_without_traceback(tmp_path, capsys):
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"), variants={"A": {"recipe": "missing.yaml"}})
    assert main(["study", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "variants.A.recipe" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing written for a bad study
    assert main(["study", str(path), "--seeds", "0,x"]) == 2
    assert "--seeds" in capsys.readouterr().err


def test_unsafe_yaml_is_refused(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("name: !!python/object/apply:os.system ['echo hi']\nvariants: {a: {}}\n")
    with pytest.raises(StudyError, match="not valid YAML"):
        load_study(path)


def test_parse_seeds():
    assert parse_seeds("0, 1,2") == [0, 1, 2]
    for bad in ("", "1,1", "a"):
        with pytest.raises(PyfuError):
            parse_seeds(bad)


@pytest.mark.parametrize(("name", "seeds"), [("table1_synthetic.yaml", 3), ("table2_synthetic.yaml", 3)])
def test_shipped_studies_load(name, seeds):
    study = load_study(REPO / "studies" / name)
    assert len(study.seeds) == seeds and len(study.variants) >= 3
    assert all(v.recipe(0, Path("x")).train.seed == 0 for v in study.variants)


def _problems(path: Path, **kwargs) -> list[str]:
    with pytest.raises(StudyError) as error:
        load_study(path, **kwargs)
    lines = str(error.value).split("\n- ")
    assert lines[0] == f"study {path} is invalid ({len(error.value.problems)} problem(s)):"
    assert lines[1:] == [str(p) for p in error.value.problems]
    return [str(p) for p in error.value.problems]


def test_a_missing_recipe_or_base_is_named_with_where_it_was_looked_for(tmp_path):
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"), base="nobase.yaml",
                 variants={"A": {"recipe": "missing.yaml"}, "B": {}})
    assert _problems(path) == [
        f"variants.A.recipe: recipe 'missing.yaml' not found (looked for {tmp_path / 'missing.yaml'})",
        f"base: recipe 'nobase.yaml' not found (looked for {tmp_path / 'nobase.yaml'})"]
    data = yaml.safe_load(path.read_text())
    del data["base"]
    path.write_text(yaml.safe_dump(data))
    assert _problems(path) == [
        f"variants.A.recipe: recipe 'missing.yaml' not found (looked for {tmp_path / 'missing.yaml'})",
        "variants.B: names no recipe and the study has no base\n  hint: give the variant a recipe, or the study a base"]


def test_a_broken_variant_recipe_keeps_its_problems_under_the_variants_key(tmp_path):
    from pyfu_registry.errors import RecipeError
    from pyfu_registry.recipe.loader import load_recipe_data

    (tmp_path / "broken.yaml").write_text("extends: nowhere.yaml\n")
    with pytest.raises(RecipeError) as own:
        load_recipe_data(tmp_path / "broken.yaml")
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"), variants={"A": {"recipe": "broken.yaml"}})
    expected = [str(type(p)(f"variants.A.recipe ({p.path})" if p.path else "variants.A.recipe", p.message, p.hint))
                for p in own.value.problems]
    assert _problems(path) == expected and all(p.startswith("variants.A.recipe") for p in expected)


def test_each_set_layer_is_named_where_its_value_breaks_the_recipe(tmp_path):
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"),
                 set={"model.no_such_key": "x=y", "train.stages[0]": {"name": "lidar", "iterations": -1}},
                 variants={"A": {}})
    problems = _problems(path)
    assert [p.split(":")[0] for p in problems] == ["set[model.no_such_key]", "set[train.stages[0]]"]
    assert "extra" in problems[0].lower() or "not allowed" in problems[0] or "unknown" in problems[0].lower()
    assert "greater than or equal to 1" in problems[1]
    cli = _problems(write_tiny_study(tmp_path / "b", tmp_path / "data"), sets=["model.no_such_key=1"])
    assert {p.split(":")[0] for p in cli} == {"--set model.no_such_key"}


def test_a_problem_no_set_made_is_named_by_the_variant_and_the_recipe_path(tmp_path):
    write_tiny_study(tmp_path, tmp_path / "data")
    (tmp_path / "odd.yaml").write_text("extends: base.yaml\nmodel: {bogus: 1}\n")
    problems = _problems(_edit(tmp_path / "study.yaml", variants={"A": {"recipe": "odd.yaml"}}))
    assert len(problems) == 1 and problems[0].startswith("variants.A (recipe model.bogus): ")


def test_an_override_that_cannot_apply_is_named_by_its_layer(tmp_path):
    from pyfu_registry.errors import RecipeError
    from pyfu_registry.recipe.loader import apply_override, load_recipe_data

    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"),
                 variants={"A": {"set": {"train.stages[9].iterations": 1}}})
    with pytest.raises(RecipeError) as own:
        apply_override(load_recipe_data(tmp_path / "base.yaml"), "train.stages[9].iterations=1")
    assert _problems(path) == [f"variants.A.set.{p.path}: {p.message}" for p in own.value.problems]
    cli = _problems(write_tiny_study(tmp_path / "b", tmp_path / "data"), sets=["train.stages[9].iterations=1"])
    assert all(p.startswith("--set train.stages[9]") for p in cli) and len(cli) == 3


def test_seeds_are_bounded_by_2_to_the_32_with_a_message_naming_the_range():
    assert parse_seeds(f"0,64,{2**32 - 1}") == [0, 64, 2**32 - 1]
    for bad in (str(2**32), "1,1", "-1", ","):
        with pytest.raises(PyfuError) as refused:
            parse_seeds(bad)
        assert str(refused.value) == f"--seeds {bad!r}: give one or more distinct integers in [0, 2**32)"
    with pytest.raises(PyfuError) as refused:
        parse_seeds("1,a")
    assert str(refused.value) == "--seeds '1,a': give comma-separated integers, e.g. --seeds 0,1,2"


def test_a_plugin_of_the_wrong_kind_keeps_its_hint_wherever_it_is_named(tmp_path):
    write_tiny_study(tmp_path, tmp_path / "data")
    (tmp_path / "wrong.yaml").write_text("extends: base.yaml\nmodel: {head: {name: irb}}\n")
    path = _edit(tmp_path / "study.yaml", variants={"A": {"set": {"model.head.name": "irb"}}, "B": {"recipe": "wrong.yaml"}})
    problems = _problems(path)
    assert [p.split(":")[0] for p in problems] == ["variants.A.set[model.head.name]", "variants.B (recipe model.head.name)"]
    assert all(p.endswith("\n  hint: 'irb' is a fusion_block, not a head") for p in problems)
    assert all("no head named 'irb'" in p for p in problems)


def test_a_variant_recipe_that_is_not_yaml_is_named_by_its_key_alone(tmp_path):
    write_tiny_study(tmp_path, tmp_path / "data")
    (tmp_path / "bad.yaml").write_text("a: [1\n")
    problems = _problems(_edit(tmp_path / "study.yaml", variants={"A": {"recipe": "bad.yaml"}}))
    assert len(problems) == 1 and problems[0].startswith(f"variants.A.recipe: {tmp_path / 'bad.yaml'} is not valid YAML")


def test_a_graph_problem_of_a_variants_own_recipe_is_named_by_the_variant(tmp_path):
    write_tiny_study(tmp_path, tmp_path / "data")
    (tmp_path / "odd.yaml").write_text("extends: base.yaml\nmodel: {head: {name: lidar_semantic, params: {dpc_levels: 9}}}\n")
    problems = _problems(_edit(tmp_path / "study.yaml", variants={"A": {"recipe": "odd.yaml"}}))
    assert len(problems) == 1 and problems[0].startswith("variants.A (recipe model.head): pyfu-registry:lidar_semantic")
    assert problems[0].endswith("dpc_levels=9 but the pyramid has 3 level(s)")


def test_the_study_file_schema_names_itself_and_an_unreadable_file_its_path(tmp_path):
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"), seedz=[1])
    assert _problems(path) == ["seedz: unknown key (not part of the study file schema)"]
    bad = tmp_path / "bad_study.yaml"
    bad.write_text("name: [1\n")
    with pytest.raises(StudyError) as refused:
        load_study(bad)
    assert str(refused.value).startswith(f"study {bad} is invalid (1 problem(s)):\n- {bad} is not valid YAML")


def test_a_loaded_study_keeps_its_file_name_description_and_classes(tmp_path):
    path = _edit(write_tiny_study(tmp_path, tmp_path / "data"), description="what it shows", classes=["car", "road"])
    study = load_study(path)
    assert (study.path, study.name, study.description, study.classes) == (path, "tiny_study", "what it shows",
                                                                         ("car", "road"))
