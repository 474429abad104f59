"""The three training stages: what each one trains, what it freezes, its input and its target.

* ``lidar``: the lidar backbone on range images; loss on its own logits vs ``range_labels``.
* ``camera``: the camera backbone on camera images; loss on its own logits vs ``camera_labels``.
* ``fusion``: both backbones frozen (run under ``torch.no_grad`` in eval mode, outside DDP); the
  fusion network is trained on the overlap crop: fused logits vs ``range_labels`` cropped to
  ``model.crop``. ``train_camera`` makes the camera backbone part of the trainable side.

Each stage's *trainable part* is a small module holding only trainable submodules; the engine
wraps that part (and nothing frozen) in DistributedDataParallel.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import PyfuError
from ..specs import Crop
from .config import StageConfig

#: Which data-set purpose feeds each stage (``build_dataset(..., purpose=...)``).
PURPOSE = {"lidar": "lidar", "camera": "camera", "fusion": "fusion"}

#: Top-level submodules a stage needs from earlier stages (strict hand-over checks these exist).
REQUIRES = {"lidar": (), "camera": (), "fusion": ("lidar_backbone", "camera_backbone")}


def _full_res(logits: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    if tuple(logits.shape[-2:]) == tuple(size):
        return logits
    return F.interpolate(logits, size=size, mode="bilinear", align_corners=False)


class BackbonePart(nn.Module):
    """Trainable part of the ``lidar`` / ``camera`` stage: one backbone, its own logits at input size."""

    def __init__(self, backbone: nn.Module) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return _full_res(self.backbone(image).logits, tuple(image.shape[-2:]))


class FusionPart(nn.Module):
    """Trainable part of the ``fusion`` stage: the fusion network (and the camera backbone when
    ``train_camera``); the frozen backbones' features come in as arguments."""

    def __init__(self, fusion_network: nn.Module, camera_backbone: nn.Module | None = None) -> None:
        super().__init__()
        self.fusion_network = fusion_network
        self.camera_backbone = camera_backbone

    def forward(self, lidar_features, camera, mapping: torch.Tensor) -> torch.Tensor:
        if self.camera_backbone is not None:
            camera = self.camera_backbone(camera)
        return self.fusion_network(lidar_features, camera, mapping)


@dataclass
class Stage:
    """A stage bound to a model: trainable prefixes, the trainable part, forward and target."""

    config: StageConfig
    model: nn.Module
    part: nn.Module
    trainable: tuple[str, ...]

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def purpose(self) -> str:
        return PURPOSE[self.name]

    @property
    def requires(self) -> tuple[str, ...]:
        return REQUIRES[self.name]

    @property
    def crop(self) -> Crop | None:
        return getattr(self.model, "crop", None)

    def frozen_inputs(self, batch: dict) -> tuple:
        """Inputs of the trainable part; in the fusion stage the frozen backbones run here, under no_grad."""
        if self.name == "lidar":
            return (batch["range_image"],)
        if self.name == "camera":
            return (batch["camera_image"],)
        with torch.no_grad():
            lidar = self.model.lidar_backbone(batch["range_image"])
            camera = batch["camera_image"] if self.config.train_camera else self.model.camera_backbone(batch["camera_image"])
        return (lidar, camera, batch["mapping"])

    def target(self, batch: dict) -> torch.Tensor:
        """Labels the stage's logits are compared with."""
        if self.name == "lidar":
            return batch["range_labels"]
        if self.name == "camera":
            return batch["camera_labels"]
        c = self.crop
        return batch["range_labels"][:, c.top:c.top + c.height, c.left:c.left + c.width]

    @property
    def find_unused_parameters(self) -> bool:
        """True only when the camera backbone trains inside the fusion stage: its own classifier
        is not on the fused path and receives no gradient."""
        return self.name == "fusion" and self.config.train_camera


def build_stage(config: StageConfig, model: nn.Module) -> Stage:
    """Bind ``config`` to ``model``; errors when the model lacks what the stage trains."""
    name = config.name
    camera = getattr(model, "camera_backbone", None)
    fusion = getattr(model, "fusion_network", None)
    if name == "lidar":
        return Stage(config, model, BackbonePart(model.lidar_backbone), ("lidar_backbone",))
    if name == "camera":
        if camera is None:
            raise PyfuError("stage 'camera' needs model.camera_backbone, which this recipe does not have")
        return Stage(config, model, BackbonePart(camera), ("camera_backbone",))
    if camera is None or fusion is None:
        raise PyfuError("stage 'fusion' needs a camera backbone and a fusion network "
                        "(model.camera_backbone and model.fusion / model.late_fusion); this recipe is lidar-only")
    trainable = ("fusion_network", "camera_backbone") if config.train_camera else ("fusion_network",)
    part = FusionPart(fusion, camera if config.train_camera else None)
    return Stage(config, model, part, trainable)
