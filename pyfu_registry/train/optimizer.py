"""The stage's optimizer: SGD (momentum) or Adam over its trainable parameters."""

from __future__ import annotations

import torch
from torch import nn

from .config import StageConfig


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
