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
        cfg, ctx, train_cfg = self.config, self.ctx, self.recipe.train
        resume_payload = None
        if self.resume and self.ckpt_path.is_file():
            resume_payload = load_checkpoint(self.ckpt_path)
            if resume_payload.get("complete"):
                if ctx.is_main:
                    print(f"[{cfg.name}] already complete in {self.ckpt_path}; skipping", file=sys.stderr)
                return StageResult(cfg.name, self.dir, self.ckpt_path, True, int(resume_payload["iteration"]),
                                   int(resume_payload["max_iterations"]), dict(resume_payload.get("valid", {})),
                                   skipped=True)
        if resume_payload is None and ctx.is_main:
            self.dir.mkdir(parents=True, exist_ok=True)
            (self.dir / "metrics.jsonl").unlink(missing_ok=True)
        barrier(ctx)

        seed_everything(train_cfg.seed)
        model = self.model_factory(self.recipe).to(ctx.device)
        stage = build_stage(cfg, model)
        if resume_payload is not None:
            load_model_state(model, resume_payload["model"], strict=True, source=f"checkpoint {self.ckpt_path}")
            handover = resume_payload["handover"]
            inherited = list(handover["modules"])
            reference = dict(handover["digests"])
            source = handover["source"]
        else:
            inherited, reference, source = self._hand_over(model, stage)
        frozen = apply_freeze(model, stage.trainable)
        reference = {m: d for m, d in reference.items() if m in frozen}  # trainable parts may move
        # Frozen modules not handed over must not move either: reference = their initial state.
        initial = module_digests(model, [m for m in frozen if m not in reference])
        if resume_payload is not None:
            initial.update(dict(resume_payload["handover"].get("initial", {})))
        saved = sorted(set(inherited) | set(stage.trainable))

        if train_cfg.sync_batchnorm and ctx.enabled:
            if ctx.device.type == "cuda":
                stage.part = nn.SyncBatchNorm.convert_sync_batchnorm(stage.part)
            elif ctx.is_main:
                print("pyfu: sync_batchnorm needs CUDA (SyncBatchNorm has no CPU kernel); using per-rank "
                      "BatchNorm on CPU", file=sys.stderr)

        params = trainable_parameters(model, stage.trainable)
        if not params:
            raise PyfuError(f"stage {cfg.name!r} has no trainable parameters")
        main_params = [p for n, p in params if not n.startswith("camera_backbone.") or cfg.name == "camera"]
        camera_params = [p for n, p in params if n.startswith("camera_backbone.") and cfg.name == "fusion"]
        groups = [{"params": main_params, "lr": cfg.optimizer.lr}]
        if camera_params:
            groups.append({"params": camera_params, "lr": cfg.camera_lr or cfg.optimizer.lr})
        opt_cfg = cfg.optimizer
        if opt_cfg.name == "sgd":
            optimizer: torch.optim.Optimizer = torch.optim.SGD(groups, lr=opt_cfg.lr, momentum=opt_cfg.momentum,
                                                               weight_decay=opt_cfg.weight_decay)
        else:
            optimizer = torch.optim.Adam(groups, lr=opt_cfg.lr, weight_decay=opt_cfg.weight_decay)

        dataset = self.data.build_dataset(self.recipe.data, "train", stage.purpose, augment_options(cfg))
        per_rank = len(dataset) // ctx.world_size
        iters_per_epoch = per_rank // cfg.batch_size
        if iters_per_epoch < 1:
            raise PyfuError(f"stage {cfg.name!r}: batch_size {cfg.batch_size} exceeds the {per_rank} training "
                            f"sample(s) per process ({len(dataset)} in total, {ctx.world_size} process(es))")
        max_iterations = cfg.iterations or cfg.epochs * iters_per_epoch  # type: ignore[operator]
        schedule = PolySchedule(optimizer, max_iterations, opt_cfg.poly_power)
        scaler = torch.amp.GradScaler("cuda", enabled=self.precision == "fp16")

        num_classes = stage_num_classes(self.recipe, cfg.name)
        weights = self._class_weights(stage, num_classes)
        weight_tensor = None if weights is None else torch.tensor(weights, dtype=torch.float32, device=ctx.device)

        if ctx.enabled:
            ddp_kwargs: dict[str, Any] = {"find_unused_parameters": stage.find_unused_parameters}
            if ctx.device.type == "cuda":
                ddp_kwargs["device_ids"] = [ctx.device.index]
            net: nn.Module = torch.nn.parallel.DistributedDataParallel(stage.part, **ddp_kwargs)
        else:
            net = stage.part

        iteration = 0
        if resume_payload is not None:
            optimizer.load_state_dict(resume_payload["optimizer"])
            schedule.load_state_dict(resume_payload["schedule"])
            if resume_payload.get("scaler"):
                scaler.load_state_dict(resume_payload["scaler"])
            iteration = int(resume_payload["iteration"])
            rng = resume_payload.get("rng", [])
            if len(rng) == ctx.world_size:
                restore_rng(rng[ctx.rank])
            else:
                seed_everything(train_cfg.seed + 1009 * ctx.rank + iteration)
                if ctx.is_main:
                    print(f"pyfu: checkpoint has RNG states of {len(rng)} rank(s), this run has {ctx.world_size}; "
                          "reseeding", file=sys.stderr)
            self.log.write("resume", iteration=iteration, checkpoint=str(self.ckpt_path))
        else:
            seed_everything(train_cfg.seed + 1009 * ctx.rank + 17 * (self.index + 1))
            self.log.write("start", stage=cfg.name, max_iterations=max_iterations, iterations_per_epoch=iters_per_epoch,
                           world_size=ctx.world_size, device=str(ctx.device), precision=self.precision,
                           trainable=list(stage.trainable), frozen=frozen, inherited=inherited, source=source,
                           class_weights=weights, train_samples=len(dataset),
                           trainable_parameters=sum(p.numel() for _, p in params))

        sampler = ResumableSampler(dataset, ctx.world_size, ctx.rank, train_cfg.seed)
        valid_loader = self._valid_loader(stage) if ctx.is_main else None
        valid: dict[str, Any] = dict(resume_payload.get("valid", {})) if resume_payload else {}
        names = class_names(self.recipe, num_classes)

        def checkpoint(complete: bool, extra: dict | None = None) -> None:
            rng_states = gather_objects(ctx, capture_rng())
            if not ctx.is_main:
                return
            payload = {
                "stage": cfg.name, "complete": complete, "iteration": iteration, "max_iterations": max_iterations,
                "epoch": iteration // iters_per_epoch, "world_size": ctx.world_size,
                "model": model_state(model, saved), "saved_modules": saved,
                "optimizer": optimizer.state_dict(), "schedule": schedule.state_dict(),
                "scaler": scaler.state_dict() if scaler.is_enabled() else {},
                "rng": rng_states, "valid": valid,
                "handover": {"modules": inherited, "digests": reference, "initial": initial, "source": source},
                "torch_version": str(torch.__version__), **recipe_payload(self.recipe), **plugin_metadata(),
                **(extra or {}),
            }
            save_checkpoint(self.ckpt_path, payload)

        def run_validation() -> None:
            nonlocal valid
            if valid_loader is not None:
                matrix = validate_stage(stage, valid_loader, num_classes, self.precision, ctx.device, cfg.val_batches)
                valid = {"iteration": iteration, "miou": matrix.miou(), "per_class": matrix.per_class(names),
                         "points": matrix.num_points}
                self.log.write("valid", iteration=iteration, epoch=iteration / iters_per_epoch,
                               miou=valid["miou"], per_class=valid["per_class"], pixels=valid["points"])
            barrier(ctx)

        progress = None
        if ctx.is_main and train_cfg.progress:
            from tqdm import tqdm

            progress = tqdm(total=max_iterations, initial=iteration, desc=f"{cfg.name}", dynamic_ncols=True,
                            file=sys.stderr, leave=True)
        set_train_mode(model, stage.trainable, True)
        window = {"loss": 0.0, "n": 0, "samples": 0, "t0": time.perf_counter(), "frozen": 0.0, "step": 0.0}
        totals = {"samples": 0, "time": 0.0, "frozen": 0.0, "step": 0.0, "steps": 0}
        stopped = False
        steps_this_run = 0
        try:
            while iteration < max_iterations and not stopped:
                epoch = iteration // iters_per_epoch
                sampler.set_epoch(epoch)
                sampler.skip = (iteration % iters_per_epoch) * cfg.batch_size
                generator = torch.Generator().manual_seed(train_cfg.seed * 7919 + epoch * 131 + ctx.rank)
                loader = DataLoader(dataset, batch_size=cfg.batch_size, sampler=sampler, collate_fn=self.data.collate,
                                    num_workers=self.recipe.data.num_workers, drop_last=True, generator=generator,
                                    pin_memory=ctx.device.type == "cuda")
                for batch in loader:
                    batch = to_device(batch, ctx.device)
                    t0 = time.perf_counter()
                    with autocast(self.precision, ctx.device):
                        inputs = stage.frozen_inputs(batch)
                        t1 = time.perf_counter()
                        logits = net(*inputs)
                    loss = weighted_cross_entropy(logits, stage.target(batch), weight_tensor)
                    if not torch.isfinite(loss):
                        raise PyfuError(f"stage {cfg.name!r}: loss is {loss.item()} at iteration {iteration}; "
                                        "lower the learning rate or use fp32")
                    optimizer.zero_grad(set_to_none=True)
                    scaler.scale(loss).backward()
                    if cfg.grad_clip:
                        scaler.unscale_(optimizer)
                        torch.nn.utils.clip_grad_norm_([p for _, p in params], cfg.grad_clip)
                    scaler.step(optimizer)
                    scaler.update()
                    schedule.step()
                    if ctx.device.type == "cuda":
                        torch.cuda.synchronize(ctx.device)
                    t2 = time.perf_counter()
                    iteration += 1
                    steps_this_run += 1
                    n = int(inputs[-1].shape[0])
                    window["loss"] += float(loss.detach())
                    window["n"] += 1
                    window["samples"] += n * ctx.world_size
                    window["frozen"] += t1 - t0
                    window["step"] += t2 - t1
                    if iteration % train_cfg.log_every == 0 or iteration == max_iterations:
                        elapsed = time.perf_counter() - window["t0"]
                        rate = window["samples"] / max(elapsed, 1e-9)
                        mean_loss = window["loss"] / window["n"]
                        self.log.write("train", iteration=iteration, epoch=epoch, loss=mean_loss,
                                       lr=schedule.lr(), samples_per_s=rate, frozen_s=window["frozen"] / window["n"],
                                       trainable_s=window["step"] / window["n"])
                        if progress is not None:
                            progress.set_postfix(loss=f"{mean_loss:.3f}", lr=f"{schedule.lr():.2e}",
                                                 samples_s=f"{rate:.1f}")
                        if iteration > 1 or window["n"] > 1:  # the first window includes warm-up
                            totals["samples"] += window["samples"]
                            totals["time"] += elapsed
                            totals["frozen"] += window["frozen"]
                            totals["step"] += window["step"]
                            totals["steps"] += window["n"]
                        window = {"loss": 0.0, "n": 0, "samples": 0, "t0": time.perf_counter(), "frozen": 0.0,
                                  "step": 0.0}
                    if progress is not None:
                        progress.update(1)
                    if cfg.val_every and iteration % cfg.val_every == 0 and iteration < max_iterations:
                        run_validation()
                    if iteration % cfg.checkpoint_every == 0 and iteration < max_iterations:
                        checkpoint(False)
                    if iteration >= max_iterations:
                        break
                    if self.stop_after is not None and steps_this_run >= self.stop_after:
                        stopped = True
                        break
                if cfg.epochs and iteration % iters_per_epoch == 0 and iteration < max_iterations and not stopped:
                    run_validation()
        except KeyboardInterrupt:
            if progress is not None:
                progress.close()
            checkpoint(False)
            raise
        if progress is not None:
            progress.close()

        result = StageResult(cfg.name, self.dir, self.ckpt_path, False, iteration, max_iterations)
        if totals["steps"]:
            result.samples_per_s = totals["samples"] / max(totals["time"], 1e-9)
            result.frozen_s_per_step = totals["frozen"] / totals["steps"]
            result.trainable_s_per_step = totals["step"] / totals["steps"]
        if stopped and iteration < max_iterations:
            checkpoint(False)
            self.log.write("stopped", iteration=iteration, reason=f"stop_after={self.stop_after}")
            return result

        # -- end of stage: cross-rank identity, frozen check, final checkpoint, plot -------------
        run_validation()
        result.valid = valid
        broadcast_state(stage.part, ctx)  # BN statistics of the trainable part: rank 0's everywhere
        identity = check_identical(model, ctx)
        self.log.write("rank_checksum", **identity)
        if not identity["identical"]:
            raise RanksDiverged(f"stage {cfg.name!r}: model state differs between ranks: {identity['per_rank']}")
        now = module_digests(model, list(reference) + list(initial))
        changed = [m for m, d in {**reference, **initial}.items() if now.get(m) != d]
        state = model.state_dict()
        self.log.write("frozen_check", modules={m: {"reference": d, "now": now.get(m),
                                                    "float_sum": float_checksum(state, [m])}
                                                for m, d in {**reference, **initial}.items()},
                       checked_against=source or "initial state", ok=not changed)
        if changed:
            raise FrozenModuleChanged(f"stage {cfg.name!r}: frozen module(s) {changed} changed during training "
                                      f"(parameter/buffer digests differ from {source or 'their initial state'})")
        result.complete = True
        checkpoint(True, {"rank_checksum": identity, "frozen_check": {"ok": True, "digests": now}})
        self.log.write("end", iteration=iteration, samples_per_s=result.samples_per_s, valid_miou=valid.get("miou"),
                       frozen_s_per_step=result.frozen_s_per_step, trainable_s_per_step=result.trainable_s_per_step)
        if ctx.is_main:
            plot_training_curves(self.dir / "metrics.jsonl", self.dir / "curves.png",
                                 title=f"{self.recipe.name}: stage {cfg.name}")
        barrier(ctx)
        return result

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
