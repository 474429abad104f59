"""A real two-process DistributedDataParallel run (gloo on CPU) through torchrun."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

from pyfu_registry.train.checkpoint import load_checkpoint
from pyfu_registry.train.metrics_log import read_metrics
from train_fixtures import DDP_STAGES, tiny_recipe_data, tiny_root, write_recipe  # noqa: F401  (fixture)

#: ``torchrun`` itself, run by this interpreter (a copied venv's script may name another one).
TORCHRUN = [sys.executable, "-m", "torch.distributed.run"]


def test_torchrun_two_processes_gloo_identical_ranks(tiny_root, tmp_path):
    out = tmp_path / "ddp"
    recipe = write_recipe(tmp_path / "ddp.yaml", tiny_recipe_data(tiny_root, out, DDP_STAGES))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    command = [*TORCHRUN, "--standalone", "--nproc_per_node=2", "-m", "pyfu_registry.cli", "train", str(recipe),
               "--json"]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    for stage in ("lidar", "camera", "fusion"):
        log = out / stage / "metrics.jsonl"
        start = read_metrics(log, "start")
        assert len(start) == 1 and start[0]["world_size"] == 2  # rank 0 alone writes the log
        checksum = read_metrics(log, "rank_checksum")[0]
        assert checksum["world_size"] == 2 and checksum["identical"]
        assert checksum["per_rank"][0] == checksum["per_rank"][1]
        payload = load_checkpoint(out / stage)
        assert payload["world_size"] == 2 and len(payload["rng"]) == 2  # RNG state of each rank
        assert not torch.equal(payload["rng"][0]["torch"], payload["rng"][1]["torch"])
    frozen = read_metrics(out / "fusion" / "metrics.jsonl", "frozen_check")[0]
    assert frozen["ok"]
    # Each stage trained on 2 x batch 2 = 4 samples per iteration.
    train_records = read_metrics(out / "lidar" / "metrics.jsonl", "train")
    assert len(train_records) == 2
