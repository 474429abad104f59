"""Where a merged recipe's value came from, by hand: the last layer that wrote a path, a ``--set`` below
a mapping named for a problem of the mapping (the likely cause: ``--set data.overlap.top=30`` for an
overlap that no longer fits), list indices, defaults, and the note a problem gets."""

from __future__ import annotations

from pathlib import Path

from pyfu_registry.errors import Problem
from pyfu_registry.recipe.origins import Origins

NECK = ("model", "fusion", "neck", "channels")


def _origins(tmp_path: Path) -> Origins:
    origins = Origins()
    origins.add(str(tmp_path / "base.yaml"), {"model": {"fusion": {"neck": {"channels": 4}}, "num_classes": 9}})
    origins.add(str(tmp_path / "top.yaml"), {"model": {"num_classes": 20}, "train": {"stages": [{"name": "lidar"}]}})
    origins.add_override("model.fusion.neck.channels=8", list(NECK))
    return origins


def test_the_last_layer_that_wrote_a_path_is_its_origin(tmp_path: Path) -> None:
    origins = _origins(tmp_path)
    assert origins.of(NECK) == "--set model.fusion.neck.channels=8"
    assert origins.of((*NECK, "deeper")) == "--set model.fusion.neck.channels=8"  # a plain value above the path
    assert origins.of(("model", "num_classes")) == str(tmp_path / "top.yaml")
    assert origins.of(("train", "stages", 0, "name")) == str(tmp_path / "top.yaml")
    assert origins.of(("train", "stages", 1, "name")) is None and origins.of(("train", "stages", "x")) is None
    assert origins.of(("data", "root")) is None  # a default


def test_a_set_below_a_mapping_is_named_for_a_problem_of_the_mapping(tmp_path: Path) -> None:
    origins = _origins(tmp_path)
    assert origins.of(("model", "fusion")) == "--set model.fusion.neck.channels=8"
    assert origins.of(("model",)) == "--set model.fusion.neck.channels=8"
    origins.add(str(tmp_path / "later.yaml"), {"model": {"fusion": {"levels": []}}})
    assert origins.of(("model", "fusion")) == str(tmp_path / "later.yaml")
    assert origins.of(NECK) == "--set model.fusion.neck.channels=8"  # later.yaml did not write the neck


def test_a_problem_says_which_base_or_set_wrote_its_value_and_nothing_for_the_recipe_itself(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    problems = [Problem(NECK, "too narrow"), Problem(("model", "fusion"), "levels missing"),
                Problem(("model", "num_classes"), "too few"), Problem("--set", "not a path"), Problem((), "empty")]
    annotated = _origins(tmp_path).annotate(problems, tmp_path / "top.yaml")
    assert [p.message for p in annotated] == [
        "too narrow (set in --set model.fusion.neck.channels=8)", "levels missing (set in --set model.fusion.neck.channels=8)",
        "too few", "not a path", "empty"]
    base_only = Origins()
    base_only.add(str(tmp_path / "base.yaml"), {"model": {"fusion": {}}})
    assert base_only.annotate(problems[1:2], "")[0].message == "levels missing (set in base recipe base.yaml)"
    assert base_only.annotate(problems[1:2], tmp_path / "base.yaml")[0].message == "levels missing"
