"""Ctrl-C / SIGTERM during training, with real subprocesses and signals at random moments: the
interrupted run checkpoints a consistent state, and ``--resume`` ends bit-identical to an
uninterrupted run."""

from __future__ import annotations

import contextlib

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from pyfu_registry.train.checkpoint import load_checkpoint
from pyfu_registry.train.engine import train
from pyfu_registry.train.metrics_log import read_metrics
from train_fixtures import REPO, tiny_recipe, tiny_recipe_data, tiny_root, write_recipe  # noqa: F401  (fixture)

STAGES = [{"name": "lidar", "iterations": 16, "batch_size": 2, "checkpoint_every": 5, "flip": 0.5,
           "optimizer": {"name": "sgd", "lr": 0.01}}]
MOMENTS = random.Random(os.environ.get("PYFU_TEST_SEED", str(time.time_ns()))).sample(range(1, 14), 3)


@contextlib.contextmanager
def one_torch_thread():
    """The interrupted run is a subprocess on one thread; the in-process runs it is compared with
    use one thread too (float results depend on the thread count through reduction order); the
    engine's thread default reads OMP_NUM_THREADS, so it is set here as for the subprocess."""
    before, env = torch.get_num_threads(), os.environ.get("OMP_NUM_THREADS")
    torch.set_num_threads(1)
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        torch.set_num_threads(before)
        if env is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = env


@pytest.fixture(scope="module")
def reference(tiny_root, tmp_path_factory) -> dict[str, torch.Tensor]:
    out = tmp_path_factory.mktemp("straight") / "run"
    with one_torch_thread():
        return load_checkpoint(train(tiny_recipe(tiny_root, out, STAGES))[0].checkpoint)["model"]


def _launch(recipe_path: Path, out: Path) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "pyfu_registry.cli", "train", str(recipe_path), "--out", str(out)],
                            env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_iteration(process: subprocess.Popen, metrics: Path, iteration: int, timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"training ended before iteration {iteration}: {process.stderr.read()}")
        if any(r.get("iteration", 0) >= iteration for r in read_metrics(metrics, "train")):
            return
        time.sleep(0.005)
    process.kill()
    pytest.fail(f"iteration {iteration} not reached in {timeout} s")


@pytest.mark.parametrize("signals, moment", [
    pytest.param((signal.SIGINT,), MOMENTS[0], id="sigint", marks=pytest.mark.slow),
    pytest.param((signal.SIGTERM,), MOMENTS[1], id="sigterm"),  # the quick tier's interrupt
    pytest.param((signal.SIGINT, signal.SIGINT), MOMENTS[2], id="sigint-twice", marks=pytest.mark.slow)])
def test_interrupt_then_resume_is_bit_identical(tiny_root, tmp_path, reference, signals, moment):
    out = tmp_path / "run"
    recipe_path = write_recipe(tmp_path / "recipe.yaml", tiny_recipe_data(tiny_root, out, STAGES))
    process = _launch(recipe_path, out)
    _wait_for_iteration(process, out / "lidar" / "metrics.jsonl", moment)
    time.sleep(random.uniform(0, 0.05))  # somewhere inside a step
    for i, signum in enumerate(signals):
        if i:
            time.sleep(0.3)  # signals are not queued: let the first one be handled
        process.send_signal(signum)
    _, stderr = process.communicate(timeout=240)
    context = f"signals {signals} after iteration {moment}; stderr:\n{stderr}"
    # 130 from the CLI; a second SIGINT that lands after the stop finished kills the exiting interpreter (-2)
    assert process.returncode in ((130,) if len(signals) == 1 else (130, -signal.SIGINT)), context
    assert "Traceback" not in stderr, context
    if len(signals) == 1:
        assert "finishes its current step" in stderr and "continue with --resume" in stderr, context

    payload = load_checkpoint(out / "lidar" / "checkpoint.pt")
    assert not payload["complete"], context
    iteration = payload["iteration"]
    assert payload["schedule"]["iteration"] == iteration, context
    tracked = {int(v) for k, v in payload["model"].items() if k.endswith("num_batches_tracked")}
    assert tracked == {iteration}, context  # every BatchNorm saw exactly the checkpointed steps
    if len(signals) == 1:
        assert iteration >= moment, context  # the step in progress finished and was saved
    assert not list((out / "lidar").glob(".checkpoint.pt.*.tmp")), context

    stale = out / "lidar" / ".checkpoint.pt.left-by-a-kill.tmp"
    stale.write_bytes(b"half a checkpoint")
    with one_torch_thread():
        resumed = train(tiny_recipe(tiny_root, out, STAGES), resume=True)[0]
    assert not stale.exists()
    assert resumed.complete
    final = load_checkpoint(resumed.checkpoint)["model"]
    assert final.keys() == reference.keys()
    different = [k for k in final if not torch.equal(final[k], reference[k])]
    assert not different, f"{context}\n{len(different)} tensors differ, e.g. {different[:3]}"
    iterations = [r["iteration"] for r in read_metrics(resumed.directory / "metrics.jsonl", "train")]
    assert iterations == sorted(set(iterations)) == list(range(1, 17))  # no replayed records kept twice
