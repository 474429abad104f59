"""Holes in static validation, each closed: exit status 2, the culprit (recipe path or file) named,
no traceback, never a silent success."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pyfu_registry.cli.main import main
from pyfu_registry.recipe.loader import MAX_RECIPE_BYTES
from pyfu_registry.registry import DISABLE_ENV, Registry, reset_registry
from thirdparty_packages import FIXTURES, InstalledPackage, activated, pip_install

REPO = Path(__file__).resolve().parent.parent
DEMO = str(REPO / "recipes" / "demo_cpu.yaml")


def validate(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """``pyfu [global options] recipe validate ...``: asserts exit 2 and returns stderr."""
    code = main(list(argv))
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(("override", "culprit", "numbers"), [
    # a backbone's own class count is the label set its stage trains on
    ("model.camera_backbone.num_classes=12", "model.camera_backbone.num_classes", "12 classes"),
    ("model.lidar_backbone.num_classes=19", "model.lidar_backbone.num_classes", "19 classes"),
    # zero strides: once a ZeroDivisionError and raw ValueErrors
    ("model.fusion.levels[0].grid_stride=[0,4]", "model.fusion.levels[0].grid_stride[0]", "greater than 0"),
    ("model.fusion.levels[0].grid_stride=[8,0]", "model.fusion.levels[0].grid_stride[1]", "greater than 0"),
    ("model.late_fusion.grid_stride=[0,2]", "model.late_fusion.grid_stride[0]", "greater than 0"),
    # silently ignored with a PFB
    ("model.late_fusion.grid_stride=[1,2]", "model.late_fusion.grid_stride", "late fusion alone"),
    # bounds are finite
    ("train.stages[0].optimizer.lr=.inf", "train.stages[0].optimizer.lr", "finite"),
    ("data.range_image.fov_up_deg=.nan", "data.range_image.fov_up_deg", "finite"),
])
def test_bad_values_are_refused_with_their_path(capsys, override: str, culprit: str, numbers: str) -> None:
    err = validate(capsys, "recipe", "validate", DEMO, "--set", override)
    assert f"{culprit}:" in err and numbers in err


def test_the_camera_class_count_follows_the_camera_label_set(capsys) -> None:
    # without a camera stage the camera backbone trains on no labels of its own: any count is fine
    stages = "train.stages=[{name: lidar, iterations: 1}, {name: fusion, iterations: 1}]"
    assert main(["recipe", "validate", DEMO, "--set", "model.camera_backbone.num_classes=12", "--set", stages]) == 0
    err = validate(capsys, "recipe", "validate", DEMO, "--set", "model.camera_backbone.num_classes=12")
    assert "which have 20" in err and "set model.camera_backbone.num_classes: 20" in err


def test_fp16_on_an_explicit_cpu_is_refused_statically(capsys) -> None:
    err = validate(capsys, "recipe", "validate", DEMO, "--set", "train.precision=fp16", "--set", "train.device=cpu")
    assert "train.precision:" in err and "CUDA" in err
    assert main(["recipe", "validate", DEMO, "--set", "train.precision=fp16", "--set", "train.device=auto"]) == 0


def write_base_and_child(tmp_path: Path, base_bytes: bytes) -> tuple[Path, Path]:
    base = tmp_path / "base.yaml"
    base.write_bytes(base_bytes)
    child = tmp_path / "child.yaml"
    child.write_text(yaml.safe_dump({"extends": "base.yaml", "name": "child"}))
    return base, child


@pytest.mark.parametrize(("content", "words"), [
    (b"name: caf\xe9\n", "is not UTF-8 text"),
    (b"\x00\x01\x02\xff\xfe binary", "is not UTF-8 text"),
    (b"a: " + b"[" * 5000 + b"]" * 5000 + b"\n", "nested too deeply"),
    (b"a: " + b"[" * 40 + b"]" * 40 + b"\n", "more than 32 levels deep"),
    (b"name: x\nmodel:\n  num_classes: 20\n  num_classes: 19\n", "duplicate key 'num_classes' (lines 3 and 4)"),
])
def test_bad_files_are_refused_naming_the_file_also_through_extends(capsys, tmp_path: Path, content: bytes,
                                                                    words: str) -> None:
    base, child = write_base_and_child(tmp_path, content)
    for path in (base, child):
        err = validate(capsys, "recipe", "validate", str(path))
        assert f"{base}" in err and words in err


def test_an_oversized_recipe_is_refused_before_it_is_read(capsys, tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    big.write_bytes(b"# padding\n" * (MAX_RECIPE_BYTES // 10 + 1))
    err = validate(capsys, "recipe", "validate", str(big))
    assert str(big) in err and "MiB" in err


@pytest.fixture
def no_disabled(monkeypatch: pytest.MonkeyPatch):
    """main() writes --disable-plugin into the environment: restore it afterwards."""
    monkeypatch.setenv(DISABLE_ENV, "")
    reset_registry()
    yield
    reset_registry()


def test_disabling_an_unknown_name_is_an_error_with_a_suggestion(capsys, no_disabled) -> None:
    err = validate(capsys, "--disable-plugin", "brb_b", "plugins", "list")
    assert "'brb_b'" in err and "did you mean 'brb_bb'" in err


@pytest.fixture(scope="module")
def conflicting_site(tmp_path_factory: pytest.TempPathFactory) -> InstalledPackage:
    site = pip_install(FIXTURES / "conflicting_plugin", tmp_path_factory.mktemp("pyfu-conflicting-plugins"))
    return InstalledPackage("pyfu-conflicting-plugins", "0.2.0", "pyfu_conflicting_plugins", site)


def test_a_broken_entry_point_is_disabled_by_its_name(capsys, no_disabled, conflicting_site) -> None:
    with activated(conflicting_site):
        assert main(["plugins", "doctor"]) == 1  # an import error and an API-99 plugin
        capsys.readouterr()
        off = ["--disable-plugin", "broken", "--disable-plugin", "future_lidar"]  # irb is shadowed: a warning
        assert main([*off, "plugins", "doctor"]) == 0
        out = capsys.readouterr().out
        assert "DISABLED  entry point broken = pyfu_conflicting_plugins.broken" in out
        registry = Registry.discover({"broken"})
        assert not [b for b in registry.broken if b.entry_point.startswith("broken ")]
        assert [b.entry_point.split(" ")[0] for b in registry.disabled_entry_points] == ["broken"]


def test_set_with_a_dotted_index_suggests_brackets(capsys) -> None:
    err = validate(capsys, "recipe", "validate", DEMO, "--set", "train.stages.0.iterations=5")
    assert "train.stages: is a list" in err and "--set 'train.stages[0].iterations=...'" in err


def test_recipe_show_allow_invalid_prints_the_merge_then_the_problems(capsys, tmp_path: Path) -> None:
    child = tmp_path / "one_level.yaml"
    child.write_text(yaml.safe_dump({"extends": DEMO, "model": {"fusion": {"levels": [{"grid_stride": [0, 4]}]}}}))
    assert main(["recipe", "show", str(child)]) == 2
    assert capsys.readouterr().out == ""
    assert main(["recipe", "show", str(child), "--allow-invalid"]) == 2
    out, err = capsys.readouterr()
    merged = yaml.safe_load(out)
    assert merged["model"]["fusion"]["levels"] == [{"grid_stride": [0, 4]}]  # lists replace, never merge
    assert merged["model"]["lidar_backbone"]["name"]  # the base's values are there
    assert "model.fusion.levels[0].grid_stride[0]" in err and "Traceback" not in err


@pytest.mark.parametrize(("override", "words"), [
    ("modle.num_classes=3", "modle: unknown key (not part of the recipe schema); did you mean 'model'?"),
    ("model.fusion.chanels=3", "model.fusion.chanels: unknown key (not part of the recipe schema); did you mean "
                               "'channels'?"),
    ("model.head.params.chanels=3", "model.head.params.chanels: unknown option of plugin "
                                    "pyfu-registry:pyramid_fusion; did you mean 'channels'?"),
])
def test_unknown_keys_and_options_get_a_suggestion(capsys, override: str, words: str) -> None:
    assert words in validate(capsys, "recipe", "validate", DEMO, "--set", override)


def test_every_message_names_the_recipe_by_its_file_first(capsys, tmp_path: Path) -> None:
    named = tmp_path / "mine.yaml"
    named.write_text(yaml.safe_dump({"extends": DEMO, "name": "my_run"}))
    for override in ("model.head.name=nope", "model.num_classes=x"):  # validation, then schema
        err = validate(capsys, "recipe", "validate", str(named), "--set", override)
        assert err.startswith(f"pyfu: error: recipe {named} (my_run) is invalid")
