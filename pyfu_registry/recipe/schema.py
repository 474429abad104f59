"""Recipe schema: a recipe is data (safe YAML) naming registered plugins, never import paths.

Plugin parameters stay raw dicts here; the validator checks them against each plugin's own
pydantic model, so errors name the recipe path (``model.fusion.levels[1].block.params``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, PositiveInt, PrivateAttr, field_validator

from ..data.config import DataConfig
from ..train.config import TrainConfig
from .plugin_ref import PluginRef
from .section import Section

#: A per-axis (rows, columns) stride of positive integers.
GridStride = tuple[PositiveInt, PositiveInt]


class BackboneRef(PluginRef):
    """A backbone plugin, optionally with a local checkpoint to load (never a URL).

    ``num_classes``: classes of the backbone's own logits. The lidar backbone's are always
    ``model.num_classes`` (it trains on the point labels): give it only to say so. The camera
    backbone's default to ``model.num_classes`` and must equal the camera labels' class count
    when a camera stage trains it (e.g. 20 for the synthetic set, 20 for KITTI semantic via
    ``data.camera_root``); validation checks both.
    """

    checkpoint: str | None = None
    num_classes: int | None = Field(None, ge=1)

    @field_validator("checkpoint")
    @classmethod
    def _local_only(cls, value: str | None) -> str | None:
        if value and "://" in value:
            raise ValueError("checkpoints are local file paths; nothing is downloaded")
        return value


class LevelConfig(Section):
    """One Pyramid Fusion Backbone level: output grid on the crop and the fusion block."""

    grid_stride: GridStride
    block: PluginRef = PluginRef(name="irb")


class FusionConfig(Section):
    """The Pyramid Fusion Backbone: one fusion module per level, then two-way aggregation.

    ``levels`` replaces a base recipe's list whole (lists are never merged by ``extends``):
    a recipe that gives one level gets a one-level PFB.
    """

    channels: int = Field(128, ge=1)
    levels: list[LevelConfig]


class LateFusionConfig(Section):
    """The two late-fusion modules of the Pyramid Fusion Head (camera final, then lidar final);
    without a PFB (the LF baseline) one module: lidar final fused with camera final.

    ``channels`` defaults to the PFB's channels; ``grid_stride`` is for late fusion alone (no
    PFB), where it defaults to the lidar backbone's ``final`` stride; with a PFB it is refused,
    since late fusion then works on the finest PFB grid.
    """

    block: PluginRef = PluginRef(name="irb")
    channels: int | None = Field(None, ge=1)
    grid_stride: GridStride | None = None


class ModelConfig(Section):
    """The PyFu graph. Absent parts give the ablations: no ``fusion`` and no ``head`` is the
    lidar backbone alone, or late fusion only when ``late_fusion`` is given.

    ``guard``: when the run-time guard compares each plugin module's outputs with its declared
    spec: ``first`` (first forward and whenever the input size changes), ``always`` (every
    call, for debugging) or ``off``.
    """

    num_classes: int = Field(20, ge=2)
    lidar_backbone: BackboneRef
    camera_backbone: BackboneRef | None = None
    fusion: FusionConfig | None = None
    head: PluginRef | None = None
    late_fusion: LateFusionConfig | None = None
    checkpoint: str | None = None
    guard: Literal["first", "always", "off"] = "first"

    @field_validator("guard", mode="before")
    @classmethod
    def _yaml_booleans(cls, value: Any) -> Any:
        # YAML 1.1 reads a bare ``off`` / ``on`` as a boolean
        return {False: "off", True: "first"}.get(value, value) if isinstance(value, bool) else value


class Recipe(Section):
    """A whole recipe: name, data, model and training stages."""

    name: str = "unnamed"
    description: str = ""
    data: DataConfig = DataConfig()
    model: ModelConfig
    train: TrainConfig = TrainConfig()
    #: The file the recipe was loaded from ("" when built in code): messages name it first.
    _source_path: str = PrivateAttr("")
    #: Which file (a base) or ``--set`` wrote each value (an ``Origins``; None when built in code).
    _origins: Any = PrivateAttr(None)

    def annotate_origins(self, problems: list[Any]) -> list[Any]:
        """``problems`` with the base recipe or ``--set`` named where one wrote the bad value."""
        return self._origins.annotate(problems, self._source_path) if self._origins is not None else problems

    @property
    def label(self) -> str:
        """How messages name the recipe: its file, then its ``name``."""
        return recipe_label(self._source_path, self.name)


def recipe_label(path: str | object, name: object = None) -> str:
    """A recipe as every message names it: ``path (name)``, or whichever of the two is known."""
    path, name = str(path or ""), str(name or "")
    if path and name and Path(path).stem != name:
        return f"{path} ({name})"
    return path or name
