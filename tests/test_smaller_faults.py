"""The smaller faults of issue 21: an alias bomb refused in milliseconds, seeds bounded, the
``data overlap`` / ``data render`` arguments named, ``extends`` naming a folder, the study's stop
message, a store checkpoint in another entry's folder."""

from __future__ import annotations

import shutil
import time

import pytest

from pyfu_registry.cli.main import main
from pyfu_registry.errors import RecipeError
from pyfu_registry.recipe import load_recipe
from pyfu_registry.train.engine import train
from pyfu_registry.train.stage_files import ResumeRefused
from train_fixtures import tiny_recipe, tiny_recipe_data, tiny_root, write_recipe  # noqa: F401  (fixture)

BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{b}: &{b} [{', '.join([f'*{a}'] * 9)}]\n" for a, b in zip("abcdefgh", "bcdefghi"))


def test_an_alias_bomb_is_refused_in_milliseconds(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(BOMB)
    assert len(BOMB) < 600
    t0 = time.perf_counter()
    with pytest.raises(RecipeError, match="its aliases expand to 387,420,489 values|its aliases expand to"):
        load_recipe(path)
    assert time.perf_counter() - t0 < 5.0  # generous on a loaded machine; it takes milliseconds


def test_an_extends_naming_a_folder_names_the_extending_recipe(tmp_path):
    (tmp_path / "base").mkdir()
    path = tmp_path / "child.yaml"
    path.write_text("extends: base\n")
    with pytest.raises(RecipeError, match=rf"(?s)recipe {path}.*base recipe 'base' is a folder"):
        load_recipe(path)


@pytest.mark.parametrize("seed", ["-1", str(10**20)])
def test_seeds_are_bounded_in_the_schema(tiny_root, tmp_path, seed):
    with pytest.raises(RecipeError, match=r"train\.seed"):
        tiny_recipe(tiny_root, tmp_path / "run", overrides=[f"train.seed={seed}"])


@pytest.mark.parametrize(("argv", "message"), [
    (["overlap", "--margin", "-500"], "--margin must be 0 or more"),
    (["overlap", "--max-scans", "0"], "--max-scans must be at least 1"),
    (["render", "--out", "{tmp}"], "is a folder"),
    (["render", "--out", "{tmp}/picture"], "name a .png or .jpg file"),
    (["render", "--out", "{tmp}/p.png", "--overlap", "1,2,3"], "TOP,LEFT,HEIGHT,WIDTH"),
])
def test_data_overlap_and_render_arguments_are_named(tiny_root, tmp_path, capsys, argv, message):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["data", argv[0], "--dataset", str(tiny_root), *argv[1:]]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_store_checkpoint_in_another_entrys_folder_is_named_as_moved(tiny_root, tmp_path):
    stages = [{"name": "lidar", "iterations": 1, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    store = tmp_path / "store"
    first = train(tiny_recipe(tiny_root, tmp_path / "a", stages), stage_store=store)
    other = tiny_recipe(tiny_root, tmp_path / "b", stages, overrides=["train.seed=5"])
    from pyfu_registry.train.stage_files import stage_files

    target = stage_files(other, 0, tmp_path / "b", store, "cpu").directory
    target.mkdir(parents=True)
    shutil.copy(first[0].checkpoint, target / "checkpoint.pt")
    with pytest.raises(ResumeRefused, match=rf"records stage fingerprint {first[0].fingerprint.digest} but lies in"):
        train(other, stage_store=store)


def test_the_study_stop_message_names_the_real_way_to_continue(tiny_root, tmp_path):
    import os
    import signal
    import threading

    stages = [{"name": "lidar", "iterations": 400, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    recipe = tiny_recipe(tiny_root, tmp_path / "a", stages)
    timer = threading.Timer(3.0, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt, match="run the same command again") as caught:
            train(recipe, stage_store=tmp_path / "store")
    finally:
        timer.cancel()
    assert "--resume" not in str(caught.value)


def test_study_seeds_are_bounded_before_anything_trains():
    from pyfu_registry.errors import PyfuError
    from pyfu_registry.study import parse_seeds

    assert parse_seeds("0,1") == [0, 1]
    with pytest.raises(PyfuError, match=r"\[0, 2\*\*32\)"):
        parse_seeds(f"0,{10**20}")
