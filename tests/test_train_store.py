"""The stage store: folders named by fingerprint, finished stages reused, changed ones retrained;
``--resume`` refuses a checkpoint of another fingerprint."""

from __future__ import annotations

import pytest
import torch

from pyfu_registry.train.checkpoint import load_checkpoint
from pyfu_registry.train.engine import train
from pyfu_registry.train.stage_files import ResumeRefused
from train_fixtures import tiny_recipe, tiny_root  # noqa: F401  (fixture)

STAGES = [{"name": "lidar", "iterations": 2, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}},
          {"name": "camera", "iterations": 1, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]


@pytest.mark.slow
def test_store_reuses_finished_stages_and_retrains_changed_ones(tiny_root, tmp_path):
    store = tmp_path / "store"
    first = train(tiny_recipe(tiny_root, tmp_path / "a", STAGES), stage_store=store)
    assert [r.reused for r in first] == [False, False]
    for result in first:
        assert result.directory == store / result.fingerprint.digest
        assert load_checkpoint(result.checkpoint)["fingerprint"]["digest"] == result.fingerprint.digest
    assert first[1].fingerprint.parts["upstream.lidar"] == first[0].fingerprint.digest
    assert not (tmp_path / "a").exists()  # nothing under out_dir in store mode

    # Another output folder, the camera stage's rate changed: lidar reused, camera retrained.
    changed = [STAGES[0], dict(STAGES[1], optimizer={"name": "adam", "lr": 0.001})]
    second = train(tiny_recipe(tiny_root, tmp_path / "b", changed), stage_store=store)
    assert [r.reused for r in second] == [True, False]
    assert second[0].fingerprint.digest == first[0].fingerprint.digest
    assert second[1].fingerprint.digest != first[1].fingerprint.digest
    before = load_checkpoint(first[0].checkpoint)["model"]
    assert all(torch.equal(v, load_checkpoint(second[0].checkpoint)["model"][k]) for k, v in before.items())

    # Only the camera stage, same recipe as the first run: reused, its upstream read from the store.
    third = train(tiny_recipe(tiny_root, tmp_path / "c", STAGES), stages=["camera"], stage_store=store)
    assert third[0].reused and third[0].directory == first[1].directory


def test_resume_refuses_a_changed_learning_rate_naming_it(tiny_root, tmp_path):
    stages = [dict(STAGES[0], iterations=3)]
    train(tiny_recipe(tiny_root, tmp_path / "run", stages), stop_after=1)
    changed = tiny_recipe(tiny_root, tmp_path / "run", stages, overrides=["train.stages[0].optimizer.lr=0.01"])
    with pytest.raises(ResumeRefused, match=r"train\.stages\[0\]\.optimizer\.lr: 0\.002 → 0\.01"):
        train(changed, resume=True)
    # What cannot change the result may change: more logging, another checkpoint interval.
    free = tiny_recipe(tiny_root, tmp_path / "run", stages, overrides=["train.log_every=5",
                                                                       "train.stages[0].checkpoint_every=7"])
    assert train(free, resume=True)[0].complete
