"""Folder locks with real processes: a second ``pyfu train`` into a held folder is refused naming the
holder, a dead holder's lock is taken over with a line saying so, and a stage another process
trains in a shared store is waited for and then reused."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pyfu_registry.locks import LockHeld, folder_lock, lock_holder
from train_fixtures import tiny_recipe, tiny_recipe_data, tiny_root, write_recipe  # noqa: F401  (fixture)

ENV = dict(os.environ, OMP_NUM_THREADS="1")
PYFU = [sys.executable, "-m", "pyfu_registry.cli.main"]
HOLD = ("import sys, time\nfrom pyfu_registry.locks import folder_lock\n"
        "with folder_lock(sys.argv[1], 'test folder'):\n    print('held', flush=True)\n    time.sleep(120)\n")


def _holder(folder: Path) -> subprocess.Popen:
    """A second process holding ``folder``'s lock (returns once it holds it)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True, env=ENV)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _wait_for_holder(folder: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while lock_holder(folder) is None:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the first run never locked its folder"
        time.sleep(0.05)


def test_a_held_folder_is_refused_naming_the_holder_and_a_dead_one_taken_over(tmp_path):
    folder = tmp_path / "out"
    proc = _holder(folder)
    try:
        holder = lock_holder(folder)
        assert holder is not None and holder.pid == proc.pid and holder.host == socket.gethostname()
        with pytest.raises(LockHeld, match=rf"pid {proc.pid} on {socket.gethostname()}, started 20"):
            with folder_lock(folder, "test folder"):
                pass
    finally:
        proc.kill()
        proc.wait()
    said: list[str] = []
    with folder_lock(folder, "test folder", announce=said.append):
        assert lock_holder(folder).pid == os.getpid()
    assert len(said) == 1 and f"from pid {proc.pid}" in said[0] and "no longer running" in said[0]
    with folder_lock(folder, "test folder", announce=said.append):  # released cleanly: nothing to take over
        pass
    assert len(said) == 1


def test_waiting_gives_up_after_its_timeout(tmp_path):
    proc = _holder(tmp_path / "out")
    try:
        t0 = time.monotonic()
        with pytest.raises(LockHeld, match="still in use .* after 1 s of waiting"):
            with folder_lock(tmp_path / "out", "test folder", wait=True, timeout_s=1.0, announce=lambda _: None):
                pass
        assert time.monotonic() - t0 < 10
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.slow
def test_two_pyfu_train_into_one_folder_the_second_refused(tiny_root, tmp_path):
    out = tmp_path / "run"
    stages = [{"name": "lidar", "iterations": 40, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    recipe = write_recipe(tmp_path / "r.yaml", tiny_recipe_data(tiny_root, out, stages))
    first = subprocess.Popen([*PYFU, "train", str(recipe)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=ENV)
    try:
        _wait_for_holder(out, first)
        second = subprocess.run([*PYFU, "train", str(recipe), "--overwrite"], capture_output=True, text=True,
                                env=ENV, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"is in use by pid {first.pid} on {socket.gethostname()}" in second.stderr
        assert "Traceback" not in second.stderr
    finally:
        out_, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    records = [json.loads(line) for line in (out / "lidar" / "metrics.jsonl").read_text().splitlines()]
    assert [r["event"] for r in records].count("start") == 1  # one run wrote the log, once
    assert len([r for r in records if r["event"] == "train"]) == len({r["iteration"] for r in records
                                                                      if r["event"] == "train"})


SCRIPT = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from train_fixtures import tiny_recipe
from pyfu_registry.train.engine import train
recipe = tiny_recipe(Path({root!r}), Path({out!r}), {stages!r})
print([r.reused for r in train(recipe, stage_store=Path({store!r}))], flush=True)
"""


@pytest.mark.slow
def test_a_stage_another_process_trains_in_the_store_is_waited_for_then_reused(tiny_root, tmp_path):
    store = tmp_path / "store"
    stages = [{"name": "lidar", "iterations": 30, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    script = SCRIPT.format(tests=str(Path(__file__).parent), root=str(tiny_root), out=str(tmp_path / "a"),
                           stages=stages, store=str(store))
    first = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=ENV)
    try:
        deadline = time.monotonic() + 120
        while not any(lock_holder(p) for p in store.glob("*")) if store.is_dir() else True:
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        from pyfu_registry.train.engine import train

        results = train(tiny_recipe(tiny_root, tmp_path / "b", stages), stage_store=store)
    finally:
        out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert out.strip() == "[False]"  # the first trained it
    assert [r.reused for r in results] == [True]  # the second waited, then reused it (not retrained)


def test_sigkilled_pyfu_train_leaves_a_lock_the_next_run_takes_over(tiny_root, tmp_path):
    out = tmp_path / "run"
    stages = [{"name": "lidar", "iterations": 400, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]
    recipe = write_recipe(tmp_path / "r.yaml", tiny_recipe_data(tiny_root, out, stages))
    first = subprocess.Popen([*PYFU, "train", str(recipe)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env=ENV)
    _wait_for_holder(out, first)
    os.kill(first.pid, signal.SIGKILL)
    first.wait()
    said: list[str] = []
    with folder_lock(out, "--out (train.out_dir)", announce=said.append):
        pass
    assert said and f"pid {first.pid}" in said[0] and "taking over" in said[0]
