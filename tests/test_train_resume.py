"""Checkpoints: weights_only payloads, atomic writes, and resume equal to an uninterrupted run."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pyfu_registry.train.checkpoint import capture_rng, check_plain, load_checkpoint, restore_rng, save_checkpoint
from pyfu_registry.train.engine import train
from pyfu_registry.train.losses import cached_class_weights, log_frequency_weights, weighted_cross_entropy
from pyfu_registry.train.metrics_log import read_metrics
from pyfu_registry.train.schedule import PolySchedule
from train_fixtures import tiny_recipe, tiny_root  # noqa: F401  (fixture)


def test_resume_after_interruption_matches_uninterrupted_run(tiny_root, tmp_path):
    stages = [{"name": "lidar", "iterations": 5, "batch_size": 2, "checkpoint_every": 2, "flip": 0.5,
               "optimizer": {"name": "sgd", "lr": 0.01}}]
    straight = train(tiny_recipe(tiny_root, tmp_path / "straight", stages))[0]
    recipe = tiny_recipe(tiny_root, tmp_path / "resumed", stages)
    first = train(recipe, stop_after=3)[0]
    assert not first.complete and first.iterations == 3
    assert not load_checkpoint(first.checkpoint)["complete"]
    resumed = train(recipe, resume=True)[0]
    assert resumed.complete and resumed.iterations == 5
    a = load_checkpoint(straight.checkpoint)["model"]
    b = load_checkpoint(resumed.checkpoint)["model"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    events = [r["event"] for r in read_metrics(resumed.directory / "metrics.jsonl")]
    assert "stopped" in events and "resume" in events
    # Resuming a finished stage skips it.
    again = train(recipe, resume=True)[0]
    assert again.skipped and again.complete


def test_checkpoint_holds_only_tensors_and_primitives(tmp_path):
    payload = {"model": {"w": torch.ones(2)}, "rng": [capture_rng()], "meta": {"a": [1, 2.0, "x", None, (3, 4)]}}
    path = save_checkpoint(tmp_path / "c.pt", payload)
    assert not list(tmp_path.glob(".c.pt.*"))  # no temporary file left behind
    loaded = torch.load(path, weights_only=True)
    assert loaded["format"] == "pyfu-checkpoint/1"
    with pytest.raises(TypeError, match="not a tensor or primitive"):
        save_checkpoint(tmp_path / "bad.pt", {"model": {}, "obj": object()})
    assert not (tmp_path / "bad.pt").exists()
    with pytest.raises(TypeError):
        check_plain({"x": np.float64(1.0)})


def test_rng_round_trip():
    state = capture_rng()
    expected = (torch.rand(3), np.random.rand(3), __import__("random").random())
    restore_rng(state)
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1])
    assert __import__("random").random() == expected[2]


def test_class_weights_log_frequency_and_cache(tmp_path):
    counts = [5, 10, 0, 30]  # class 0 is ignored: n = 40
    assert log_frequency_weights(counts) == pytest.approx([0.0, math.log(4), 0.0, math.log(40 / 30)])
    labels = [torch.tensor([[1, 3, 3, 0]]), torch.tensor([[3, 3, 1, 2]])]
    cache = tmp_path / "w.json"
    first = cached_class_weights(cache, "lidar", {"root": "x"}, iter(labels), 4)
    assert first == pytest.approx([0.0, math.log(7 / 2), math.log(7), math.log(7 / 4)])
    assert cached_class_weights(cache, "lidar", {"root": "x"}, None, 4) == first  # served from the cache
    with pytest.raises(ValueError):
        cached_class_weights(cache, "lidar", {"root": "changed"}, None, 4)


def test_weighted_cross_entropy_ignores_class_zero():
    logits = torch.zeros(1, 3, 1, 2, requires_grad=True)
    target = torch.tensor([[[0, 0]]])
    loss = weighted_cross_entropy(logits, target, torch.tensor([0.0, 1.0, 1.0]))
    assert loss.item() == 0.0
    loss.backward()  # still connected to the graph
    target = torch.tensor([[[1, 0]]])
    assert weighted_cross_entropy(logits, target, torch.tensor([0.0, 2.0, 1.0])).item() == pytest.approx(math.log(3))


def test_poly_schedule_per_iteration():
    param = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([{"params": [param], "lr": 0.1}], lr=0.1)
    schedule = PolySchedule(opt, 10, 0.9)
    lrs = []
    for _ in range(10):
        lrs.append(schedule.lr())
        schedule.step()
    assert lrs[0] == pytest.approx(0.1) and lrs[5] == pytest.approx(0.1 * 0.5 ** 0.9)
    assert schedule.lr() == 0.0
    state = schedule.state_dict()
    other = PolySchedule(opt, 10, 0.9)
    other.load_state_dict(state)
    assert other.iteration == 10 and other.lr() == 0.0
