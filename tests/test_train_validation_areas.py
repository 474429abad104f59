"""Every validation figure names its area; the lidar stage is also measured on the overlap crop;
stages validate four times by default; pictures use distinct colours and spread frames."""

from __future__ import annotations

import itertools

import pytest

from pyfu_registry.cli.train_cmd import _valid_cell
from pyfu_registry.data.label_config import DATASET_LABEL_CONFIG, load_label_config
from pyfu_registry.demo import DemoConfig
from pyfu_registry.palette import MIN_DISTANCE, colour_distance, picture_colours
from pyfu_registry.pictures import spread_indices
from pyfu_registry.train.callbacks import validation_interval
from pyfu_registry.train.metrics_log import read_metrics
from pyfu_registry.train.plots import plot_training_curves, valid_series
from pyfu_registry.train.validation import format_valid
from train_fixtures import tiny_root, trained_run  # noqa: F401  (fixtures)


def test_each_stage_records_the_areas_it_was_measured_on(trained_run):
    recipe, out, results = trained_run
    expected = {"lidar": ["full range view", "overlap crop"], "camera": ["camera image"], "fusion": ["overlap crop"]}
    for result in results:
        record = read_metrics(out / result.name / "metrics.jsonl", "valid")[-1]
        assert list(record["areas"]) == expected[result.name] and record["area"] == expected[result.name][0]
        assert record["miou"] == result.valid["miou"] == record["areas"][record["area"]]["miou"]
        assert read_metrics(out / result.name / "metrics.jsonl", "end")[-1]["valid_area"] == record["area"]


def test_the_lidar_stages_overlap_figure_counts_the_labelled_pixels_of_the_crop(trained_run):
    from pyfu_registry.train.data_feed import DataSource

    recipe, out, _ = trained_run
    areas = read_metrics(out / "lidar" / "metrics.jsonl", "valid")[-1]["areas"]
    crop = recipe.data.overlap.crop()
    dataset = DataSource.default().build_dataset(recipe.data, "valid", "lidar", None)
    labels = [dataset[i]["range_labels"] for i in range(len(dataset))]
    whole = sum(int((lab != 0).sum()) for lab in labels)
    inside = sum(int((lab[crop.top:crop.top + crop.height, crop.left:crop.left + crop.width] != 0).sum())
                 for lab in labels)
    assert areas["full range view"]["pixels"] == whole
    assert areas["overlap crop"]["pixels"] == inside < whole


def test_a_validation_line_and_the_train_table_name_every_area():
    valid = {"miou": 0.302, "area": "full range view",
             "areas": {"full range view": {"miou": 0.302}, "overlap crop": {"miou": 0.24}}}
    line = format_valid(valid)
    assert line == ("valid mIoU 30.2 % on the full range view (range-view pixels), "
                    "24.0 % on the overlap crop (range-view pixels)")
    assert format_valid({"miou": 0.5}) == "valid mIoU 50.0 % on the area not recorded (range-view pixels)"
    row = {"valid_miou": 0.302, "valid_area": "full range view",
           "valid_miou_by_area": {a: p["miou"] for a, p in valid["areas"].items()}}
    assert _valid_cell(row) == "30.2 full range view / 24.0 overlap crop"
    assert _valid_cell({**row, "valid_miou": None}) == "-"


@pytest.mark.parametrize("given, epochs, iterations, expected", [
    (None, None, 160, 40), (None, None, 80, 20), (None, None, 90, 22), (None, None, 3, 10), (7, None, 100, 7),
    (None, 4, 100, None), (None, 2, 100, 25)])
def test_validation_interval(given, epochs, iterations, expected):
    assert validation_interval(given, epochs, iterations) == expected


def test_every_demo_stage_validates_at_least_four_times_by_default():
    for name, iterations in DemoConfig().iterations.items():
        every = validation_interval(None, None, iterations)
        points = len([it for it in range(1, iterations) if it % every == 0]) + 1  # + the stage's end
        assert points >= 4, name


def test_curves_plot_one_labelled_line_per_area(tmp_path):
    import json

    log = tmp_path / "metrics.jsonl"
    records = [{"event": "train", "iteration": i, "loss": 1.0 / i, "lr": 0.01} for i in range(1, 9)]
    records += [{"event": "valid", "iteration": i, "miou": 0.1 * i, "area": "full range view",
                 "areas": {"full range view": {"miou": 0.1 * i}, "overlap crop": {"miou": 0.05 * i}}} for i in (2, 4, 6, 8)]
    records.append({"event": "valid", "iteration": 9, "miou": 0.3})  # an older log: no area recorded
    log.write_text("".join(json.dumps(r) + "\n" for r in records))
    series = valid_series(read_metrics(log, "valid"))
    assert list(series) == ["full range view", "overlap crop", "area not recorded"]
    assert series["overlap crop"] == ([2, 4, 6, 8], pytest.approx([10.0, 20.0, 30.0, 40.0]))
    assert plot_training_curves(log, tmp_path / "curves.png", title="t").stat().st_size > 1000


@pytest.mark.parametrize("config", sorted(set(DATASET_LABEL_CONFIG.values())))
def test_picture_colours_are_distinct(config):
    labels = load_label_config(config)
    colours = picture_colours(labels).astype(float)
    for i, j in itertools.combinations(range(1, labels.num_classes), 2):
        assert colour_distance(colours[i], colours[j]) >= MIN_DISTANCE, (labels.class_names[i], labels.class_names[j])
    names = list(labels.class_names)
    if "road" in names:  # the classes readers know keep the dev kit's colour
        assert (colours[names.index("road")] == labels.colours_rgb[names.index("road")]).all()


def test_semantic_kitti_pairs_the_dev_kit_draws_alike_are_told_apart():
    labels = load_label_config("semantic-kitti")
    names, colours = list(labels.class_names), picture_colours(labels).astype(float)
    for a, b in (("person", "traffic-sign"), ("road", "bicyclist")):
        dev_kit = colour_distance(labels.colours_rgb[names.index(a)], labels.colours_rgb[names.index(b)])
        assert dev_kit < MIN_DISTANCE <= colour_distance(colours[names.index(a)], colours[names.index(b)])


def test_picture_frames_spread_over_the_sequence():
    assert spread_indices(45, 4) == [0, 15, 29, 44]
    assert spread_indices(3, 8) == [0, 1, 2]
    assert spread_indices(10, 1) == [0] and spread_indices(0, 4) == []
