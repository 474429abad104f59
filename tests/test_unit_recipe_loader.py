"""Recipe loading, message by message: what the mutation run of ``recipe/loader.py`` found checked
only loosely (line and column numbers, sizes, which file a message names, merge independence)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Union

import pytest
import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, ValidationError

from pyfu_registry.errors import RecipeError
from pyfu_registry.recipe import loader
from pyfu_registry.recipe.schema import Recipe

REPO = Path(__file__).resolve().parent.parent
DEMO = REPO / "recipes" / "demo_cpu.yaml"


def refused(path: Path) -> RecipeError:
    with pytest.raises(RecipeError) as error:
        loader.read_yaml(path)
    assert error.value.source == str(path)
    return error.value


def test_depth_counts_mappings_and_lists() -> None:
    assert loader._depth(1) == 0 and loader._depth({}) == 0 and loader._depth({"a": 1}) == 0
    assert loader._depth({"a": {"b": 1}}) == 2 and loader._depth({"a": [[1]]}) == 3
    assert loader._depth([{"a": "text"}, [[]]]) == 3  # strings are not walked
    nested: dict = {}
    node = nested
    for _ in range(loader.MAX_RECIPE_DEPTH - 1):
        node["x"] = {}
        node = node["x"]
    assert loader._depth(nested) == loader.MAX_RECIPE_DEPTH


def test_nesting_exactly_at_the_limit_is_read_and_one_deeper_is_refused(tmp_path: Path) -> None:
    def nested_yaml(depth: int) -> str:
        return "a: " + "{x: " * (depth - 1) + "1" + "}" * (depth - 1) + "\n"

    ok = tmp_path / "ok.yaml"
    ok.write_text(nested_yaml(loader.MAX_RECIPE_DEPTH))
    assert loader.read_yaml(ok)["a"]
    deep = tmp_path / "deep.yaml"
    deep.write_text(nested_yaml(loader.MAX_RECIPE_DEPTH + 1))
    assert str(refused(deep).problems[0]) == (f"{deep} nests mappings or lists more than {loader.MAX_RECIPE_DEPTH} "
                                              "levels deep; no recipe does")


def test_size_limit_is_inclusive_and_the_message_gives_mebibytes(tmp_path: Path) -> None:
    exact = tmp_path / "exact.yaml"
    exact.write_bytes(b"a: 1\n" + b"#" * (loader.MAX_RECIPE_BYTES - 6) + b"\n")
    assert exact.stat().st_size == loader.MAX_RECIPE_BYTES and loader.read_yaml(exact) == {"a": 1}
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (3 * loader.MAX_RECIPE_BYTES // 2))
    assert refused(big).problems[0].message == f"{big} is 1.5 MiB; a recipe is at most 1 MiB of YAML"


def test_undecodable_bytes_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"a: 1\nb: 2\nc: caf\xe9\n")
    assert refused(path).problems[0].message == (f"{path} is not UTF-8 text (byte 16, line 3): a recipe is a YAML "
                                                 "text file")


def test_yaml_errors_give_line_column_and_the_problem(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("a: 1\nb: [1, 2\n")
    message = refused(path).problems[0].message
    assert message.startswith(f"{path} is not valid YAML (line 3, column 1): ")
    assert message.endswith("expected ',' or ']', but got '<stream end>'")


def test_a_folder_and_a_list_are_no_recipe(tmp_path: Path) -> None:
    assert refused(tmp_path).problems[0].message == f"cannot read recipe file {tmp_path}: Is a directory"
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    assert refused(listed).problems[0].message == f"{listed} must hold a mapping at the top level, not list"
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing\n")
    assert loader.read_yaml(empty) == {}


def test_duplicate_keys_name_both_lines_also_after_merge_and_complex_keys(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text("base: &b {x: 1}\nitem:\n  <<: *b\n  ? [1, 2]\n  : complex\n  y: 1\n  y: 2\n")
    message = refused(path).problems[0].message
    assert "duplicate key 'y' (lines 6 and 7); give each key once" in message
    merged = tmp_path / "merged.yaml"
    merged.write_text("base: &b {x: 1, y: 1}\nitem:\n  <<: *b\n  y: 2\n")
    assert loader.read_yaml(merged)["item"] == {"x": 1, "y": 2}  # a merge key's values may be overridden


def test_extends_errors_name_the_file_that_has_them(tmp_path: Path) -> None:
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("extends: b.yaml\n")
    b.write_text("extends: a.yaml\n")
    with pytest.raises(RecipeError) as error:
        loader.resolve_extends(a)
    assert error.value.source == str(a.resolve())
    assert error.value.problems[0].path == "extends"
    assert error.value.problems[0].message == (f"recipes extend each other in a cycle: {a.resolve()} -> {b.resolve()} "
                                               f"-> {a.resolve()}")
    for text in ("extends: 3\n", "extends: [base.yaml, 1]\n"):
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(RecipeError) as error:
            loader.resolve_extends(bad)
        assert error.value.source == str(bad.resolve())
        assert (error.value.problems[0].path, error.value.problems[0].message) == (
            "extends", "must be a recipe path or a list of recipe paths")
    missing = tmp_path / "missing.yaml"
    missing.write_text("extends: nowhere.yaml\n")
    with pytest.raises(RecipeError) as error:
        loader.resolve_extends(missing)
    assert error.value.source == str(missing.resolve()) and error.value.problems[0].path == "extends"
    assert error.value.problems[0].message == (f"base recipe 'nowhere.yaml' not found (looked for "
                                               f"{missing.resolve().parent / 'nowhere.yaml'})")


def test_deep_merge_shares_nothing_with_its_inputs() -> None:
    base = {"a": {"list": [1, 2]}, "b": [{"x": 1}]}
    update = {"a": {"new": [3]}, "c": {"d": [4]}}
    merged = loader.deep_merge(base, update)
    merged["a"]["list"].append(9)
    merged["b"][0]["x"] = 7
    merged["c"]["d"].append(5)
    merged["a"]["new"].append(6)
    assert base == {"a": {"list": [1, 2]}, "b": [{"x": 1}]} and update == {"a": {"new": [3]}, "c": {"d": [4]}}


def test_overrides_parse_values_and_name_the_key() -> None:
    data: dict = {"a": {"b": 1}, "items": [1, 2]}
    assert loader.apply_override(data, "a.b=") == ["a", "b"] and data["a"]["b"] is None  # empty means null
    loader.apply_override(data, "a.c=x=y")  # only the first '=' separates
    assert data["a"]["c"] == "x=y"
    with pytest.raises(RecipeError) as error:
        loader.apply_override(data, "a.b=[1, 2")
    [problem] = error.value.problems
    assert problem.path == "a.b" and problem.message.startswith("bad override 'a.b=[1, 2': ")
    with pytest.raises(RecipeError) as error:
        loader.apply_override(data, "items.x=1")
    assert str(error.value.problems[0]) == "items: is a list; cannot override 'x' inside it"
    data["n"] = 5
    with pytest.raises(RecipeError) as error:
        loader.apply_override(data, "n.c.d=1")
    assert str(error.value.problems[0]) == "n: is not a mapping; cannot override 'c' inside it"


def test_a_bad_override_names_the_recipe_file() -> None:
    with pytest.raises(RecipeError) as error:
        loader.load_recipe_data(DEMO, ["train.stages[9].iterations=1"])
    assert error.value.source == str(DEMO)


def test_dump_keeps_the_schema_order_and_plain_values() -> None:
    recipe = loader.load_recipe(DEMO)
    text = loader.dump_recipe(recipe)
    assert text.splitlines()[0] == "name: demo_cpu"  # the schema's order, not sorted
    assert "!!python" not in text and "grid_stride:\n      - 2\n      - 8" in text  # tuples as plain lists
    assert Recipe.model_validate(yaml.safe_load(text)).model_dump() == recipe.model_dump()


def test_keys_at_walks_models_lists_and_optionals() -> None:
    assert loader._keys_at(Recipe, ()) == list(Recipe.model_fields)
    assert "iterations" in loader._keys_at(Recipe, ("train", "stages", 0))  # a list index is stepped over
    assert "grid_stride" in loader._keys_at(Recipe, ("model", "fusion", "levels", 3))
    assert loader._keys_at(Recipe, ("model", "no_such_key")) == []
    assert loader._keys_at(None, ()) == []


def _keep(value):
    return value


class _Inner(BaseModel):
    model_config = ConfigDict(extra="forbid")
    count: int = 0


class _Outer(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # a union of validated members: pydantic names each member 'function-after[...]' in the location
    choice: Union[Annotated[int, AfterValidator(_keep)], Annotated[str, AfterValidator(_keep)]] = 0
    inner: _Inner = _Inner()
    items: list[int] = []


def test_validation_problems_drop_validator_locations_and_show_scalar_inputs() -> None:
    def problems(data: dict) -> list:
        with pytest.raises(ValidationError) as error:
            _Outer.model_validate(data)
        return loader.problems_from_validation(error.value, model=_Outer)

    assert [p.path for p in problems({"choice": [1]})] == ["choice", "choice"]  # no function-after[...] part
    [scalar] = problems({"inner": {"count": "many"}})
    assert scalar.path == "inner.count" and scalar.message.endswith("(got 'many')")
    [unknown] = problems({"inner": {"cuont": 1}})
    assert unknown.path == "inner.cuont" and unknown.message == ("unknown key (not part of the recipe schema); "
                                                                 "did you mean 'count'?")
    [mapping] = problems({"items": {"a": 1}})
    assert mapping.path == "items" and "(got" not in mapping.message  # a mapping is not echoed
    missing = {p.path: p.message for p in loader.problems_from_validation(_missing_error(), model=None)}
    assert missing == {"need": "Field required"}


def _missing_error() -> ValidationError:
    class Needs(BaseModel):
        need: int

    with pytest.raises(ValidationError) as error:
        Needs.model_validate({})
    return error.value
