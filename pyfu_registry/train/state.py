"""What one run of a stage works with, built once by the runner's set-up."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from .handover import HandOver
from .schedule import PolySchedule
from .stages import Stage
from .throughput import Throughput, ThroughputWindow


@dataclass
class StageState:
    """Model, optimizer, data and progress of one stage run; ``iteration`` advances per step."""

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
    handover: HandOver
    frozen: list[str]
    saved: list[str]
    valid_loader: DataLoader | None
    names: list[str]
    iteration: int = 0
    epoch_of_step: int = 0  # epoch of the latest step
    valid: dict[str, Any] = field(default_factory=dict)
    meter: Throughput = field(default_factory=Throughput)
    last_window: ThroughputWindow | None = None
    last_window_iteration: int = -1
    end_checks: dict[str, Any] = field(default_factory=dict)
