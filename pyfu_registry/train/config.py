"""The ``train`` section of a recipe: the stages to run and how each one is optimised."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ..data.config import Section


class OptimizerConfig(Section):
    """SGD (momentum) or Adam, with weight decay; learning rate decays by the poly schedule."""

    name: Literal["sgd", "adam"] = "sgd"
    lr: float = Field(0.07, gt=0)
    momentum: float = Field(0.9, ge=0)
    weight_decay: float = Field(1e-4, ge=0)
    poly_power: float = 0.9


class StageConfig(Section):
    """One training stage: ``lidar``, ``camera`` or ``fusion``."""

    name: Literal["lidar", "camera", "fusion"]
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


class TrainConfig(Section):
    """Stages in order, precision, seed and output folder."""

    out_dir: str = "runs/default"
    seed: int = 0
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"
    device: str = "auto"
    sync_batchnorm: bool = False
    log_every: int = Field(10, ge=1)
    stages: list[StageConfig] = []
