"""Callbacks of the stage loop (in the spirit of detectron2's ``HookBase``; "hooks" here are pluggy's).

A callback sees the stage's :class:`~.state.StageState` at four moments:

* ``before_stage(state)`` — once, after set-up (and the restore when resuming);
* ``after_step(state)`` — after every optimizer step (``state.iteration`` already counts it);
* ``after_stage(state)`` — once, when the stage reached its last iteration (not when stopped early);
* ``close(state)`` — always, last (also when stopped or failing).

The runner calls them in list order; each one owns one concern.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from ..recipe.schema import Recipe
    from .config import StageConfig
    from .distributed import DistContext
    from .metrics_log import MetricsLog
    from .state import StageState


class StageRunner(Protocol):
    """What a callback uses of the stage runner (:class:`~.engine.StageRunner` is one); a protocol
    here, so that this module does not import the engine that imports it."""

    recipe: Recipe
    config: StageConfig
    ctx: DistContext
    dir: Path
    log: MetricsLog

    def checkpoint(self, state: StageState, *, complete: bool, extra: dict[str, Any] | None = None) -> None: ...

    def validate(self, state: StageState) -> None: ...

    def check_ranks(self, state: StageState) -> dict[str, Any]: ...

    def check_frozen(self, state: StageState) -> dict[str, str]: ...


class Callback:
    """Base class: every moment is a no-op."""

    def before_stage(self, state: StageState) -> None:
        """Once, before the first step of this run."""

    def after_step(self, state: StageState) -> None:
        """After each optimizer step."""

    def after_stage(self, state: StageState) -> None:
        """Once, when the stage completed its iterations."""

    def close(self, state: StageState) -> None:
        """Always, at the end of this run."""


class ProgressBar(Callback):
    """A tqdm bar on rank 0 (``train.progress``), with the latest window's loss, lr and samples/s."""

    def __init__(self, stage_name: str) -> None:
        self.stage_name = stage_name
        self.bar: Any = None

    def before_stage(self, state: StageState) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=state.max_iterations, initial=state.iteration, desc=self.stage_name,
                        dynamic_ncols=True, file=sys.stderr, leave=True)

    def after_step(self, state: StageState) -> None:
        window = state.last_window
        if window is not None and window.steps and state.last_window_iteration == state.iteration:
            self.bar.set_postfix(loss=f"{window.loss:.3f}", lr=f"{state.schedule.lr():.2e}",
                                 samples_s=f"{window.samples_per_s:.1f}")
        self.bar.update(1)

    def close(self, state: StageState) -> None:
        if self.bar is not None:
            self.bar.close()


class ThroughputLog(Callback):
    """The ``train`` record of each logging window (``train.log_every``, and the last iteration)."""

    def __init__(self, runner: StageRunner) -> None:
        self.runner = runner

    def after_step(self, state: StageState) -> None:
        every = self.runner.recipe.train.log_every
        if state.iteration % every == 0 or state.iteration == state.max_iterations:
            meter = state.meter
            window = meter.window()
            self.runner.log.write("train", iteration=state.iteration, epoch=state.epoch_of_step, loss=window.loss,
                                  lr=state.schedule.lr(), samples_per_s=window.samples_per_s,
                                  frozen_s=window.frozen_s, trainable_s=window.trainable_s)
            state.last_window, state.last_window_iteration = window, state.iteration
            # The first window (the stage's first iteration alone) includes warm-up: not in the totals.
            meter.next_window(window, count=state.iteration > 1 or window.steps > 1)


#: Validation points a stage gets by default (``val_every`` unset): its curve needs several.
DEFAULT_VALIDATIONS = 4
#: ... but not more often than every this many iterations (tiny test stages validate at their end only).
MIN_VAL_EVERY = 10


def validation_interval(val_every: int | None, epochs: int | None, max_iterations: int) -> int | None:
    """Iterations between validations: ``val_every`` when given; else a quarter of the stage (at
    least :data:`MIN_VAL_EVERY`), so the stage's end gives the fourth point; None for an
    ``epochs`` stage of 4+ epochs, which validates at each epoch's end already."""
    if val_every:
        return val_every
    if epochs and epochs >= DEFAULT_VALIDATIONS:
        return None
    return max(MIN_VAL_EVERY, max_iterations // DEFAULT_VALIDATIONS)


class PeriodicValidation(Callback):
    """Validation mIoU every ``val_every`` iterations (by default four times a stage, see
    :func:`validation_interval`), at each epoch's end (``epochs`` stages) and at the stage's end.
    It never touches the training RNG, so its frequency cannot change results."""

    def __init__(self, runner: StageRunner) -> None:
        self.runner = runner

    def after_step(self, state: StageState) -> None:
        config, it = self.runner.config, state.iteration
        if it >= state.max_iterations:
            return
        every = validation_interval(config.val_every, config.epochs, state.max_iterations)
        if (every and it % every == 0) or (config.epochs and it % state.iters_per_epoch == 0):
            self.runner.validate(state)

    def after_stage(self, state: StageState) -> None:
        self.runner.validate(state)


class PeriodicCheckpoint(Callback):
    """A resumable checkpoint every ``checkpoint_every`` iterations (the last one is the final checkpoint)."""

    def __init__(self, runner: StageRunner) -> None:
        self.runner = runner

    def after_step(self, state: StageState) -> None:
        if state.iteration % self.runner.config.checkpoint_every == 0 and state.iteration < state.max_iterations:
            self.runner.checkpoint(state, complete=False)


class EndOfStageChecks(Callback):
    """Rank 0's BatchNorm statistics everywhere, then the cross-rank identity and the frozen-module check."""

    def __init__(self, runner: StageRunner) -> None:
        self.runner = runner

    def after_stage(self, state: StageState) -> None:
        from .distributed import broadcast_state

        broadcast_state(state.stage.part, self.runner.ctx)  # BN statistics of the trainable part
        identity = self.runner.check_ranks(state)
        digests = self.runner.check_frozen(state)
        state.end_checks = {"rank_checksum": identity, "frozen_check": {"ok": True, "digests": digests}}


class FinalCheckpoint(Callback):
    """The complete checkpoint (with the end-of-stage checks) and the ``end`` record."""

    def __init__(self, runner: StageRunner) -> None:
        self.runner = runner

    def after_stage(self, state: StageState) -> None:
        self.runner.checkpoint(state, complete=True, extra=state.end_checks)
        meter = state.meter
        self.runner.log.write("end", iteration=state.iteration, samples_per_s=meter.samples_per_s,
                              valid_miou=state.valid.get("miou"), valid_area=state.valid.get("area"),
                              frozen_s_per_step=meter.frozen_s_per_step,
                              trainable_s_per_step=meter.trainable_s_per_step)


class Curves(Callback):
    """The training-curve picture of the stage's metrics log, on rank 0."""

    def __init__(self, runner: StageRunner) -> None:
        self.runner = runner

    def after_stage(self, state: StageState) -> None:
        from .distributed import barrier
        from .plots import plot_training_curves

        runner = self.runner
        if runner.ctx.is_main:
            plot_training_curves(runner.dir / "metrics.jsonl", runner.dir / "curves.png",
                                 title=f"{runner.recipe.name}: stage {runner.config.name}")
        barrier(runner.ctx)
