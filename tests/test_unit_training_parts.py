"""The training engine's small parts by hand, without training: the poly schedule (and that the
recipe's power reaches it), the optimizer's groups and settings, the class weights and the loss,
and what each stage trains, feeds and compares with."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from torch import nn

from pyfu_registry import build_model, load_recipe
from pyfu_registry.errors import PyfuError
from pyfu_registry.train.config import StageConfig
from pyfu_registry.train.losses import count_labels, log_frequency_weights, weighted_cross_entropy
from pyfu_registry.train.optimizer import make_optimizer
from pyfu_registry.train.schedule import PolySchedule
from pyfu_registry.train.stages import build_stage

DEMO = Path(__file__).resolve().parent.parent / "recipes" / "demo_cpu.yaml"


def _optimizer(lrs=(0.1, 0.01)) -> torch.optim.Optimizer:
    return torch.optim.SGD([{"params": [nn.Parameter(torch.zeros(1))], "lr": lr} for lr in lrs], lr=lrs[0])


def test_poly_schedule_by_hand_with_its_power() -> None:
    optimizer = _optimizer()
    schedule = PolySchedule(optimizer, 10, power=2.0)
    assert [g["lr"] for g in optimizer.param_groups] == [0.1, 0.01]  # factor 1 at iteration 0
    for i in range(1, 11):
        schedule.step()
        factor = (1 - i / 10) ** 2.0
        assert schedule.factor(i) == pytest.approx(factor)
        assert [g["lr"] for g in optimizer.param_groups] == pytest.approx([0.1 * factor, 0.01 * factor])
        assert schedule.lr() == pytest.approx(0.1 * factor)
    assert schedule.factor(12) == 0.0  # past the end: zero, not a complex number
    assert PolySchedule(_optimizer(), 10).factor(5) == pytest.approx(0.5 ** 0.9)  # the paper's default power
    with pytest.raises(ValueError, match="max_iterations"):
        PolySchedule(_optimizer(), 0)


def test_poly_schedule_state_round_trip() -> None:
    schedule = PolySchedule(_optimizer(), 8, power=1.5)
    for _ in range(3):
        schedule.step()
    state = schedule.state_dict()
    assert state == {"iteration": 3, "base_lrs": [0.1, 0.01], "max_iterations": 8, "power": 1.5}
    other_optimizer = _optimizer((0.5, 0.5))
    other = PolySchedule(other_optimizer, 8, power=1.5)
    other.load_state_dict(state)
    assert other.iteration == 3
    assert [g["lr"] for g in other_optimizer.param_groups] == pytest.approx([0.1 * (5 / 8) ** 1.5, 0.01 * (5 / 8) ** 1.5])


def test_the_recipes_power_and_optimizer_settings_reach_the_engine(tiny_root, tmp_path) -> None:
    """A real stage run: the learning rate logged at each step follows the recipe's poly_power."""
    from pyfu_registry.train.engine import train
    from train_fixtures import tiny_recipe

    stages = [{"name": "lidar", "iterations": 4, "batch_size": 2,
               "optimizer": {"name": "sgd", "lr": 0.04, "momentum": 0.5, "weight_decay": 0.001, "poly_power": 3.0}}]
    recipe = tiny_recipe(tiny_root, tmp_path / "run", stages, overrides=["train.log_every=1"])
    train(recipe)
    records = [json.loads(line) for line in (tmp_path / "run" / "lidar" / "metrics.jsonl").read_text().splitlines()]
    lrs = {r["iteration"]: r["lr"] for r in records if r.get("event") == "train"}
    assert sorted(lrs) == [1, 2, 3, 4]
    for iteration, lr in lrs.items():  # logged after the step: the rate of the next one
        assert lr == pytest.approx(0.04 * (1 - iteration / 4) ** 3.0, abs=1e-12), iteration


def test_the_stages_augmentation_reaches_its_training_batches_and_never_validation(tiny_root, tmp_path) -> None:
    """A real stage run on a recording data source: the training split is built with the stage's
    flip and crop and its batches are cropped; validation and the class-weight count get none."""
    from pyfu_registry.data.datasets import build_dataset, collate
    from pyfu_registry.train.data_feed import DataSource
    from pyfu_registry.train.engine import train
    from train_fixtures import tiny_recipe

    built: list = []
    widths: list = []

    def build(config, split, purpose, augment):
        built.append((split, purpose, augment))
        return build_dataset(config, split, purpose, augment)

    def batch(samples):
        widths.append(samples[0]["range_image"].shape[-1])
        return collate(samples)

    stages = [{"name": "lidar", "iterations": 2, "batch_size": 2, "flip": 0.25, "crop": [8, 64], "val_every": 2,
               "val_batches": 1, "optimizer": {"name": "sgd", "lr": 0.01}}]
    train(tiny_recipe(tiny_root, tmp_path / "run", stages), data=DataSource(build, batch))
    augmented = {"flip": 0.25, "crop": (8, 64), "blur": 0.0, "rotation_deg": 0.0}
    assert ("train", "lidar", augmented) in built
    assert [b for b in built if b[2] is not None] == [("train", "lidar", augmented)]
    assert ("valid", "lidar", None) in built and ("train", "lidar", None) in built  # validation, class weights
    assert 64 in widths and 128 in widths  # cropped training batches, full-width validation and counting


def _stage_config(stage: str, **optimizer) -> StageConfig:
    return StageConfig(name=stage, iterations=1, optimizer=optimizer or {"name": "sgd", "lr": 0.1})


def _params() -> list[tuple[str, nn.Parameter]]:
    return [(n, nn.Parameter(torch.zeros(1))) for n in
            ("lidar_backbone.w", "camera_backbone.w", "fusion_network.w", "camera_backbone.b")]


def test_sgd_and_adam_take_the_recipes_settings() -> None:
    params = _params()
    sgd = make_optimizer(_stage_config("lidar", name="sgd", lr=0.2, momentum=0.7, weight_decay=0.003), params)
    assert isinstance(sgd, torch.optim.SGD)
    (group,) = sgd.param_groups
    assert (group["lr"], group["momentum"], group["weight_decay"]) == (0.2, 0.7, 0.003)
    adam = make_optimizer(_stage_config("lidar", name="adam", lr=0.01, weight_decay=0.02), params)
    assert isinstance(adam, torch.optim.Adam)
    assert (adam.param_groups[0]["lr"], adam.param_groups[0]["weight_decay"]) == (0.01, 0.02)


def test_the_camera_backbone_is_its_own_group_in_the_fusion_stage_only() -> None:
    params = _params()
    names = {id(p): n for n, p in params}

    def groups(optimizer):
        return [(sorted(names[id(p)] for p in g["params"]), g["lr"]) for g in optimizer.param_groups]

    fusion = StageConfig(name="fusion", iterations=1, train_camera=True, camera_lr=0.001,
                         optimizer={"name": "sgd", "lr": 0.1})
    assert groups(make_optimizer(fusion, params)) == [
        (["fusion_network.w", "lidar_backbone.w"], 0.1), (["camera_backbone.b", "camera_backbone.w"], 0.001)]
    no_rate = StageConfig(name="fusion", iterations=1, train_camera=True, optimizer={"name": "sgd", "lr": 0.1})
    assert groups(make_optimizer(no_rate, params))[1] == (["camera_backbone.b", "camera_backbone.w"], 0.1)
    assert groups(make_optimizer(_stage_config("camera"), params)) == [
        (["camera_backbone.b", "camera_backbone.w", "fusion_network.w", "lidar_backbone.w"], 0.1)]
    assert groups(make_optimizer(_stage_config("lidar"), params)) == [(["fusion_network.w", "lidar_backbone.w"], 0.1)]


def test_label_counts_and_log_frequency_weights_by_hand() -> None:
    labels = [torch.tensor([[0, 1, 1], [2, 9, -1]]), torch.tensor([1, 3])]
    counts = count_labels(labels, 4)
    assert counts == [1, 3, 1, 1]  # 9 and -1 are out of range: not counted
    n = 5
    assert log_frequency_weights(counts) == pytest.approx([0.0, math.log(n / 3), math.log(n / 1), math.log(n / 1)])
    assert log_frequency_weights([4, 0, 2]) == [0.0, 0.0, 0.0]  # absent class: 0; log(2/2) = 0
    assert log_frequency_weights([5, 0, 0]) == [0.0, 0.0, 0.0]  # nothing labelled


def test_weighted_cross_entropy_by_hand() -> None:
    logits = torch.tensor([[[[2.0, 0.0, 1.0]], [[0.0, 1.0, 1.0]], [[1.0, 3.0, 0.0]]]])  # 1 x 3 x 1 x 3
    target = torch.tensor([[[1, 2, 0]]])
    weight = torch.tensor([0.0, 2.0, 0.5])
    log_p = torch.log_softmax(logits, dim=1)[0, :, 0]
    expected = (2.0 * -log_p[1, 0] + 0.5 * -log_p[2, 1]) / (2.0 + 0.5)  # pixel 3 is ignore (class 0)
    assert weighted_cross_entropy(logits, target, weight).item() == pytest.approx(expected.item())
    unweighted = (-log_p[1, 0] - log_p[2, 1]) / 2
    assert weighted_cross_entropy(logits, target, None).item() == pytest.approx(unweighted.item())
    empty = weighted_cross_entropy(logits.requires_grad_(), torch.zeros_like(target), weight)
    assert empty.item() == 0.0 and empty.requires_grad  # no labelled pixel: zero, still on the graph
    half = weighted_cross_entropy(logits.detach().to(torch.bfloat16), target, weight)
    assert half.dtype == torch.float32


@pytest.fixture(scope="module")
def model():
    return build_model(load_recipe(DEMO))


def test_what_each_stage_trains_feeds_and_compares_with(model) -> None:
    recipe = load_recipe(DEMO)
    batch = {"range_image": torch.randn(2, 5, 32, 512), "camera_image": torch.randn(2, 3, 96, 320),
             "range_labels": torch.arange(2 * 32 * 512).reshape(2, 32, 512) % 20,
             "camera_labels": torch.zeros(2, 96, 320, dtype=torch.long) + 3,
             "mapping": torch.zeros(2, 20, 118, 2)}
    configs = {s.name: s for s in recipe.train.stages}
    lidar = build_stage(configs["lidar"], model)
    assert lidar.trainable == ("lidar_backbone",) and lidar.purpose == "lidar" and lidar.requires == ()
    assert lidar.frozen_inputs(batch)[0] is batch["range_image"] and lidar.target(batch) is batch["range_labels"]
    assert tuple(lidar.part(batch["range_image"]).shape) == (2, 20, 32, 512)  # its own logits at input size
    camera = build_stage(configs["camera"], model)
    assert camera.trainable == ("camera_backbone",) and camera.target(batch) is batch["camera_labels"]
    assert camera.frozen_inputs(batch)[0] is batch["camera_image"]
    fusion = build_stage(configs["fusion"], model)
    assert fusion.trainable == ("fusion_network",) and fusion.requires == ("lidar_backbone", "camera_backbone")
    assert not fusion.find_unused_parameters
    crop = model.crop
    assert torch.equal(fusion.target(batch),
                       batch["range_labels"][:, crop.top:crop.top + crop.height, crop.left:crop.left + crop.width])
    lidar_features, camera_features, mapping = fusion.frozen_inputs(batch)
    assert mapping is batch["mapping"] and not camera_features.logits.requires_grad  # run under no_grad
    trained_camera = build_stage(configs["fusion"].model_copy(update={"train_camera": True}), model)
    assert trained_camera.trainable == ("fusion_network", "camera_backbone") and trained_camera.find_unused_parameters
    assert trained_camera.frozen_inputs(batch)[1] is batch["camera_image"]  # the camera backbone runs in the part
    assert trained_camera.part.camera_backbone is model.camera_backbone


def test_a_lidar_only_recipe_has_no_camera_or_fusion_stage() -> None:
    lidar_only = build_model(load_recipe(DEMO.with_name("demo_lidar_only.yaml")))
    with pytest.raises(PyfuError, match="stage 'camera' needs model.camera_backbone"):
        build_stage(_stage_config("camera"), lidar_only)
    with pytest.raises(PyfuError, match="stage 'fusion' needs a camera backbone and a fusion network"):
        build_stage(_stage_config("fusion"), lidar_only)


def _recount(cache: Path, key: str, fingerprint: dict, labels: list[torch.Tensor], num_classes: int = 3):
    """Class weights through the cache; whether the labels had to be counted (the iterable consumed)."""
    from pyfu_registry.train.losses import cached_class_weights

    counted = []

    def feed():
        counted.append(True)
        yield from labels

    return cached_class_weights(cache, key, fingerprint, feed(), num_classes), bool(counted)


def test_the_class_weight_cache_records_a_digest_of_what_it_holds(tmp_path, capsys) -> None:
    import hashlib

    cache, labels = tmp_path / "class_weights.json", [torch.tensor([1, 1, 1, 2, 0])]
    first, counted = _recount(cache, "lidar", {"data": "a"}, labels)
    assert counted and first == log_frequency_weights([1, 3, 1])
    entry = json.loads(cache.read_text())["lidar"]
    assert entry["counts"] == [1, 3, 1] and entry["fingerprint"] == {"data": "a"}
    text = json.dumps([entry["fingerprint"], entry["counts"], entry["weights"]], sort_keys=True)
    assert entry["digest"] == "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:20]  # the documented form
    assert _recount(cache, "lidar", {"data": "a"}, labels) == (first, False)  # a hit counts nothing

    def edited(change) -> bool:
        entries = json.loads(cache.read_text())
        entries["lidar"] = {**entries["lidar"], **change}
        cache.write_text(json.dumps(entries))
        capsys.readouterr()
        _, counted = _recount(cache, "lidar", {"data": "b"} if "fingerprint" in change else {"data": "a"}, labels)
        return counted and "(edited?); counting them again\n" in capsys.readouterr().err

    assert edited({"fingerprint": {"data": "b"}})  # relabelled for other data: only the digest tells
    _recount(cache, "lidar", {"data": "a"}, labels)
    assert edited({"counts": [1, 30, 1], "weights": log_frequency_weights([1, 30, 1])})  # consistent, but edited
    _recount(cache, "lidar", {"data": "a"}, labels)
    entry = json.loads(cache.read_text())["lidar"]
    assert edited({"weights": [w + 1e-6 for w in entry["weights"]]})  # weights off their counts
    _recount(cache, "lidar", {"data": "a"}, labels)
    assert edited({"counts": [1, 3]})  # one class short

    def signed(counts: list, weights: list) -> dict:  # an edit that recomputes the digest too
        text = json.dumps([{"data": "a"}, counts, weights], sort_keys=True)
        return {"counts": counts, "weights": weights, "digest": "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:20]}

    for counts, weights in (([1, 3, 1], [0.0, 0.1]),  # a weight short
                            ([1, 3], [*log_frequency_weights([1, 3]), 5.0]),  # a count short
                            ([1, 3, 1], [w + 0.5 for w in first])):  # weights that are not their counts'
        _recount(cache, "lidar", {"data": "a"}, labels)
        assert edited(signed(counts, weights)), (counts, weights)
    unsorted = {"z": 1, "a": 2}  # the file is written with sorted keys: the digest must not depend on the order
    _recount(cache, "other", unsorted, labels)
    assert _recount(cache, "other", unsorted, labels)[1] is False
    _recount(cache, "lidar", {"data": "a"}, labels)
    assert edited({"counts": ["many", 3, 1]})  # not numbers
    cache.write_text("{not json")  # a damaged file is an empty cache, written again
    assert _recount(cache, "lidar", {"data": "a"}, labels) == (first, True)
    assert json.loads(cache.read_text())["lidar"]["weights"] == first
    with pytest.raises(ValueError, match="no cached class weights for 'camera' and no labels to count"):
        from pyfu_registry.train.losses import cached_class_weights

        cached_class_weights(cache, "camera", {"data": "a"}, None, 3)


def test_label_counts_are_int64_and_drop_ids_out_of_range() -> None:
    counts = count_labels([torch.tensor([[0, 1, 2, 3, -1]], dtype=torch.int16), torch.tensor([2.0, 2.0])], 3)
    assert counts == [1, 1, 3] and all(type(c) is int for c in counts)  # 3 and -1 are no class of 3
    many = 2**24 + 1  # a count float32 cannot hold exactly (real data sets count billions of points)
    assert count_labels([torch.ones(many, dtype=torch.uint8)], 2) == [0, many]


def test_the_loss_normalises_by_the_weight_of_labelled_pixels_only() -> None:
    logits = torch.tensor([[[[2.0, 0.0, 1.0]], [[0.0, 1.0, 1.0]], [[1.0, 3.0, 0.0]]]])
    target = torch.tensor([[[1, 2, 0]]])
    weight = torch.tensor([5.0, 2.0, 0.5], dtype=torch.float64)  # a weight on class 0 must change nothing
    log_p = torch.log_softmax(logits, dim=1)[0, :, 0]
    expected = (2.0 * -log_p[1, 0] + 0.5 * -log_p[2, 1]) / (2.0 + 0.5)
    loss = weighted_cross_entropy(logits, target, weight)
    assert loss.dtype == torch.float32 and loss.item() == pytest.approx(expected.item())
    small = torch.tensor([0.0, 0.3, 0.2])  # weights of the labelled pixels summing to less than 1
    expected = (0.3 * -log_p[1, 0] + 0.2 * -log_p[2, 1]) / (0.3 + 0.2)
    assert weighted_cross_entropy(logits, target, small).item() == pytest.approx(expected.item())
