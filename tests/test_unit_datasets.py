"""The data sets' helpers by hand: batching (per-point arrays padded with their fill values,
num_points, stacked tensors, refusals), bad and empty samples kept out with one warning or
refused when nothing is left, the normalisation's sources, a PNG's size from its header, and
the arguments build_dataset accepts."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
import torch

from pyfu_registry.data import datasets
from pyfu_registry.data.datasets import POINT_KEYS, build_dataset, collate, normalisation
from pyfu_registry.errors import DataError
from pyfu_registry.recipe.loader import load_recipe

RECIPES = Path(__file__).resolve().parent.parent / "recipes"


def _sample(points: int, value: int) -> dict:
    key = next(iter(POINT_KEYS))
    return {key: torch.full((points,), value, dtype=torch.int64), "range_image": torch.full((2, 3), float(value)),
            "meta": {"scan": value}}


def test_collate_pads_per_point_arrays_with_their_fill_and_counts_the_points() -> None:
    key = next(iter(POINT_KEYS))
    batch = collate([_sample(2, 7), _sample(4, 9)])
    assert batch[key].tolist() == [[7, 7, POINT_KEYS[key], POINT_KEYS[key]], [9, 9, 9, 9]]
    assert batch["num_points"].tolist() == [2, 4] and batch["num_points"].dtype == torch.int64
    assert batch["range_image"].shape == (2, 2, 3) and batch["range_image"][1].eq(9.0).all()
    assert batch["meta"] == [{"scan": 7}, {"scan": 9}]
    plain = collate([{"x": torch.zeros(2)}, {"x": torch.ones(2)}])
    assert set(plain) == {"x", "meta"} and plain["meta"] == [{}, {}] and plain["x"].tolist() == [[0, 0], [1, 1]]


def test_collate_refuses_no_samples_and_samples_that_disagree() -> None:
    with pytest.raises(ValueError, match="^collate needs at least one sample$"):
        collate([])
    with pytest.raises(ValueError) as refused:
        collate([{"a": torch.zeros(1), "b": torch.zeros(1)}, {"a": torch.zeros(1), "c": torch.zeros(1)}])
    assert str(refused.value) == "samples disagree on their keys: ['b', 'c']"


def test_every_point_key_has_a_fill_value_that_is_no_real_value() -> None:
    assert POINT_KEYS and all(isinstance(fill, (int, float)) for fill in POINT_KEYS.values())


def test_bad_samples_are_skipped_with_one_warning_or_refused() -> None:
    problem = {1: None, 2: "two is bad", 3: None, 4: "four is bad"}.get
    with pytest.warns(UserWarning) as caught:
        assert datasets._checked([1, 2, 3, 4], problem, True, "camera") == [1, 3]
    assert [str(w.message) for w in caught] == ["skipped 2 bad camera sample(s) of 4; first: two is bad"]
    with pytest.raises(DataError, match="^two is bad$"):
        datasets._checked([1, 2, 3], problem, False, "camera")
    with pytest.raises(DataError) as refused:
        datasets._checked([2, 4], problem, True, "lidar")
    assert str(refused.value) == "all 2 lidar sample(s) are bad (data.skip_bad_samples); first: two is bad"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert datasets._checked([1, 3], problem, True, "camera") == [1, 3]  # nothing bad: no warning


def test_empty_scans_leave_training_with_one_warning_and_all_empty_is_an_error() -> None:
    class Frame:
        def __init__(self, scan: str) -> None:
            self.scan = scan

    frames = [Frame("a"), Frame("b"), Frame("c")]
    empty = {"b", "c"}
    with pytest.warns(UserWarning) as caught:
        kept = datasets._without_empty_scans(frames, lambda f: f.scan in empty, "fusion")
    assert [f.scan for f in kept] == ["a"]
    assert [str(w.message) for w in caught] == [
        "skipped 2 empty scan(s) (0 points) of the fusion training split; first: b"]
    with pytest.raises(DataError) as refused:
        datasets._without_empty_scans(frames[1:], lambda f: True, "lidar")
    assert str(refused.value) == "every scan of the lidar training split has 0 points (first: b)"
    assert datasets._without_empty_scans(["x"], lambda f: False, "lidar") == ["x"]


def test_empty_folders_are_an_error_only_when_nothing_was_found() -> None:
    datasets._report_empty_folders([], "scans", False)
    with pytest.raises(DataError, match="^no scans in 08, 09$"):
        datasets._report_empty_folders(["08", "09"], "scans", False)
    with pytest.warns(UserWarning, match="^no scans in 09$"):
        datasets._report_empty_folders(["09"], "scans", True)


def _png(path: Path, height: int, width: int) -> Path:
    import cv2
    import numpy as np

    cv2.imwrite(str(path), np.zeros((height, width), dtype=np.uint8))
    return path


def test_a_pngs_size_comes_from_its_header(tmp_path: Path) -> None:
    assert datasets._png_size(_png(tmp_path / "a.png", 375, 1242)) == (375, 1242)
    (tmp_path / "b.png").write_bytes(b"GIF89a" + bytes(30))
    with pytest.raises(DataError, match=r"b.png: not a PNG image$"):
        datasets._png_size(tmp_path / "b.png")
    (tmp_path / "c.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    with pytest.raises(DataError, match=r"c.png: not a PNG image$"):
        datasets._png_size(tmp_path / "c.png")


def test_normalisation_is_the_recipes_else_the_data_sets_stats_else_semantic_kittis(tmp_path: Path) -> None:
    recipe = load_recipe(RECIPES / "demo_cpu.yaml", [f"data.root={tmp_path}"])
    data = recipe.data
    given = data.model_copy(update={"range_image": data.range_image.model_copy(
        update={"means": [1, 2, 3, 4, 5], "stds": [6, 7, 8, 9, 10]})})
    assert normalisation(given) == ((1, 2, 3, 4, 5), (6, 7, 8, 9, 10))
    with pytest.warns(UserWarning, match="stats.json is missing"):
        assert normalisation(data) == (datasets.SEMANTIC_KITTI_MEANS, datasets.SEMANTIC_KITTI_STDS)
    (tmp_path / "stats.json").write_text(json.dumps({"means": [0.5] * 5, "stds": [2.0] * 5}))
    assert normalisation(data) == ((0.5,) * 5, (2.0,) * 5)


@pytest.mark.parametrize("split, purpose, message", [
    ("test", "fusion", "split must be 'train' or 'valid', got 'test'"),
    ("train", "radar", "purpose must be one of "),
])
def test_build_dataset_refuses_an_unknown_split_or_purpose(split, purpose, message) -> None:
    recipe = load_recipe(RECIPES / "demo_cpu.yaml")
    with pytest.raises(ValueError) as refused:
        build_dataset(recipe.data, split, purpose)
    assert str(refused.value).startswith(message)
