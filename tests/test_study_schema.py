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
