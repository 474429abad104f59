"""The staged training engine: runs a recipe's stages in order, each from the previous one's
checkpoint, on CPU, one GPU or many through ``torchrun``.

A stage run is set-up (:meth:`StageRunner.prepare`), a short loop of steps
(:meth:`StageRunner.loop`, :meth:`StageRunner.step`) and callbacks (:mod:`.callbacks`) for
logging, progress, validation, checkpoints, end-of-stage checks and curves. The hand-over
between stages is :mod:`.handover`; a stage's files (where, resume or reuse, lock), :mod:`.stage_files`; what makes a
stage's result, :mod:`.fingerprint`.
"""

from __future__ import annotations

import random
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from ..data.digest import data_digest
from ..errors import PyfuError
from ..outputs import prepare_output_dir
from ..recipe.schema import Recipe
from ..status_lines import say_progress
from ..threads import apply_thread_default
from . import callbacks as cb
from .checkpoint import CheckpointRecord, capture_rng, load_model_state, model_state, restore_rng
from .config import StageConfig
from .data_feed import DataSource, ResumableSampler, augment_options, to_device
from .distributed import (DistContext, RankLost, any_rank, barrier, check_identical, collective_failure, gather_objects,
                          init_distributed, lost_rank_message, shutdown)
from .fingerprint import StageFingerprint
from .freeze import float_checksum, module_digests, set_train_mode, trainable_parameters
from .handover import HandOver, freeze, hand_over
from .interrupt import StopSignals, TrainingInterrupted
from .loggers import LoggerCallback
from .losses import cached_class_weights, weighted_cross_entropy
from .metrics_log import MetricsLog
from .optimizer import make_optimizer
from .precision import Precision, parse_precision
from .schedule import PolySchedule
from .stage_files import StageFiles, hold_lock, stage_files
from .stages import Stage, build_stage
from .state import StageState
from .validation import class_names, format_valid, stage_num_classes, validate_stage
from .workers import original_errors

ModelFactory = Callable[[Recipe], nn.Module]


class FrozenModuleChanged(PyfuError):
    """A module that should have stayed frozen changed during a stage."""


class RanksDiverged(PyfuError):
    """Parameters differ between ranks at the end of a stage."""


@dataclass
class StageResult:
    """What a stage run produced."""

    name: str
    directory: Path
    checkpoint: Path
    complete: bool
    iterations: int
    max_iterations: int
    valid: dict[str, Any] = field(default_factory=dict)
    samples_per_s: float = 0.0
    frozen_s_per_step: float = 0.0
    trainable_s_per_step: float = 0.0
    skipped: bool = False
    reused: bool = False  # a finished stage of the same fingerprint in the stage store, not retrained
    fingerprint: StageFingerprint | None = None


def default_model_factory(recipe: Recipe) -> nn.Module:
    from ..graph import build_model

    return build_model(recipe)


# --- helpers -----------------------------------------------------------------------------------

def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def plugin_metadata() -> dict[str, Any]:
    """Plugin distributions and versions for checkpoint metadata (plain dicts)."""
    from ..registry import get_registry, plugin_versions

    return {"distributions": dict(get_registry().distributions()), "plugins": dict(plugin_versions())}


def recipe_payload(recipe: Recipe) -> dict[str, Any]:
    from ..recipe.loader import dump_recipe

    return {"recipe": recipe.model_dump(mode="json"), "recipe_yaml": dump_recipe(recipe)}


def batch_report(batch: dict) -> str:
    """Why a loss may not be finite: the batch's input tensors holding NaN/inf and its scan files,
    else (inputs finite) the learning rate or the precision."""
    bad = [f"{k} ({int((~torch.isfinite(v)).sum())} non-finite)" for k, v in batch.items()
           if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    files = [str(m.get("scan") or m.get("image") or m) for m in batch.get("meta", []) if isinstance(m, dict)]
    where = f" of scans {', '.join(files)}" if files else ""
    if bad:
        return f"the batch's inputs are not finite: {', '.join(bad)}{where}; check those files and stats.json"
    return f"the batch's inputs{where} are finite: lower the learning rate or use fp32"


# --- the stage runner --------------------------------------------------------------------------

class StageRunner:
    """Runs one stage of a recipe (see :func:`train`): set-up, the loop, callbacks."""

    def __init__(self, recipe: Recipe, place: StageFiles, work_dir: Path, ctx: DistContext, *, resume: bool,
                 overwrite: bool, stop_after: int | None, model_factory: ModelFactory, data: DataSource,
                 precision: Precision, run_dir: Path | None = None) -> None:
        self.recipe = recipe
        self.place = place
        self.index = place.index
        self.config: StageConfig = recipe.train.stages[place.index]
        self.work_dir = work_dir  # the run's folder (class-weight cache)
        self.log_dir = run_dir or work_dir  # the run's own output folder (loggers' default place)
        self.dir = place.directory
        self.ckpt_path = place.checkpoint
        self.fingerprint = place.fingerprint
        self.ctx = ctx
        self.resume = resume
        self.overwrite = overwrite
        self.stop_after = stop_after
        self.model_factory = model_factory
        self.data = data
        self.precision = precision
        self.log = MetricsLog(self.dir / "metrics.jsonl", enabled=ctx.is_main)

    # -- run ------------------------------------------------------------------------------------

    def run(self) -> StageResult:
        """In the stage store, hold the entry's lock (waiting for another run training it), then
        :meth:`run_locked`."""
        with ExitStack() as stack:
            self.place.hold_lock(stack, self.ctx)
            result = self.run_locked()
        return result

    def run_locked(self) -> StageResult:
        """Skip (finished), or set up, restore or start, loop, and finish the stage."""
        resumed = self.place.own_checkpoint(resume=self.resume, overwrite=self.overwrite)
        if resumed is not None and resumed.complete:
            return self._skip_complete(resumed)
        seed_everything(self.recipe.train.seed)
        state = self.prepare(resumed)
        self._begin(state, resumed)  # the inputs are valid: only now is anything replaced
        callbacks = self.callbacks()
        with StopSignals(f"stage {self.config.name!r}") as signals:
            try:
                for callback in callbacks:
                    callback.before_stage(state)
                reason = self.loop(state, callbacks, signals)
                if reason is None:
                    for callback in callbacks:
                        callback.after_stage(state)
            finally:
                for callback in callbacks:
                    callback.close(state)
            if reason is not None:
                self.checkpoint(state, complete=False)
                self.log.write("stopped", iteration=state.iteration, reason=reason)
            if signals.received or (reason is not None and not reason.startswith("stop_after=")):
                self._say_interrupted(signals.received or reason, state)  # every rank stops, not only the signalled
        return self._result(state, complete=reason is None)

    def callbacks(self) -> list[cb.Callback]:
        """The stage's callbacks, in the order they run."""
        progress = [cb.ProgressBar(self.config.name)] if self.ctx.is_main and self.recipe.train.progress else []
        loggers = [LoggerCallback(self)] if self.ctx.is_main and self.recipe.train.loggers else []
        return [cb.ThroughputLog(self), *progress, cb.PeriodicValidation(self), cb.PeriodicCheckpoint(self),
                cb.EndOfStageChecks(self), cb.FinalCheckpoint(self), cb.Curves(self), *loggers]

    def loop(self, state: StageState, callbacks: list[cb.Callback], signals: StopSignals) -> str | None:
        """Steps until the last iteration; returns why it stopped early (``stop_after=N``, a signal) or None."""
        set_train_mode(state.model, state.stage.trainable, True)
        steps = 0
        while state.iteration < state.max_iterations:
            for batch in original_errors(self._epoch_loader(state)):
                self.step(state, batch)
                steps += 1
                for callback in callbacks:
                    callback.after_step(state)
                if state.iteration >= state.max_iterations:
                    break
                if any_rank(self.ctx, signals.received is not None):
                    return signals.received or "signal on another rank"
                if self.stop_after is not None and steps >= self.stop_after:
                    return f"stop_after={self.stop_after}"
        return None

    def step(self, state: StageState, batch: dict) -> None:
        """One optimizer step (forward, loss, backward, clip, step, schedule), then ``iteration += 1``."""
        cfg, ctx = self.config, self.ctx
        timed = ctx.device.type != "cuda" or (state.iteration + 1) % self.recipe.train.log_every == 0
        state.epoch_of_step = state.iteration // state.iters_per_epoch
        batch = to_device(batch, ctx.device)
        t0 = self._clock(timed)
        with self.precision.autocast(ctx.device):
            inputs = state.stage.frozen_inputs(batch)
            t1 = self._clock(timed)
            logits = state.net(*inputs)
        loss = weighted_cross_entropy(logits, state.stage.target(batch), state.weight_tensor)
        if not torch.isfinite(loss):
            raise PyfuError(f"stage {cfg.name!r}: loss is {loss.item()} at iteration {state.iteration}; "
                            f"{self._nonfinite_culprit(state, batch) or batch_report(batch)}")
        state.optimizer.zero_grad(set_to_none=True)
        state.scaler.scale(loss).backward()
        if cfg.grad_clip:
            state.scaler.unscale_(state.optimizer)
            torch.nn.utils.clip_grad_norm_([p for _, p in state.params], cfg.grad_clip)
        state.scaler.step(state.optimizer)
        state.scaler.update()
        state.schedule.step()
        t2 = self._clock(timed)
        state.iteration += 1
        samples = int(inputs[-1].shape[0]) * ctx.world_size
        state.meter.add(float(loss.detach()), samples, *((t1 - t0, t2 - t1) if timed else (None, None)))

    def _nonfinite_culprit(self, state: StageState, batch: dict) -> str | None:
        """The plugin whose output first went non-finite in this step's forward (frozen parts
        included), run again; the unwrapped module, so DDP runs no collective on one rank alone."""
        from ..graph.guard import first_nonfinite

        net = getattr(state.net, "module", state.net)
        with self.precision.autocast(self.ctx.device):
            return first_nonfinite(state.stage.model, lambda: net(*state.stage.frozen_inputs(batch)))

    def _clock(self, timed: bool) -> float:
        """Now; on CUDA, after the queued work when this step is timed (untimed steps never synchronize)."""
        if timed and self.ctx.device.type == "cuda":
            torch.cuda.synchronize(self.ctx.device)
        return time.perf_counter()

    def _result(self, state: StageState, *, complete: bool) -> StageResult:
        meter = state.meter
        return StageResult(self.config.name, self.dir, self.ckpt_path, complete, state.iteration, state.max_iterations,
                           dict(state.valid) if complete else {}, samples_per_s=meter.samples_per_s,
                           frozen_s_per_step=meter.frozen_s_per_step, trainable_s_per_step=meter.trainable_s_per_step,
                           fingerprint=self.fingerprint)

    def _say_interrupted(self, signal_name: str, state: StageState) -> None:
        how = ("run the same command again (the stage store resumes it)" if self.place.in_store
               else "continue with --resume")
        message = (f"{signal_name}: stage {self.config.name!r} stopped at iteration {state.iteration} with a checkpoint "
                   f"in {self.ckpt_path}; {how}")
        if self.ctx.is_main:
            print(f"pyfu: {message}", file=sys.stderr)
        raise TrainingInterrupted(message)

    # -- resume, skip, fresh start --------------------------------------------------------------

    def _skip_complete(self, record: CheckpointRecord) -> StageResult:
        if self.ctx.is_main:
            what = "reusing it" if self.place.in_store else "skipping"
            print(f"[{self.config.name}] already complete in {self.ckpt_path}; {what}", file=sys.stderr)
        return StageResult(self.config.name, self.dir, self.ckpt_path, True, int(record.iteration),
                           int(record.max_iterations), dict(record.valid), skipped=True,
                           reused=self.place.in_store, fingerprint=self.fingerprint)

    def _begin(self, state: StageState, resumed: CheckpointRecord | None) -> None:
        """Rank 0 tidies the folder (stale temporaries; on resume the log cut back to the checkpoint's
        iteration; fresh, the previous run's files), then the ``resume`` or ``start`` record."""
        ctx = self.ctx
        if ctx.is_main:
            prepare_output_dir(self.dir, "stage folder")
            for tmp in self.place.stale_temporaries():
                tmp.unlink(missing_ok=True)
            if resumed is not None:
                self.log.truncate_after(int(resumed.iteration))
            else:
                for old in (self.ckpt_path, self.dir / "curves.png"):
                    old.unlink(missing_ok=True)
                self.log.reset()
        barrier(ctx)
        if resumed is not None:
            self._restore(state, resumed)
        else:
            self._start(state)

    def _restore(self, state: StageState, record: CheckpointRecord) -> None:
        """Optimizer, schedule, scaler, iteration and this rank's RNG state from the resume checkpoint."""
        ctx, seed = self.ctx, self.recipe.train.seed
        state.optimizer.load_state_dict(record.optimizer)
        state.schedule.load_state_dict(record.schedule)
        if record.scaler:
            state.scaler.load_state_dict(record.scaler)
        state.iteration = int(record.iteration)
        state.valid = dict(record.valid)
        rng = record.rng
        if len(rng) == ctx.world_size:
            restore_rng(rng[ctx.rank])
        else:
            seed_everything(seed + 1009 * ctx.rank + state.iteration)
            if ctx.is_main:
                print(f"pyfu: checkpoint has RNG states of {len(rng)} rank(s), this run has {ctx.world_size}; "
                      "reseeding", file=sys.stderr)
        self.log.write("resume", iteration=state.iteration, checkpoint=str(self.ckpt_path))

    def _start(self, state: StageState) -> None:
        """Seed this rank for a fresh stage and log its set-up."""
        ctx = self.ctx
        seed_everything(self.recipe.train.seed + 1009 * ctx.rank + 17 * (self.index + 1))
        self.log.write("start", stage=self.config.name, max_iterations=state.max_iterations,
                       iterations_per_epoch=state.iters_per_epoch, world_size=ctx.world_size, device=str(ctx.device),
                       precision=self.precision.name, trainable=list(state.stage.trainable), frozen=state.frozen,
                       inherited=state.handover.modules, source=state.handover.source, class_weights=state.weights,
                       train_samples=len(state.dataset),
                       trainable_parameters=sum(p.numel() for _, p in state.params),
                       fingerprint=self.fingerprint.digest)

    # -- set-up ---------------------------------------------------------------------------------

    def prepare(self, resumed: CheckpointRecord | None) -> StageState:
        """Model, hand-over, freezing, optimizer, data, schedule, scaler, class weights, DDP, validation data."""
        cfg, ctx = self.config, self.ctx
        model = self.model_factory(self.recipe).to(ctx.device)
        stage = build_stage(cfg, model)
        if resumed is None:
            handover = hand_over(self.recipe, model, stage, self.place.source)
            frozen = freeze(model, stage, handover)
        else:  # resuming: the stage's own state and its recorded hand-over
            load_model_state(model, resumed.model, strict=True, source=f"checkpoint {self.ckpt_path}")
            recorded = HandOver.from_payload(resumed.handover)
            handover = HandOver(recorded.modules, dict(recorded.digests), source=recorded.source)
            frozen = freeze(model, stage, handover)
            handover.initial.update(recorded.initial)  # the initial state recorded at the stage's start
        saved = sorted(set(handover.modules) | set(stage.trainable))
        self._sync_batchnorm(stage)
        params = trainable_parameters(model, stage.trainable)
        if not params:
            raise PyfuError(f"stage {cfg.name!r} has no trainable parameters")
        optimizer = make_optimizer(cfg, params)
        dataset, iters_per_epoch = self._train_dataset(stage)
        max_iterations = cfg.iterations or cfg.epochs * iters_per_epoch  # type: ignore[operator]
        schedule = PolySchedule(optimizer, max_iterations, cfg.optimizer.poly_power)
        num_classes = stage_num_classes(self.recipe, cfg.name)
        weights = self._class_weights(stage, num_classes)
        weight_tensor = None if weights is None else torch.tensor(weights, dtype=torch.float32, device=ctx.device)
        net = self._wrap_ddp(stage)
        return StageState(model=model, stage=stage, net=net, params=params, optimizer=optimizer, schedule=schedule,
                          scaler=self.precision.scaler(), dataset=dataset, iters_per_epoch=iters_per_epoch,
                          max_iterations=max_iterations, num_classes=num_classes, weights=weights,
                          weight_tensor=weight_tensor, handover=handover, frozen=frozen, saved=saved,
                          valid_loader=self._valid_loader(stage) if ctx.is_main else None,
                          names=class_names(self.recipe, num_classes))

    def _sync_batchnorm(self, stage: Stage) -> None:
        ctx = self.ctx
        if self.recipe.train.sync_batchnorm and ctx.enabled:
            if ctx.device.type == "cuda":
                stage.part = nn.SyncBatchNorm.convert_sync_batchnorm(stage.part)
            elif ctx.is_main:
                print("pyfu: sync_batchnorm needs CUDA (SyncBatchNorm has no CPU kernel); using per-rank "
                      "BatchNorm on CPU", file=sys.stderr)

    def _train_dataset(self, stage: Stage) -> tuple[Dataset, int]:
        """The augmented training split and the iterations per epoch of one process."""
        cfg, ctx = self.config, self.ctx
        dataset = self.data.build_dataset(self.recipe.data, "train", stage.purpose, augment_options(cfg))
        per_rank = len(dataset) // ctx.world_size
        iters_per_epoch = per_rank // cfg.batch_size
        if iters_per_epoch < 1:
            raise PyfuError(f"stage {cfg.name!r}: batch_size {cfg.batch_size} (per process) exceeds the {per_rank} "
                            f"training sample(s) per process ({len(dataset)} in total, {ctx.world_size} process(es))")
        return dataset, iters_per_epoch

    def _wrap_ddp(self, stage: Stage) -> nn.Module:
        """DDP over the trainable part only (the part itself when not distributed)."""
        ctx = self.ctx
        if not ctx.enabled:
            return stage.part
        ddp_kwargs: dict[str, Any] = {"find_unused_parameters": stage.find_unused_parameters}
        if ctx.device.type == "cuda":
            ddp_kwargs["device_ids"] = [ctx.device.index]
        return torch.nn.parallel.DistributedDataParallel(stage.part, **ddp_kwargs)

    def _epoch_loader(self, state: StageState) -> DataLoader:
        """This rank's loader for the current epoch, skipping the batches already done of it (resume)."""
        cfg, ctx = self.config, self.ctx
        epoch = state.iteration // state.iters_per_epoch
        sampler = ResumableSampler(state.dataset, ctx.world_size, ctx.rank, self.recipe.train.seed)
        sampler.set_epoch(epoch)
        sampler.skip = (state.iteration % state.iters_per_epoch) * cfg.batch_size
        generator = torch.Generator().manual_seed(self.recipe.train.seed * 7919 + epoch * 131 + ctx.rank)
        return DataLoader(state.dataset, batch_size=cfg.batch_size, sampler=sampler,
                          collate_fn=self.data.collate, num_workers=self.recipe.data.num_workers, drop_last=True,
                          generator=generator, pin_memory=ctx.device.type == "cuda")

    def _valid_loader(self, stage: Stage) -> DataLoader | None:
        try:
            dataset = self.data.build_dataset(self.recipe.data, "valid", stage.purpose, None)
        except PyfuError as error:
            print(f"pyfu: no validation for stage {stage.name}: {error}", file=sys.stderr)
            return None
        if len(dataset) == 0:
            return None
        # Its own generator: iterating the loader then never draws from the training RNG.
        return DataLoader(dataset, batch_size=self.config.batch_size, shuffle=False, collate_fn=self.data.collate,
                          num_workers=self.recipe.data.num_workers, generator=torch.Generator().manual_seed(0))

    def _class_weights(self, stage: Stage, num_classes: int) -> list[float] | None:
        if self.config.class_weights == "none":
            return None
        data = self.recipe.data
        fingerprint = {"dataset": data.dataset, "root": str(Path(data.root).resolve()), "data": data_digest(data.root),
                       "sequences": list(data.train_sequences), "range": [data.range_image.height, data.range_image.width],
                       "camera": [data.camera_image.height, data.camera_image.width],
                       "crop": data.overlap.model_dump(), "target": stage.name, "num_classes": num_classes}

        def labels() -> Iterator[torch.Tensor]:
            dataset = self.data.build_dataset(data, "train", stage.purpose, None)
            for i in range(len(dataset)):
                yield stage.target(self.data.collate([dataset[i]]))

        return cached_class_weights(self.work_dir / "class_weights.json", stage.name, fingerprint, labels(),
                                    num_classes, write=self.ctx.is_main)

    # -- checkpoint, validation, end-of-stage checks (called by the callbacks) -------------------

    def checkpoint(self, state: StageState, *, complete: bool, extra: dict[str, Any] | None = None) -> None:
        """All ranks contribute their RNG state; rank 0 writes the checkpoint."""
        ctx = self.ctx
        rng_states = gather_objects(ctx, capture_rng())
        if not ctx.is_main:
            return
        extra = extra or {}
        record = CheckpointRecord(
            stage=self.config.name, complete=complete, iteration=state.iteration, max_iterations=state.max_iterations,
            epoch=state.iteration // state.iters_per_epoch, world_size=ctx.world_size,
            model=model_state(state.model, state.saved), saved_modules=state.saved,
            optimizer=state.optimizer.state_dict(), schedule=state.schedule.state_dict(),
            scaler=state.scaler.state_dict() if state.scaler.is_enabled() else {}, rng=rng_states, valid=state.valid,
            handover=state.handover.to_payload(), fingerprint=self.fingerprint.to_payload(),
            **recipe_payload(self.recipe), **plugin_metadata(),
            rank_checksum=extra.get("rank_checksum"), frozen_check=extra.get("frozen_check"))
        self.place.save(record)

    def validate(self, state: StageState) -> None:
        """Validation mIoU on rank 0 (when there is a validation split), then a barrier."""
        if state.valid_loader is not None:
            matrices = validate_stage(state.stage, state.valid_loader, state.num_classes, self.precision,
                                      self.ctx.device, self.config.val_batches, self.recipe.data.overlap.crop())
            area, matrix = next(iter(matrices.items()))  # the stage's own area first
            state.valid = {"iteration": state.iteration, "miou": matrix.miou(), "area": area,
                           "per_class": matrix.per_class(state.names), "points": matrix.num_points,
                           "areas": {name: {"miou": m.miou(), "per_class": m.per_class(state.names),
                                            "pixels": m.num_points} for name, m in matrices.items()}}
            self.log.write("valid", iteration=state.iteration, epoch=state.iteration / state.iters_per_epoch,
                           miou=state.valid["miou"], area=area, per_class=state.valid["per_class"],
                           pixels=state.valid["points"], areas=state.valid["areas"])
            if self.ctx.is_main:  # also without bars (train.progress): a line per validation, with its areas
                say_progress(f"[{self.config.name}] iteration {state.iteration}/{state.max_iterations}: "
                             + format_valid(state.valid))
        barrier(self.ctx)

    def check_ranks(self, state: StageState) -> dict[str, Any]:
        """Log the cross-rank checksum; raise RanksDiverged when the ranks' model states differ."""
        identity = check_identical(state.model, self.ctx)
        self.log.write("rank_checksum", **identity)
        if not identity["identical"]:
            raise RanksDiverged(f"stage {self.config.name!r}: model state differs between ranks: {identity['per_rank']}")
        return identity

    def check_frozen(self, state: StageState) -> dict[str, str]:
        """Log the frozen check; raise FrozenModuleChanged when a frozen module moved. Returns the digests now."""
        reference, initial, source = state.handover.digests, state.handover.initial, state.handover.source
        now = module_digests(state.model, list(reference) + list(initial))
        changed = [m for m, d in {**reference, **initial}.items() if now.get(m) != d]
        model_dict = state.model.state_dict()
        self.log.write("frozen_check", modules={m: {"reference": d, "now": now.get(m),
                                                    "float_sum": float_checksum(model_dict, [m])}
                                                for m, d in {**reference, **initial}.items()},
                       checked_against=source or "initial state", ok=not changed)
        if changed:
            raise FrozenModuleChanged(f"stage {self.config.name!r}: frozen module(s) {changed} changed during training "
                                      f"(parameter/buffer digests differ from {source or 'their initial state'})")
        return now


# --- entry point -------------------------------------------------------------------------------

def select_stages(recipe: Recipe, names: Sequence[str] | None) -> list[int]:
    """Indices (recipe order) of the stages to run; all when ``names`` is None."""
    available = [s.name for s in recipe.train.stages]
    if not available:
        raise PyfuError("the recipe has no train.stages to run")
    if not names:
        return list(range(len(available)))
    unknown = [n for n in names if n not in available]
    if unknown:
        raise PyfuError(f"stage(s) {unknown} are not in the recipe's train.stages {available}")
    return [i for i, n in enumerate(available) if n in names]


def train(recipe: Recipe, *, stages: Sequence[str] | None = None, resume: bool = False, out_dir: str | Path | None = None,
          stop_after: int | None = None, model_factory: ModelFactory | None = None,
          data: DataSource | None = None, stage_store: str | Path | None = None,
          overwrite: bool = False) -> list[StageResult]:
    """Run the recipe's stages (or the named subset, in recipe order) and return their results.

    ``resume`` continues each unfinished stage from its checkpoint and skips finished ones, and
    refuses a checkpoint written for another stage fingerprint (:mod:`.fingerprint`). A fresh run
    refuses a stage folder that holds a checkpoint unless ``overwrite``; even then nothing is
    replaced before the stage's inputs were read and its model built.
    ``stop_after`` stops (with a checkpoint) after that many iterations of this invocation.
    ``stage_store``: each stage's folder is ``stage_store/<fingerprint>/`` instead of
    ``out_dir/<stage>/``; a finished one there is reused (``reused=True``), an unfinished one resumed.
    SIGINT/SIGTERM finish the current step, write a checkpoint and raise :class:`TrainingInterrupted`.
    Under ``torchrun`` every rank calls this; rank 0 alone writes logs and checkpoints.
    """
    indices = select_stages(recipe, stages)
    store = Path(stage_store) if stage_store is not None else None
    work_dir = store if store is not None else Path(out_dir or recipe.train.out_dir)
    ctx = init_distributed(recipe.train.device, recipe.train.collective_timeout_min)
    where = {"stage": "set-up"}
    try:
        if ctx.is_main:
            prepare_output_dir(work_dir, "stage store" if store is not None else "--out (train.out_dir)")
        with ExitStack() as stack:
            if store is None:  # a stage-store entry is locked by the stage that writes it (StageRunner.run)
                hold_lock(stack, ctx, work_dir, "--out (train.out_dir)")
            results = _train_stages(recipe, indices, work_dir, store, ctx, resume=resume, overwrite=overwrite,
                                    stop_after=stop_after, model_factory=model_factory, data=data, where=where,
                                    run_dir=Path(out_dir or recipe.train.out_dir))
        return results
    except (RuntimeError, OSError) as error:
        if ctx.enabled and collective_failure(error):
            where["lost"] = "yes"  # leaving the group would wait on the lost rank too
            message = lost_rank_message(ctx, where["stage"], error, recipe.train.collective_timeout_min)
            raise RankLost(message) from None
        raise
    finally:
        if "lost" not in where:
            shutdown(ctx)


def _train_stages(recipe: Recipe, indices: list[int], work_dir: Path, store: Path | None, ctx: DistContext, *,
                  resume: bool, overwrite: bool, stop_after: int | None, model_factory: ModelFactory | None,
                  data: DataSource | None, where: dict[str, str], run_dir: Path) -> list[StageResult]:
    """The body of :func:`train`, with the output folder locked; ``run_dir`` is the run's own folder (loggers)."""
    precision = parse_precision(recipe.train.precision, ctx.device)
    apply_thread_default(recipe.train.threads, log=False)
    model_factory = model_factory or default_model_factory
    data = data or DataSource.default()
    from .preflight import preflight_recipe  # one batch through the model before any stage trains

    preflight_recipe(recipe, [recipe.train.stages[i].name for i in indices], data.build_dataset, data.collate,
                     ctx.device)
    apply_thread_default(recipe.train.threads, log=ctx.is_main)  # said once the inputs were found good
    results = []
    for index in indices:
        where["stage"] = recipe.train.stages[index].name
        place = stage_files(recipe, index, work_dir, store, ctx.device.type)
        runner = StageRunner(recipe, place, work_dir, ctx, resume=resume, overwrite=overwrite,
                             stop_after=stop_after, model_factory=model_factory, data=data, precision=precision,
                             run_dir=run_dir)
        result = runner.run()
        results.append(result)
        if not result.complete:
            break
    return results


def parse_stage_list(text: str | None) -> list[str] | None:
    """``"lidar,fusion"`` -> ``["lidar", "fusion"]`` (None for empty)."""
    if not text:
        return None
    return [s.strip() for s in text.split(",") if s.strip()]
