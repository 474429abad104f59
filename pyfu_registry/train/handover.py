"""The hand-over between stages: which checkpoint a stage starts from, what it loads (strictly),
what it freezes, and the references of the end-of-stage frozen check, as one typed record."""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torch import nn

from ..recipe.schema import Recipe
from .checkpoint import CheckpointError, load_model_state
from .freeze import apply_freeze, checkpoint_digests, module_digests
from .head_init import start_head_from_lidar
from .stage_files import upstream_checkpoint
from .stages import Stage

log = logging.getLogger(__name__)


@dataclass
class HandOver:
    """What a stage received: handed-over modules, digests of the frozen ones (the frozen check's
    reference), digests of frozen modules not handed over (their initial state), the source."""

    modules: list[str] = field(default_factory=list)
    digests: dict[str, str] = field(default_factory=dict)
    initial: dict[str, str] = field(default_factory=dict)
    source: str = ""

    def to_payload(self) -> dict[str, Any]:
        return {"modules": list(self.modules), "digests": dict(self.digests), "initial": dict(self.initial),
                "source": self.source}

    @classmethod
    def from_payload(cls, payload: dict[str, Any]) -> HandOver:
        return cls(list(payload["modules"]), dict(payload["digests"]), dict(payload.get("initial", {})),
                   str(payload["source"]))


def required_modules(stage: Stage) -> tuple[str, ...]:
    """Modules the hand-over must provide: a fusion stage that trains the camera backbone
    needs only the lidar backbone (the camera one may start from weights or from scratch)."""
    if stage.name == "fusion" and stage.config.train_camera:
        return tuple(m for m in stage.requires if m != "camera_backbone")
    return stage.requires


def hand_over(recipe: Recipe, model: nn.Module, stage: Stage, source: Path | None) -> HandOver:
    """Load ``source`` (the previous stage's checkpoint or ``init_from``, checked by
    :func:`.stage_files.upstream_checkpoint`) into ``model``, strictly unless
    the stage says ``strict_load: false``; a fusion stage may then start its pyramid head from the
    lidar head (:mod:`.head_init`). Called on a fresh start only (a resume loads the stage's own state)."""
    config = stage.config
    required = required_modules(stage)
    record = HandOver()
    payload = upstream_checkpoint(config.name, source)
    if payload is None:
        if required and config.strict_load:
            raise CheckpointError(
                f"stage {config.name!r} trains on frozen pretrained {', '.join(required)} but the "
                "recipe runs no stage before it: set init_from to a checkpoint (or strict_load: false)")
    else:
        info = load_model_state(model, payload["model"], required=required, strict=config.strict_load,
                                source=f"checkpoint {source}")
        record.modules = info["modules"]
        # Reference of the frozen check: the loaded state. After a strict load it is the checkpoint's
        # own (asserted here); after a lenient one it is what was loaded plus the initialised rest.
        record.digests = module_digests(model, record.modules)
        if config.strict_load and record.digests != checkpoint_digests(payload["model"], record.modules):
            raise CheckpointError(f"{source}: loaded state differs from the checkpoint's")
        record.source = str(source)
    if "camera_backbone" in stage.trainable and stage.name == "fusion" and "camera_backbone" not in record.modules:
        _camera_start(recipe, model, source)
    if stage.name == "fusion":
        start_head_from_lidar(recipe, model, record.modules)
    return record


def _camera_start(recipe: Recipe, model: nn.Module, source: Path | None) -> None:
    """A fusion stage training the camera backbone without a handed-over one: the recipe's local
    weights (``model.camera_backbone.checkpoint``), else from scratch — said on stderr either way."""
    ref = recipe.model.camera_backbone
    where = f"not in {source}" if source else "no checkpoint to start from"
    if ref is not None and ref.checkpoint:
        from ..weights import load_weights

        report = load_weights(model.camera_backbone, ref.checkpoint, strict=False, source="auto")
        log.info("camera backbone weights from %s\n%s", ref.checkpoint, report)
        print(f"pyfu: fusion stage: camera backbone {where}; starting it from {ref.checkpoint} "
              "(model.camera_backbone.checkpoint)", file=sys.stderr)
    else:
        print(f"pyfu: fusion stage: camera backbone {where} and the recipe names no "
              "model.camera_backbone.checkpoint; training it from scratch", file=sys.stderr)


def freeze(model: nn.Module, stage: Stage, record: HandOver) -> list[str]:
    """Freeze all but the trainable part; keeps in ``record`` the frozen check's references of the
    frozen modules only (handed-over digests, else their initial state). Returns the frozen modules."""
    frozen = apply_freeze(model, stage.trainable)
    record.digests = {m: d for m, d in record.digests.items() if m in frozen}  # trainable parts may move
    record.initial = module_digests(model, [m for m in frozen if m not in record.digests])
    return frozen
