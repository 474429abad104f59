"""The ``train`` section of a recipe: the stages to run and how each one is optimised.

A stage trains one part of the PyFu graph (paper §IV-A): ``lidar`` (the lidar backbone on its
own logits), ``camera`` (the camera backbone on camera labels) and ``fusion`` (both backbones
frozen, the fusion network trained on the overlap crop). Each stage writes
``<out_dir>/<stage>/checkpoint.pt``; the next stage starts from the previous stage's checkpoint
(or ``init_from``) and loads it strictly.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ..recipe.plugin_ref import PluginRef
from ..recipe.section import Section

StageName = Literal["lidar", "camera", "fusion"]


class OptimizerConfig(Section):
    """SGD (momentum) or Adam, with weight decay; learning rate decays by the poly schedule
    ``lr_i = lr * (1 - i / i_max) ** poly_power`` per iteration (the usual reading of the paper's
    printed ``1 - (i / i_max) ** 0.9``)."""

    name: Literal["sgd", "adam"] = "sgd"
    lr: float = Field(0.07, gt=0)
    momentum: float = Field(0.9, ge=0)
    weight_decay: float = Field(1e-4, ge=0)
    poly_power: float = Field(0.9, ge=0)


class StageConfig(Section):
    """One training stage: ``lidar``, ``camera`` or ``fusion``.

    Give ``iterations`` or ``epochs`` (not both). ``batch_size`` is per process: under
    ``torchrun --nproc_per_node=N`` the effective batch is N times larger. ``flip``/``crop``/``blur``/``rotation_deg`` are
    the training augmentations handed to the data set. ``train_camera`` (fusion only) leaves the
    camera backbone trainable at ``camera_lr``; without a handed-over camera backbone it starts
    from ``model.camera_backbone.checkpoint`` when the recipe gives one, else from scratch. ``init_from`` names a checkpoint file (or stage
    folder) to start from instead of the previous stage's; ``strict_load: false`` tolerates
    missing/unexpected keys in that hand-over.
    """

    name: StageName
    batch_size: int = Field(16, ge=1)
    iterations: int | None = Field(None, ge=1)
    epochs: int | None = Field(None, ge=1)
    optimizer: OptimizerConfig = OptimizerConfig()
    flip: float = Field(0.5, ge=0, le=1)
    crop: tuple[int, int] | None = None
    blur: float = Field(0.0, ge=0, le=1)
    rotation_deg: float = Field(0.0, ge=0)
    grad_clip: float | None = Field(None, gt=0)
    train_camera: bool = False
    camera_lr: float | None = Field(None, gt=0)
    strict_load: bool = True
    init_from: str | None = None
    class_weights: Literal["log_frequency", "none"] = "log_frequency"
    checkpoint_every: int = Field(200, ge=1)
    val_every: int | None = Field(None, ge=1)
    val_batches: int | None = Field(None, ge=1)

    @model_validator(mode="after")
    def _check(self) -> "StageConfig":
        if self.iterations is not None and self.epochs is not None:
            raise ValueError("give either iterations or epochs, not both")
        if self.iterations is None and self.epochs is None:
            raise ValueError("give iterations or epochs")
        if self.name != "fusion" and (self.train_camera or self.camera_lr is not None):
            raise ValueError("train_camera / camera_lr apply to the fusion stage only")
        return self


class TrainConfig(Section):
    """Stages in order, precision, seed and output folder.

    ``precision``: ``fp32``; ``bf16`` (autocast on CPU or CUDA); ``fp16`` (CUDA autocast with a
    gradient scaler; refused on CPU). ``device``: ``auto`` (CUDA when present), ``cpu``, ``cuda``
    or ``cuda:N``; under ``torchrun`` each rank takes ``cuda:LOCAL_RANK``. ``progress`` shows a
    tqdm bar on rank 0. ``threads`` sets ``torch.set_num_threads``; by default
    ``OMP_NUM_THREADS`` when set, else the CPUs this process may use (:mod:`pyfu_registry.threads`). ``loggers``: logger
    plugins (``[{name: tensorboard}, {name: mlflow, params: {tracking_uri: ...}}]``) that get each
    stage's parameters, metrics and artefacts on rank 0; they never change a result. ``seed`` is in
    ``[0, 2**32)`` (what numpy and every derived per-rank / per-epoch seed accept).
    ``collective_timeout_min``: under ``torchrun``, how long a rank waits for the others in one
    collective (gradient all-reduce, barrier) before every rank stops with a message naming it and the
    stage — a dead or stopped rank then costs minutes, not torch's half hour. Rank 0's validation and
    checkpoint writes happen while the others wait at a barrier: keep it above their duration.
    """

    out_dir: str = "runs/default"
    seed: int = Field(0, ge=0, lt=2**32)
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"
    device: str = "auto"
    sync_batchnorm: bool = False
    log_every: int = Field(10, ge=1)
    progress: bool = True
    threads: int | None = Field(None, ge=1)
    collective_timeout_min: float = Field(10.0, gt=0, le=24 * 60)
    stages: list[StageConfig] = []
    loggers: list[PluginRef] = []

    @model_validator(mode="after")
    def _unique_stages(self) -> "TrainConfig":
        names = [s.name for s in self.stages]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"stage(s) {duplicates} appear more than once; each stage has one folder")
        return self
