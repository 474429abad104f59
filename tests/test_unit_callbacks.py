"""The stage loop's callbacks on a stand-in runner and state: at which iterations each one
validates, checkpoints or logs, what it writes, and the default validation interval."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
from torch import nn

from pyfu_registry.train import callbacks
from pyfu_registry.train.callbacks import (Curves, EndOfStageChecks, FinalCheckpoint, PeriodicCheckpoint,
                                           PeriodicValidation, ProgressBar, ThroughputLog, validation_interval)
from pyfu_registry.train.distributed import DistContext


class Runner:
    """Records what the callbacks ask of the stage runner."""

    def __init__(self, tmp_path: Path | None = None, **config) -> None:
        fields = {"val_every": None, "epochs": None, "checkpoint_every": 1000, "name": "fusion", **config}
        self.config = SimpleNamespace(**fields)
        self.recipe = SimpleNamespace(name="tiny", train=SimpleNamespace(log_every=config.get("log_every", 1)))
        self.ctx = DistContext()
        self.dir = tmp_path
        self.calls: list[tuple] = []
        self.log = SimpleNamespace(write=lambda kind, **fields: self.calls.append(("log", kind, fields)))

    def validate(self, state) -> None:
        self.calls.append(("validate", state.iteration))

    def checkpoint(self, state, *, complete: bool, extra=None) -> None:
        self.calls.append(("checkpoint", state.iteration, complete, extra))

    def check_ranks(self, state):
        return {"identical": True}

    def check_frozen(self, state):
        return {"lidar_backbone": "abc"}


def steps(callback, max_iterations: int, iters_per_epoch: int = 1000, **state):
    """Run ``after_step`` for iterations 1..max_iterations."""
    run = SimpleNamespace(iteration=0, max_iterations=max_iterations, iters_per_epoch=iters_per_epoch, **state)
    for it in range(1, max_iterations + 1):
        run.iteration = it
        callback.after_step(run)
    return run


@pytest.mark.parametrize("val_every, epochs, max_iterations, interval", [
    (7, None, 100, 7), (7, 5, 100, 7), (None, 4, 100, None), (None, 3, 100, 25), (None, None, 100, 25),
    (None, None, 20, 10), (None, None, 43, 10), (None, None, 47, 11)])
def test_the_validation_interval(val_every, epochs, max_iterations, interval) -> None:
    assert validation_interval(val_every, epochs, max_iterations) == interval
    assert (callbacks.DEFAULT_VALIDATIONS, callbacks.MIN_VAL_EVERY) == (4, 10)


def test_validation_runs_every_val_every_before_the_end_and_once_at_the_end() -> None:
    runner = Runner(val_every=3)
    callback = PeriodicValidation(runner)
    state = steps(callback, 10)
    assert runner.calls == [("validate", 3), ("validate", 6), ("validate", 9)]  # 10 is the stage's end
    callback.after_stage(state)
    assert runner.calls[-1] == ("validate", 10)


def test_an_epochs_stage_validates_at_each_epochs_end() -> None:
    runner = Runner(epochs=2)
    steps(PeriodicValidation(runner), 8, iters_per_epoch=4)
    assert runner.calls == [("validate", 4)]  # every = 10 (the minimum): only the epoch end before 8
    runner = Runner()
    steps(PeriodicValidation(runner), 40)
    assert runner.calls == [("validate", 10), ("validate", 20), ("validate", 30)]


def test_checkpoints_every_checkpoint_every_iterations_before_the_last() -> None:
    runner = Runner(checkpoint_every=3)
    steps(PeriodicCheckpoint(runner), 9)
    assert runner.calls == [("checkpoint", 3, False, None), ("checkpoint", 6, False, None)]


class Meter:
    def __init__(self) -> None:
        self.windows: list[tuple] = []
        self.samples_per_s, self.frozen_s_per_step, self.trainable_s_per_step = 12.5, 0.25, 0.5

    def window(self):
        return SimpleNamespace(loss=1.5, samples_per_s=10.0, frozen_s=0.1, trainable_s=0.2, steps=1)

    def next_window(self, window, count: bool) -> None:
        self.windows.append(count)


def test_the_throughput_log_writes_each_window_and_the_last_iteration() -> None:
    runner = Runner(log_every=2)
    meter = Meter()
    state = steps(ThroughputLog(runner), 5, meter=meter, epoch_of_step=0,
                  schedule=SimpleNamespace(lr=lambda: 0.01), last_window=None, last_window_iteration=0)
    assert [c[2]["iteration"] for c in runner.calls] == [2, 4, 5]
    assert runner.calls[0] == ("log", "train", {"iteration": 2, "epoch": 0, "loss": 1.5, "lr": 0.01,
                                                "samples_per_s": 10.0, "frozen_s": 0.1, "trainable_s": 0.2})
    assert state.last_window_iteration == 5 and state.last_window.loss == 1.5
    assert meter.windows == [True, True, True]
    runner, meter = Runner(log_every=1), Meter()
    steps(ThroughputLog(runner), 2, meter=meter, epoch_of_step=0, schedule=SimpleNamespace(lr=lambda: 0.1))
    assert meter.windows == [False, True]  # the first window alone (one step) is warm-up


def test_the_final_checkpoint_holds_the_end_checks_and_the_end_record() -> None:
    runner = Runner()
    state = SimpleNamespace(iteration=9, end_checks={"rank_checksum": {}}, meter=Meter(),
                            valid={"miou": 0.5, "area": "overlap crop"})
    FinalCheckpoint(runner).after_stage(state)
    assert runner.calls == [("checkpoint", 9, True, {"rank_checksum": {}}),
                            ("log", "end", {"iteration": 9, "samples_per_s": 12.5, "valid_miou": 0.5,
                                            "valid_area": "overlap crop", "frozen_s_per_step": 0.25,
                                            "trainable_s_per_step": 0.5})]


def test_the_end_of_stage_checks_are_kept_for_the_final_checkpoint() -> None:
    state = SimpleNamespace(stage=SimpleNamespace(part=nn.Linear(1, 1)))
    EndOfStageChecks(Runner()).after_stage(state)
    assert state.end_checks == {"rank_checksum": {"identical": True},
                                "frozen_check": {"ok": True, "digests": {"lidar_backbone": "abc"}}}


def test_the_curves_picture_is_drawn_from_the_metrics_log(tmp_path: Path, monkeypatch) -> None:
    drawn = []
    monkeypatch.setattr("pyfu_registry.train.plots.plot_training_curves",
                        lambda metrics, out, title="": drawn.append((metrics, out, title)))
    Curves(Runner(tmp_path)).after_stage(SimpleNamespace())
    assert drawn == [(tmp_path / "metrics.jsonl", tmp_path / "curves.png", "tiny: stage fusion")]
    runner = Runner(tmp_path)
    runner.ctx = DistContext(rank=1, world_size=2)
    Curves(runner).after_stage(SimpleNamespace())
    assert len(drawn) == 1  # rank 0 alone draws


def test_the_progress_bar_counts_steps_and_shows_the_latest_window(capsys) -> None:
    bar = ProgressBar("lidar")
    window = SimpleNamespace(loss=0.12345, samples_per_s=7.25, steps=2)
    state = SimpleNamespace(max_iterations=4, iteration=1, last_window=None, last_window_iteration=0,
                            schedule=SimpleNamespace(lr=lambda: 0.001))
    bar.before_stage(state)
    assert (bar.bar.total, bar.bar.n, bar.bar.desc) == (4, 1, "lidar")
    state.iteration, state.last_window, state.last_window_iteration = 2, window, 2
    bar.after_step(state)
    assert bar.bar.n == 2 and bar.bar.postfix == "loss=0.123, lr=1.00e-03, samples_s=7.2"
    state.iteration = 3  # the window is older than this step: the postfix stays
    window.loss = 9.0
    bar.after_step(state)
    assert bar.bar.postfix == "loss=0.123, lr=1.00e-03, samples_s=7.2"
    bar.close(state)
    assert "lidar" in capsys.readouterr().err
    ProgressBar("unused").close(state)  # closing a bar never started is fine
