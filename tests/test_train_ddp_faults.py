"""A rank of a real two-process torchrun (gloo on CPU) stopped: the other rank exits in bounded
time (train.collective_timeout_min) with our message naming it and the stage, no traceback of ours
(a killed rank: the two-node test of test_train_ddp.py); ``data synth``'s workers die with it."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from train_fixtures import tiny_recipe_data, tiny_root, write_recipe  # noqa: F401  (fixture)

#: torchrun as this interpreter's module (the ``torchrun`` script of a copied venv may name another python).
TORCHRUN = [sys.executable, "-m", "torch.distributed.run"]
ENV = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        current = todo.pop()
        try:
            children = Path(f"/proc/{current}/task/{current}/children").read_text().split()
        except OSError:
            continue
        found += [int(c) for c in children]
        todo += [int(c) for c in children]
    return found


def _rank_pid(launcher: int, rank: int) -> int | None:
    for pid in _descendants(launcher):
        try:
            environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"RANK={rank}".encode() in environ and b"LOCAL_RANK=" + str(rank).encode() in environ:
            return pid
    return None


def _running(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _training_started(out: Path) -> bool:
    log = out / "lidar" / "metrics.jsonl"
    return log.is_file() and '"event": "train"' in log.read_text()


@pytest.mark.slow
@pytest.mark.parametrize("fault", [signal.SIGSTOP])  # a killed rank: tests/test_train_ddp.py (two nodes)
def test_a_stopped_or_killed_rank_ends_the_run_with_our_message(tiny_root, tmp_path, fault):
    out = tmp_path / "ddp"
    stages = [{"name": "lidar", "iterations": 2000, "batch_size": 1, "optimizer": {"name": "sgd", "lr": 0.01},
               "checkpoint_every": 100000, "val_every": 100000}]
    recipe = write_recipe(tmp_path / "ddp.yaml", tiny_recipe_data(tiny_root, out, stages, collective_timeout_min=0.15))
    proc = subprocess.Popen([*TORCHRUN, "--standalone", "--nproc_per_node=2", "-m", "pyfu_registry.cli", "train",
                             str(recipe)], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    watchdog = threading.Timer(300, os.killpg, (proc.pid, signal.SIGKILL))  # never hangs the suite
    watchdog.start()
    victim, waited, lines = None, None, []
    try:
        deadline = time.monotonic() + 240
        while not _training_started(out):
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "training never started"
            time.sleep(0.2)
        victim = _rank_pid(proc.pid, 1)
        assert victim is not None
        os.kill(victim, fault)
        t0 = time.monotonic()
        for line in proc.stderr:
            lines.append(line)
            if waited is None and "lost contact with the other ranks" in line:
                waited = time.monotonic() - t0
                with contextlib.suppress(ProcessLookupError):  # a stopped rank would keep torchrun waiting
                    os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=120)
    finally:
        watchdog.cancel()
        if victim is not None:
            for sig in (signal.SIGCONT, signal.SIGKILL):
                try:
                    os.kill(victim, sig)
                except ProcessLookupError:
                    pass
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    err = "".join(lines)
    assert proc.returncode != 0
    assert "pyfu: error: rank 0 of 2: stage 'lidar': lost contact with the other ranks" in err, err[-3000:]
    assert "train.collective_timeout_min = 0.15 min" in err
    assert waited is not None and waited < 120  # bounded: not torch's 30 minutes


@pytest.mark.slow
def test_data_synth_workers_die_with_it(tmp_path):
    out = tmp_path / "synth"
    proc = subprocess.Popen([sys.executable, "-m", "pyfu_registry.cli.main", "data", "synth", "--out", str(out),
                             "--scans", "400", "--sequences", "00", "--beams", "16", "--columns", "256",
                             "--image-size", "32x96", "--workers", "2"], env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while len(workers) < 2:
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline
        workers = _descendants(proc.pid)
        time.sleep(0.1)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 20
    alive = workers
    while alive and time.monotonic() < deadline:
        alive = [pid for pid in workers if _running(pid)]
        time.sleep(0.2)
    assert not alive, f"synth workers {alive} outlived their parent"
    assert not [p for p in out.rglob(".*") if ".tmp" in p.name]
