"""The staged training engine: runs a recipe's stages in order, each from the previous one's
checkpoint, on CPU, one GPU or many through ``torchrun``.

Per stage: strict hand-over of the previous checkpoint, freezing, optimizer (SGD/Adam) with the
poly schedule per iteration, weighted cross entropy, mixed precision, DDP over the trainable part
only, periodic atomic checkpoints (resumable), a JSON-lines metrics log, validation mIoU, a
training-curve PNG, and at the end a cross-rank checksum and the frozen-module check.
"""

from __future__ import annotations

import contextlib
import random
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from ..errors import PyfuError
from ..recipe.schema import Recipe
from .checkpoint import (FILENAME, CheckpointError, capture_rng, load_checkpoint, load_model_state, model_state,
                         resolve_checkpoint_path, restore_rng, save_checkpoint)
from .config import StageConfig
from .distributed import DistContext, barrier, broadcast_state, check_identical, gather_objects, init_distributed, shutdown
from .freeze import apply_freeze, checkpoint_digests, float_checksum, module_digests, set_train_mode, trainable_parameters
from .losses import cached_class_weights, weighted_cross_entropy
from .metrics_log import MetricsLog
from .plots import plot_training_curves
from .schedule import PolySchedule
from .stages import Stage, build_stage

ModelFactory = Callable[[Recipe], nn.Module]
DatasetFactory = Callable[..., Dataset]
Collate = Callable[[list], dict]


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


@dataclass
class DataHooks:
    """How the engine gets data: ``build_dataset(data_config, split, purpose, augment)`` and ``collate``."""

    build_dataset: DatasetFactory
    collate: Collate

    @classmethod
    def default(cls) -> DataHooks:
        from ..data.datasets import build_dataset, collate

        return cls(build_dataset, collate)


def default_model_factory(recipe: Recipe) -> nn.Module:
    from ..graph import build_model

    return build_model(recipe)


# --- helpers -----------------------------------------------------------------------------------

class ResumableSampler(DistributedSampler):
    """DistributedSampler (shuffled per epoch via ``set_epoch``) that can skip the first
    ``skip`` samples of this rank's order — resuming mid-epoch."""

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed, drop_last=True)
        self.skip = 0

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())
        return iter(indices[self.skip:])

    def __len__(self) -> int:
        return max(0, self.num_samples - self.skip)


def autocast(precision: str, device: torch.device):
    """Autocast context for ``bf16`` / ``fp16``; a no-op for ``fp32``."""
    if precision == "fp32":
        return contextlib.nullcontext()
    dtype = torch.bfloat16 if precision == "bf16" else torch.float16
    return torch.autocast(device_type=device.type, dtype=dtype)


def check_precision(precision: str, device: torch.device) -> None:
    """fp16 needs CUDA (autocast + GradScaler); refuse it elsewhere with a clear message."""
    if precision == "fp16" and device.type != "cuda":
        raise PyfuError("train.precision fp16 needs a CUDA device (autocast + GradScaler); "
                        "on CPU use bf16 or fp32")


def to_device(batch: dict, device: torch.device) -> dict:
    """Move the tensors of a batch to ``device`` (``meta`` and other values stay)."""
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def augment_options(config: StageConfig) -> dict[str, Any]:
    """The stage's training augmentations as the data set expects them."""
    return {"flip": config.flip, "crop": config.crop, "blur": config.blur, "rotation_deg": config.rotation_deg}


def stage_num_classes(recipe: Recipe, stage_name: str) -> int:
    if stage_name == "camera" and recipe.model.camera_backbone is not None and recipe.model.camera_backbone.num_classes:
        return recipe.model.camera_backbone.num_classes
    return recipe.model.num_classes


def class_names(recipe: Recipe, num_classes: int) -> list[str]:
    """Training-class names of the recipe's data set (``class_N`` when the counts differ)."""
    try:
        from ..data.label_config import DATASET_LABEL_CONFIG, load_label_config

        names = list(load_label_config(DATASET_LABEL_CONFIG[recipe.data.dataset]).class_names)
    except Exception:  # an unknown data set: fall back to numbered names
        names = []
    return names if len(names) == num_classes else [f"class_{i}" for i in range(num_classes)]


def plugin_metadata() -> dict[str, Any]:
    """Plugin distributions and versions for checkpoint metadata (plain dicts)."""
    from ..registry import get_registry, plugin_versions

    return {"distributions": dict(get_registry().distributions()), "plugins": dict(plugin_versions())}


def recipe_payload(recipe: Recipe) -> dict[str, Any]:
    from ..recipe.loader import dump_recipe

    return {"recipe": recipe.model_dump(mode="json"), "recipe_yaml": dump_recipe(recipe)}


@torch.no_grad()
def validate_stage(stage: Stage, loader: DataLoader, num_classes: int, precision: str, device: torch.device,
                   max_batches: int | None = None) -> Any:
    """Confusion matrix of the stage's own prediction on the validation split."""
    from ..metrics import ConfusionMatrix

    matrix = ConfusionMatrix(num_classes)
    was_training = stage.model.training
    stage.model.eval()
    for index, batch in enumerate(loader):
        if max_batches is not None and index >= max_batches:
            break
        batch = to_device(batch, device)
        with autocast(precision, device):
            logits = stage.part(*stage.frozen_inputs(batch))
        target = stage.target(batch)
        keep = target != 0
        matrix.update(logits.argmax(1)[keep], target[keep])
    set_train_mode(stage.model, stage.trainable, was_training)
    return matrix


def make_optimizer(config: StageConfig, params: list[tuple[str, nn.Parameter]]) -> torch.optim.Optimizer:
    """SGD or Adam over the stage's trainable ``(name, parameter)`` pairs. In the fusion stage the camera
    backbone's parameters form their own group (``camera_lr``); outside the camera and fusion stages
    camera-backbone parameters are not optimized."""
    main_params = [p for n, p in params if not n.startswith("camera_backbone.") or config.name == "camera"]
    camera_params = [p for n, p in params if n.startswith("camera_backbone.") and config.name == "fusion"]
    groups = [{"params": main_params, "lr": config.optimizer.lr}]
    if camera_params:
        groups.append({"params": camera_params, "lr": config.camera_lr or config.optimizer.lr})
    opt_cfg = config.optimizer
    if opt_cfg.name == "sgd":
        return torch.optim.SGD(groups, lr=opt_cfg.lr, momentum=opt_cfg.momentum, weight_decay=opt_cfg.weight_decay)
    return torch.optim.Adam(groups, lr=opt_cfg.lr, weight_decay=opt_cfg.weight_decay)


@dataclass
class ThroughputWindow:
    """One logging window, as the ``train`` record reports it."""

    steps: int
    elapsed: float
    samples: int
    loss: float  # mean per step
    samples_per_s: float
    frozen_s: float  # per step
    trainable_s: float  # per step
    frozen_total: float
    step_total: float


class Throughput:
    """Loss and timing of the current logging window, and the totals over the counted windows
    (the stage result's samples/s and seconds per step)."""

    def __init__(self) -> None:
        self.total_samples = 0
        self.total_time = 0.0
        self.total_frozen = 0.0
        self.total_step = 0.0
        self.total_steps = 0
        self._new_window()

    def _new_window(self) -> None:
        self.loss = 0.0
        self.steps = 0
        self.samples = 0
        self.t0 = time.perf_counter()
        self.frozen = 0.0
        self.step = 0.0

    def add(self, loss: float, samples: int, frozen_s: float, step_s: float) -> None:
        """One step: its loss, samples over all ranks, frozen-forward and trainable-step seconds."""
        self.loss += loss
        self.steps += 1
        self.samples += samples
        self.frozen += frozen_s
        self.step += step_s

    def window(self) -> ThroughputWindow:
        """The current window up to now."""
        elapsed = time.perf_counter() - self.t0
        return ThroughputWindow(steps=self.steps, elapsed=elapsed, samples=self.samples,
                                loss=self.loss / self.steps, samples_per_s=self.samples / max(elapsed, 1e-9),
                                frozen_s=self.frozen / self.steps, trainable_s=self.step / self.steps,
                                frozen_total=self.frozen, step_total=self.step)

    def next_window(self, window: ThroughputWindow, *, count: bool) -> None:
        """Add ``window`` to the totals when ``count``, and start a new one."""
        if count:
            self.total_samples += window.samples
            self.total_time += window.elapsed
            self.total_frozen += window.frozen_total
            self.total_step += window.step_total
            self.total_steps += window.steps
        self._new_window()

    @property
    def samples_per_s(self) -> float:
        return self.total_samples / max(self.total_time, 1e-9) if self.total_steps else 0.0

    @property
    def frozen_s_per_step(self) -> float:
        return self.total_frozen / self.total_steps if self.total_steps else 0.0

    @property
    def trainable_s_per_step(self) -> float:
        return self.total_step / self.total_steps if self.total_steps else 0.0


@dataclass
class _RunState:
    """What one run of a stage works with: built by ``StageRunner._prepare``; ``iteration`` advances,
    the data/validation fields are filled in after the restore (or start)."""

    model: nn.Module
    stage: Stage
    net: nn.Module  # the trainable part, DDP-wrapped when distributed
    params: list[tuple[str, nn.Parameter]]
    optimizer: torch.optim.Optimizer
    schedule: PolySchedule
    scaler: torch.amp.GradScaler
    dataset: Dataset
    iters_per_epoch: int
    max_iterations: int
    num_classes: int
    weights: list[float] | None
    weight_tensor: torch.Tensor | None
    inherited: list[str]  # handed-over modules
    reference: dict[str, str]  # digests of the frozen handed-over modules
    initial: dict[str, str]  # digests of the frozen modules not handed over
    source: str
    frozen: list[str]
    saved: list[str]
    iteration: int = 0
    sampler: ResumableSampler | None = None
    valid_loader: DataLoader | None = None
    valid: dict[str, Any] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)


# --- the stage runner --------------------------------------------------------------------------

class StageRunner:
    """Runs one stage of a recipe (see :func:`train`)."""

    def __init__(self, recipe: Recipe, index: int, out_dir: Path, ctx: DistContext, *, resume: bool,
                 stop_after: int | None, model_factory: ModelFactory, data: DataHooks) -> None:
        self.recipe = recipe
        self.index = index
        self.config: StageConfig = recipe.train.stages[index]
        self.out_dir = out_dir
        self.dir = out_dir / self.config.name
        self.ckpt_path = self.dir / FILENAME
        self.ctx = ctx
        self.resume = resume
        self.stop_after = stop_after
        self.model_factory = model_factory
        self.data = data
        self.precision = recipe.train.precision
        self.log = MetricsLog(self.dir / "metrics.jsonl", enabled=ctx.is_main)

    # -- hand-over ------------------------------------------------------------------------------

    def _source(self) -> Path | None:
        if self.config.init_from:
            return resolve_checkpoint_path(self.config.init_from)
        if self.index == 0:
            return None
        previous = self.recipe.train.stages[self.index - 1].name
        return self.out_dir / previous / FILENAME

    def _hand_over(self, model: nn.Module, stage: Stage) -> tuple[list[str], dict[str, str], str]:
        """Load the previous stage's checkpoint strictly; returns inherited modules, their digests, source."""
        source = self._source()
        if source is None:
            if stage.requires and self.config.strict_load:
                raise CheckpointError(
                    f"stage {self.config.name!r} trains on frozen pretrained {', '.join(stage.requires)} but the "
                    "recipe runs no stage before it: set init_from to a checkpoint (or strict_load: false)")
            return [], {}, ""
        if not source.is_file():
            raise CheckpointError(
                f"stage {self.config.name!r} starts from {source}, which does not exist: run the previous stage "
                "first (pyfu train --stages ...) or set the stage's init_from")
        payload = load_checkpoint(source)
        if not payload.get("complete", False):
            raise CheckpointError(f"{source} is from an unfinished stage {payload.get('stage')!r} "
                                  f"(iteration {payload.get('iteration')}): finish it with --resume first")
        info = load_model_state(model, payload["model"], required=stage.requires, strict=self.config.strict_load,
                                source=f"checkpoint {source}")
        inherited = info["modules"]
        # Reference of the frozen check: the loaded state. After a strict load it is the checkpoint's
        # own (asserted here); after a lenient one it is what was loaded plus the initialised rest.
        reference = module_digests(model, inherited)
        if self.config.strict_load and reference != checkpoint_digests(payload["model"], inherited):
            raise CheckpointError(f"{source}: loaded state differs from the checkpoint's")
        return inherited, reference, str(source)

    # -- main -----------------------------------------------------------------------------------

    def run(self) -> StageResult:
        payload = self._load_resume()
        if payload is not None and payload.get("complete"):
            return self._skip_complete(payload)
        self._prepare_directory(fresh=payload is None)
        seed_everything(self.recipe.train.seed)
        state = self._prepare(payload)
        if payload is not None:
            self._restore(state, payload)
        else:
            self._start(state)
        state.sampler = ResumableSampler(state.dataset, self.ctx.world_size, self.ctx.rank, self.recipe.train.seed)
        state.valid_loader = self._valid_loader(state.stage) if self.ctx.is_main else None
        state.valid = dict(payload.get("valid", {})) if payload else {}
        state.names = class_names(self.recipe, state.num_classes)

        stopped, meter = self._train(state)
        result = StageResult(self.config.name, self.dir, self.ckpt_path, False, state.iteration, state.max_iterations,
                             samples_per_s=meter.samples_per_s, frozen_s_per_step=meter.frozen_s_per_step,
                             trainable_s_per_step=meter.trainable_s_per_step)
        if stopped and state.iteration < state.max_iterations:
            self._checkpoint(state, False)
            self.log.write("stopped", iteration=state.iteration, reason=f"stop_after={self.stop_after}")
            return result
        return self._finish(state, result)

    # -- resume / skip --------------------------------------------------------------------------

    def _load_resume(self) -> dict[str, Any] | None:
        """The stage's own checkpoint when resuming and there is one."""
        if self.resume and self.ckpt_path.is_file():
            return load_checkpoint(self.ckpt_path)
        return None

    def _skip_complete(self, payload: dict[str, Any]) -> StageResult:
        if self.ctx.is_main:
            print(f"[{self.config.name}] already complete in {self.ckpt_path}; skipping", file=sys.stderr)
        return StageResult(self.config.name, self.dir, self.ckpt_path, True, int(payload["iteration"]),
                           int(payload["max_iterations"]), dict(payload.get("valid", {})), skipped=True)

    def _prepare_directory(self, *, fresh: bool) -> None:
        """A fresh run starts with an empty metrics log; all ranks wait for rank 0."""
        if fresh and self.ctx.is_main:
            self.dir.mkdir(parents=True, exist_ok=True)
            (self.dir / "metrics.jsonl").unlink(missing_ok=True)
        barrier(self.ctx)

    # -- set-up ---------------------------------------------------------------------------------

    def _prepare(self, payload: dict[str, Any] | None) -> _RunState:
        """Model, hand-over, freezing, optimizer, data, schedule, scaler, class weights and DDP, in that order."""
        cfg, ctx = self.config, self.ctx
        model = self.model_factory(self.recipe).to(ctx.device)
        stage = build_stage(cfg, model)
        inherited, reference, source = self._inherit(model, stage, payload)
        frozen, reference, initial = self._freeze(model, stage, reference, payload)
        saved = sorted(set(inherited) | set(stage.trainable))
        self._sync_batchnorm(stage)
        params = self._trainable_parameters(model, stage)
        optimizer = make_optimizer(cfg, params)
        dataset, iters_per_epoch = self._train_dataset(stage)
        max_iterations = cfg.iterations or cfg.epochs * iters_per_epoch  # type: ignore[operator]
        schedule = PolySchedule(optimizer, max_iterations, cfg.optimizer.poly_power)
        scaler = torch.amp.GradScaler("cuda", enabled=self.precision == "fp16")
        num_classes = stage_num_classes(self.recipe, cfg.name)
        weights = self._class_weights(stage, num_classes)
        weight_tensor = None if weights is None else torch.tensor(weights, dtype=torch.float32, device=ctx.device)
        net = self._wrap_ddp(stage)
        return _RunState(model=model, stage=stage, net=net, params=params, optimizer=optimizer, schedule=schedule,
                         scaler=scaler, dataset=dataset, iters_per_epoch=iters_per_epoch,
                         max_iterations=max_iterations, num_classes=num_classes, weights=weights,
                         weight_tensor=weight_tensor, inherited=inherited, reference=reference, initial=initial,
                         source=source, frozen=frozen, saved=saved)

    def _inherit(self, model: nn.Module, stage: Stage,
                 payload: dict[str, Any] | None) -> tuple[list[str], dict[str, str], str]:
        """Resuming: the stage's own state and its recorded hand-over; else the previous stage's hand-over."""
        if payload is None:
            return self._hand_over(model, stage)
        load_model_state(model, payload["model"], strict=True, source=f"checkpoint {self.ckpt_path}")
        handover = payload["handover"]
        return list(handover["modules"]), dict(handover["digests"]), handover["source"]

    def _freeze(self, model: nn.Module, stage: Stage, reference: dict[str, str],
                payload: dict[str, Any] | None) -> tuple[list[str], dict[str, str], dict[str, str]]:
        """Freeze all but the trainable part; returns the frozen modules and the references of the frozen check."""
        frozen = apply_freeze(model, stage.trainable)
        reference = {m: d for m, d in reference.items() if m in frozen}  # trainable parts may move
        # Frozen modules not handed over must not move either: reference = their initial state.
        initial = module_digests(model, [m for m in frozen if m not in reference])
        if payload is not None:
            initial.update(dict(payload["handover"].get("initial", {})))
        return frozen, reference, initial

    def _sync_batchnorm(self, stage: Stage) -> None:
        ctx = self.ctx
        if self.recipe.train.sync_batchnorm and ctx.enabled:
            if ctx.device.type == "cuda":
                stage.part = nn.SyncBatchNorm.convert_sync_batchnorm(stage.part)
            elif ctx.is_main:
                print("pyfu: sync_batchnorm needs CUDA (SyncBatchNorm has no CPU kernel); using per-rank "
                      "BatchNorm on CPU", file=sys.stderr)

    def _trainable_parameters(self, model: nn.Module, stage: Stage) -> list[tuple[str, nn.Parameter]]:
        params = trainable_parameters(model, stage.trainable)
        if not params:
            raise PyfuError(f"stage {self.config.name!r} has no trainable parameters")
        return params

    def _train_dataset(self, stage: Stage) -> tuple[Dataset, int]:
        """The augmented training split and the iterations per epoch of one process."""
        cfg, ctx = self.config, self.ctx
        dataset = self.data.build_dataset(self.recipe.data, "train", stage.purpose, augment_options(cfg))
        per_rank = len(dataset) // ctx.world_size
        iters_per_epoch = per_rank // cfg.batch_size
        if iters_per_epoch < 1:
            raise PyfuError(f"stage {cfg.name!r}: batch_size {cfg.batch_size} exceeds the {per_rank} training "
                            f"sample(s) per process ({len(dataset)} in total, {ctx.world_size} process(es))")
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

    def _restore(self, state: _RunState, payload: dict[str, Any]) -> None:
        """Optimizer, schedule, scaler, iteration and this rank's RNG state from the resume checkpoint."""
        ctx, seed = self.ctx, self.recipe.train.seed
        state.optimizer.load_state_dict(payload["optimizer"])
        state.schedule.load_state_dict(payload["schedule"])
        if payload.get("scaler"):
            state.scaler.load_state_dict(payload["scaler"])
        state.iteration = int(payload["iteration"])
        rng = payload.get("rng", [])
        if len(rng) == ctx.world_size:
            restore_rng(rng[ctx.rank])
        else:
            seed_everything(seed + 1009 * ctx.rank + state.iteration)
            if ctx.is_main:
                print(f"pyfu: checkpoint has RNG states of {len(rng)} rank(s), this run has {ctx.world_size}; "
                      "reseeding", file=sys.stderr)
        self.log.write("resume", iteration=state.iteration, checkpoint=str(self.ckpt_path))

    def _start(self, state: _RunState) -> None:
        """Seed this rank for a fresh stage and log its set-up."""
        ctx = self.ctx
        seed_everything(self.recipe.train.seed + 1009 * ctx.rank + 17 * (self.index + 1))
        self.log.write("start", stage=self.config.name, max_iterations=state.max_iterations,
                       iterations_per_epoch=state.iters_per_epoch, world_size=ctx.world_size, device=str(ctx.device),
                       precision=self.precision, trainable=list(state.stage.trainable), frozen=state.frozen,
                       inherited=state.inherited, source=state.source, class_weights=state.weights,
                       train_samples=len(state.dataset),
                       trainable_parameters=sum(p.numel() for _, p in state.params))

    # -- checkpoint and validation --------------------------------------------------------------

    def _checkpoint(self, state: _RunState, complete: bool, extra: dict | None = None) -> None:
        """All ranks contribute their RNG state; rank 0 writes the checkpoint."""
        ctx = self.ctx
        rng_states = gather_objects(ctx, capture_rng())
        if not ctx.is_main:
            return
        payload = {
            "stage": self.config.name, "complete": complete, "iteration": state.iteration,
            "max_iterations": state.max_iterations, "epoch": state.iteration // state.iters_per_epoch,
            "world_size": ctx.world_size,
            "model": model_state(state.model, state.saved), "saved_modules": state.saved,
            "optimizer": state.optimizer.state_dict(), "schedule": state.schedule.state_dict(),
            "scaler": state.scaler.state_dict() if state.scaler.is_enabled() else {},
            "rng": rng_states, "valid": state.valid,
            "handover": {"modules": state.inherited, "digests": state.reference, "initial": state.initial,
                         "source": state.source},
            "torch_version": str(torch.__version__), **recipe_payload(self.recipe), **plugin_metadata(),
            **(extra or {}),
        }
        save_checkpoint(self.ckpt_path, payload)

    def _validate(self, state: _RunState) -> None:
        """Validation mIoU on rank 0 (when there is a validation split), then a barrier."""
        if state.valid_loader is not None:
            matrix = validate_stage(state.stage, state.valid_loader, state.num_classes, self.precision,
                                    self.ctx.device, self.config.val_batches)
            state.valid = {"iteration": state.iteration, "miou": matrix.miou(),
                           "per_class": matrix.per_class(state.names), "points": matrix.num_points}
            self.log.write("valid", iteration=state.iteration, epoch=state.iteration / state.iters_per_epoch,
                           miou=state.valid["miou"], per_class=state.valid["per_class"],
                           pixels=state.valid["points"])
        barrier(self.ctx)

    # -- training loop --------------------------------------------------------------------------

    def _train(self, state: _RunState) -> tuple[bool, Throughput]:
        """Train until ``max_iterations`` or ``stop_after``; returns whether it stopped early and the meter.
        A KeyboardInterrupt leaves a checkpoint behind."""
        progress = self._progress_bar(state)
        set_train_mode(state.model, state.stage.trainable, True)
        meter = Throughput()
        try:
            stopped = self._train_epochs(state, meter, progress)
        except KeyboardInterrupt:
            if progress is not None:
                progress.close()
            self._checkpoint(state, False)
            raise
        if progress is not None:
            progress.close()
        return stopped, meter

    def _progress_bar(self, state: _RunState) -> Any:
        if not (self.ctx.is_main and self.recipe.train.progress):
            return None
        from tqdm import tqdm

        return tqdm(total=state.max_iterations, initial=state.iteration, desc=f"{self.config.name}",
                    dynamic_ncols=True, file=sys.stderr, leave=True)

    def _epoch_loader(self, state: _RunState, epoch: int) -> DataLoader:
        """This rank's loader for ``epoch``, skipping the batches already done of it (resume)."""
        cfg, ctx = self.config, self.ctx
        state.sampler.set_epoch(epoch)
        state.sampler.skip = (state.iteration % state.iters_per_epoch) * cfg.batch_size
        generator = torch.Generator().manual_seed(self.recipe.train.seed * 7919 + epoch * 131 + ctx.rank)
        return DataLoader(state.dataset, batch_size=cfg.batch_size, sampler=state.sampler,
                          collate_fn=self.data.collate, num_workers=self.recipe.data.num_workers, drop_last=True,
                          generator=generator, pin_memory=ctx.device.type == "cuda")

    def _train_epochs(self, state: _RunState, meter: Throughput, progress: Any) -> bool:
        """The loop over epochs and batches; returns True when ``stop_after`` ended it."""
        cfg = self.config
        stopped = False
        steps_this_run = 0
        while state.iteration < state.max_iterations and not stopped:
            epoch = state.iteration // state.iters_per_epoch
            for batch in self._epoch_loader(state, epoch):
                loss, samples, frozen_s, step_s = self._step(state, batch)
                state.iteration += 1
                steps_this_run += 1
                meter.add(float(loss.detach()), samples * self.ctx.world_size, frozen_s, step_s)
                if state.iteration % self.recipe.train.log_every == 0 or state.iteration == state.max_iterations:
                    self._log_window(state, meter, epoch, progress)
                if progress is not None:
                    progress.update(1)
                if cfg.val_every and state.iteration % cfg.val_every == 0 and state.iteration < state.max_iterations:
                    self._validate(state)
                if state.iteration % cfg.checkpoint_every == 0 and state.iteration < state.max_iterations:
                    self._checkpoint(state, False)
                if state.iteration >= state.max_iterations:
                    break
                if self.stop_after is not None and steps_this_run >= self.stop_after:
                    stopped = True
                    break
            if (cfg.epochs and state.iteration % state.iters_per_epoch == 0 and state.iteration < state.max_iterations
                    and not stopped):
                self._validate(state)
        return stopped

    def _step(self, state: _RunState, batch: dict) -> tuple[torch.Tensor, int, float, float]:
        """One optimizer step; returns the loss, the batch size, and the frozen-forward and trainable-step seconds."""
        cfg, ctx = self.config, self.ctx
        batch = to_device(batch, ctx.device)
        t0 = time.perf_counter()
        with autocast(self.precision, ctx.device):
            inputs = state.stage.frozen_inputs(batch)
            t1 = time.perf_counter()
            logits = state.net(*inputs)
        loss = weighted_cross_entropy(logits, state.stage.target(batch), state.weight_tensor)
        if not torch.isfinite(loss):
            raise PyfuError(f"stage {cfg.name!r}: loss is {loss.item()} at iteration {state.iteration}; "
                            "lower the learning rate or use fp32")
        state.optimizer.zero_grad(set_to_none=True)
        state.scaler.scale(loss).backward()
        if cfg.grad_clip:
            state.scaler.unscale_(state.optimizer)
            torch.nn.utils.clip_grad_norm_([p for _, p in state.params], cfg.grad_clip)
        state.scaler.step(state.optimizer)
        state.scaler.update()
        state.schedule.step()
        if ctx.device.type == "cuda":
            torch.cuda.synchronize(ctx.device)
        t2 = time.perf_counter()
        return loss, int(inputs[-1].shape[0]), t1 - t0, t2 - t1

    def _log_window(self, state: _RunState, meter: Throughput, epoch: int, progress: Any) -> None:
        """The ``train`` record of the window just ended; then a new window."""
        window = meter.window()
        lr = state.schedule.lr()
        self.log.write("train", iteration=state.iteration, epoch=epoch, loss=window.loss, lr=lr,
                       samples_per_s=window.samples_per_s, frozen_s=window.frozen_s, trainable_s=window.trainable_s)
        if progress is not None:
            progress.set_postfix(loss=f"{window.loss:.3f}", lr=f"{lr:.2e}",
                                 samples_s=f"{window.samples_per_s:.1f}")
        # The first window (the stage's first iteration alone) includes warm-up: not in the totals.
        meter.next_window(window, count=state.iteration > 1 or window.steps > 1)

    # -- end of stage ---------------------------------------------------------------------------

    def _finish(self, state: _RunState, result: StageResult) -> StageResult:
        """Final validation, cross-rank identity, frozen check, final checkpoint, ``end`` record and plot."""
        cfg, ctx = self.config, self.ctx
        self._validate(state)
        result.valid = state.valid
        broadcast_state(state.stage.part, ctx)  # BN statistics of the trainable part: rank 0's everywhere
        identity = self._check_ranks(state)
        now = self._check_frozen(state)
        result.complete = True
        self._checkpoint(state, True, {"rank_checksum": identity, "frozen_check": {"ok": True, "digests": now}})
        self.log.write("end", iteration=state.iteration, samples_per_s=result.samples_per_s,
                       valid_miou=state.valid.get("miou"), frozen_s_per_step=result.frozen_s_per_step,
                       trainable_s_per_step=result.trainable_s_per_step)
        if ctx.is_main:
            plot_training_curves(self.dir / "metrics.jsonl", self.dir / "curves.png",
                                 title=f"{self.recipe.name}: stage {cfg.name}")
        barrier(ctx)
        return result

    def _check_ranks(self, state: _RunState) -> dict[str, Any]:
        """Log the cross-rank checksum; raise RanksDiverged when the ranks' model states differ."""
        identity = check_identical(state.model, self.ctx)
        self.log.write("rank_checksum", **identity)
        if not identity["identical"]:
            raise RanksDiverged(f"stage {self.config.name!r}: model state differs between ranks: {identity['per_rank']}")
        return identity

    def _check_frozen(self, state: _RunState) -> dict[str, str]:
        """Log the frozen check; raise FrozenModuleChanged when a frozen module moved. Returns the digests now."""
        reference, initial, source = state.reference, state.initial, state.source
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

    # -- data helpers ---------------------------------------------------------------------------

    def _valid_loader(self, stage: Stage) -> DataLoader | None:
        try:
            dataset = self.data.build_dataset(self.recipe.data, "valid", stage.purpose, None)
        except PyfuError as error:
            print(f"pyfu: no validation for stage {stage.name}: {error}", file=sys.stderr)
            return None
        if len(dataset) == 0:
            return None
        return DataLoader(dataset, batch_size=self.config.batch_size, shuffle=False, collate_fn=self.data.collate,
                          num_workers=self.recipe.data.num_workers)

    def _class_weights(self, stage: Stage, num_classes: int) -> list[float] | None:
        if self.config.class_weights == "none":
            return None
        data = self.recipe.data
        fingerprint = {"dataset": data.dataset, "root": str(Path(data.root).resolve()),
                       "sequences": list(data.train_sequences), "range": [data.range_image.height, data.range_image.width],
                       "camera": [data.camera_image.height, data.camera_image.width],
                       "crop": data.overlap.model_dump(), "target": stage.name, "num_classes": num_classes}

        def labels() -> Iterator[torch.Tensor]:
            dataset = self.data.build_dataset(data, "train", stage.purpose, None)
            for i in range(len(dataset)):
                yield stage.target(self.data.collate([dataset[i]]))

        return cached_class_weights(self.out_dir / "class_weights.json", stage.name, fingerprint, labels(), num_classes,
                                    write=self.ctx.is_main)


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
          data: DataHooks | None = None) -> list[StageResult]:
    """Run the recipe's stages (or the named subset, in recipe order) and return their results.

    ``resume`` continues each unfinished stage from its checkpoint and skips finished ones;
    ``stop_after`` stops (with a checkpoint) after that many iterations of this invocation.
    Under ``torchrun`` every rank calls this; rank 0 alone writes logs and checkpoints.
    """
    indices = select_stages(recipe, stages)
    ctx = init_distributed(recipe.train.device)
    try:
        check_precision(recipe.train.precision, ctx.device)
        if recipe.train.threads:
            torch.set_num_threads(recipe.train.threads)
        out = Path(out_dir or recipe.train.out_dir)
        model_factory = model_factory or default_model_factory
        data = data or DataHooks.default()
        from ..graph.guard import preflight_recipe  # one batch through the model before any stage trains

        preflight_recipe(recipe, [recipe.train.stages[i].name for i in indices], data.build_dataset, data.collate,
                         ctx.device)
        results = []
        for index in indices:
            runner = StageRunner(recipe, index, out, ctx, resume=resume, stop_after=stop_after,
                                 model_factory=model_factory, data=data)
            result = runner.run()
            results.append(result)
            if not result.complete:
                break
        return results
    finally:
        shutdown(ctx)


def parse_stage_list(text: str | None) -> list[str] | None:
    """``"lidar,fusion"`` -> ``["lidar", "fusion"]`` (None for empty)."""
    if not text:
        return None
    return [s.strip() for s in text.split(",") if s.strip()]
