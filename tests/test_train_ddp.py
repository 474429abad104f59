"""Real DistributedDataParallel runs (gloo on CPU) through torchrun: two processes on one node
train with identical ranks; two "nodes" (two local torchrun agents, node ranks 0 and 1, static
rendezvous on 127.0.0.1) give that run's result bit for bit; a rank killed mid-training makes both
nodes exit within a bounded time, the failure naming the rank (ours and torchrun's)."""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from pyfu_registry.train.checkpoint import load_checkpoint
from pyfu_registry.train.metrics_log import read_metrics
from train_fixtures import DDP_STAGES, tiny_recipe_data, tiny_root, write_recipe  # noqa: F401  (fixture)

#: ``torchrun`` itself, run by this interpreter (a copied venv's script may name another one).
TORCHRUN = [sys.executable, "-m", "torch.distributed.run"]
TRAIN = ["-m", "pyfu_registry.cli", "train"]
#: How long the surviving processes may take to notice a dead rank and exit (they must not hang).
EXIT_BOUND_S = 90
STAGE_NAMES = ("lidar", "camera", "fusion")


def _env() -> dict[str, str]:
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")


@pytest.fixture(scope="module")
def one_node_run(tiny_root, tmp_path_factory) -> Path:
    """The three tiny stages trained once by ``torchrun --standalone --nproc_per_node=2``: the output folder."""
    folder = tmp_path_factory.mktemp("one_node")
    out = folder / "ddp"
    recipe = write_recipe(folder / "ddp.yaml", tiny_recipe_data(tiny_root, out, DDP_STAGES))
    done = subprocess.run([*TORCHRUN, "--standalone", "--nproc_per_node=2", *TRAIN, str(recipe), "--json"],
                          env=_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def test_torchrun_two_processes_gloo_identical_ranks(one_node_run):
    out = one_node_run
    for stage in STAGE_NAMES:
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _node(node_rank: int, port: int, recipe: Path, *extra: str) -> subprocess.Popen:
    """One node's torchrun agent: one process, node rank ``node_rank`` of 2, rendezvous at 127.0.0.1:``port``."""
    command = [*TORCHRUN, "--nnodes=2", "--nproc_per_node=1", f"--node_rank={node_rank}",
               "--master_addr=127.0.0.1", f"--master_port={port}", *TRAIN, str(recipe), *extra]
    return subprocess.Popen(command, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _model_states(out: Path) -> dict[str, dict[str, torch.Tensor]]:
    return {stage: load_checkpoint(out / stage)["model"] for stage in STAGE_NAMES}


@pytest.mark.slow
def test_two_nodes_equal_one_node_with_two_processes_bit_for_bit(tiny_root, one_node_run, tmp_path):
    single_out, multi_out = one_node_run, tmp_path / "two-nodes"
    # with the tensorboard extra, a logger rides along: it must not change a bit, and rank 0 alone writes
    loggers = [{"name": "tensorboard"}] if importlib.util.find_spec("tensorboard") else []
    multi = write_recipe(tmp_path / "two.yaml", tiny_recipe_data(tiny_root, multi_out, DDP_STAGES, loggers=loggers))
    port = _free_port()
    nodes = [_node(rank, port, multi) for rank in (0, 1)]
    outputs = [node.communicate(timeout=300)[0] for node in nodes]
    assert [n.returncode for n in nodes] == [0, 0], "\n".join(o[-3000:] for o in outputs)

    one, two = _model_states(single_out), _model_states(multi_out)
    for stage in one:
        assert one[stage].keys() == two[stage].keys()
        different = [k for k in one[stage] if not torch.equal(one[stage][k], two[stage][k])]
        assert not different, f"stage {stage}: {different[:5]} differ"
        log = multi_out / stage / "metrics.jsonl"
        assert read_metrics(log, "start")[0]["world_size"] == 2
        assert read_metrics(log, "rank_checksum")[0]["identical"]
        losses = [(r["iteration"], r["loss"]) for r in read_metrics(log, "train")]
        assert losses == [(r["iteration"], r["loss"]) for r in read_metrics(single_out / stage / "metrics.jsonl", "train")]
        if loggers:
            assert len(list((multi_out / stage / "tensorboard").glob("events.out.tfevents.*"))) == 1


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found += [int(t) for t in text]
    return found


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds the worker process through /proc (Linux)")
def test_a_rank_killed_mid_training_stops_both_nodes_naming_it(tiny_root, tmp_path):
    out = tmp_path / "killed"
    stages = [{"name": "lidar", "iterations": 400, "batch_size": 2, "checkpoint_every": 1000,
               "optimizer": {"name": "sgd", "lr": 0.01}}]
    recipe = write_recipe(tmp_path / "long.yaml", tiny_recipe_data(tiny_root, out, stages))
    port = _free_port()
    nodes = [_node(rank, port, recipe) for rank in (0, 1)]
    try:
        log = out / "lidar" / "metrics.jsonl"
        deadline = time.monotonic() + 180
        while not (log.is_file() and len(read_metrics(log, "train")) >= 2):
            assert time.monotonic() < deadline and all(n.poll() is None for n in nodes), "training never started"
            time.sleep(0.2)
        workers = _children(nodes[1].pid)
        assert len(workers) == 1, workers
        os.kill(workers[0], signal.SIGKILL)  # node 1's only process: global rank 1
        killed_at = time.monotonic()
        outputs = [node.communicate(timeout=EXIT_BOUND_S)[0] for node in nodes]
        took = time.monotonic() - killed_at
    finally:
        for node in nodes:
            if node.poll() is None:
                node.kill()
    assert took < EXIT_BOUND_S
    print(f"both nodes exited {took:.1f} s after rank 1 was killed")
    assert all(n.returncode != 0 for n in nodes), [n.returncode for n in nodes]
    assert len(read_metrics(out / "lidar" / "metrics.jsonl", "train")) < 400  # it stopped mid-training
    everything = "\n".join(outputs)
    assert re.search(r"rank\s*:?\s*1\b", everything), everything[-4000:]  # torchrun's report
    assert "pyfu: error: rank 0 of 2: stage 'lidar': lost contact with the other ranks" in outputs[0], \
        outputs[0][-3000:]  # ours, from the surviving rank
    assert "SIGKILL" in outputs[1] or "-9" in outputs[1], outputs[1][-3000:]
