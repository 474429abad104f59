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


class AlignConfig(Section):
    """The IRB that aligns a fusion module's backbone input (camera features; in the
    ``head_first`` late fusion also the lidar ``final``) before the concatenation.

    Defaults follow the authors' code (``make_inv_block``): every kernel 1x1, hidden width 1.0x
    the *input*, no skip, output = the primary (lidar) input's channels. The form this project
    used before: ``{channels: 128, expansion: 4, expand_from: output, kernel: 3, shortcut: true}``.
    """

    channels: Literal["primary"] | PositiveInt = "primary"
    expansion: float = Field(1.0, gt=0)
    expand_from: Literal["input", "output", "wider"] = "input"
    kernel: Literal[1, 3] = 1
    shortcut: bool = False


class FusionModuleConfig(Section):
    """How every fusion module (PFB levels and late fusion) is built.

    ``width``: a block outputs ``width`` x its concatenated input (the authors: 0.75, so 36 / 60 /
    168 at the three levels with EfficientNet-B1 taps, 288 and 432 in the head) unless
    ``model.fusion.channels`` / ``model.late_fusion.channels`` fix a width. ``sampling``: camera
    features are read at the pooled mapping of each grid, bilinearly (``bilinear``), or the
    authors' way (``nearest``): the containing cell at the full-resolution crop, aligned there,
    then nearest-resized to the grid.
    """

    align: AlignConfig = AlignConfig()
    width: float = Field(0.75, gt=0)
    sampling: Literal["bilinear", "nearest"] = "bilinear"


class NeckConfig(Section):
    """The PFB's two-way FPN over the fused levels (the authors' ``TWOWAYFPN``).

    ``laterals``: separate 1x1 laterals for the top-down and the bottom-up path to ``channels``
    (192 in the authors' code), both paths summed, then a 3x3 convolution; without laterals the
    fused levels enter both paths as they are (then they must share one width, and ``channels``
    is that width or null). ``resample``: nearest as the authors, or bilinear.
    """

    channels: PositiveInt | None = 192
    laterals: bool = True
    resample: Literal["nearest", "bilinear"] = "nearest"


class FusionConfig(Section):
    """The Pyramid Fusion Backbone: one fusion module per level, then the two-way FPN (``neck``).

    ``levels`` replaces a base recipe's list whole (lists are never merged by ``extends``):
    a recipe that gives one level gets a one-level PFB. ``channels``: a fixed output width of
    every level's block; null (the default) applies ``model.fusion_module.width``.
    """

    channels: PositiveInt | None = None
    neck: NeckConfig = NeckConfig()
    levels: list[LevelConfig]


class LateFusionConfig(Section):
    """The late-fusion modules of the Pyramid Fusion Head.

    ``order``: ``decoders_first`` (the authors' code): the lidar decoder's ``final`` fused with
    the camera's ``final`` (the LF module of Table I), then that fused with the head's features
    (no IRB, no camera input); ``head_first``: the head's features fused with the camera's
    ``final``, then with the lidar's ``final`` (both aligned). Without a PFB (the LF baseline)
    one module: lidar ``final`` with camera ``final``. ``channels``: a fixed output width; null
    applies ``model.fusion_module.width``. ``grid_stride`` is for late fusion alone (default
    (1, 1) of the crop); with a PFB late fusion works on the finest PFB grid.
    """

    block: PluginRef = PluginRef(name="irb")
    order: Literal["decoders_first", "head_first"] = "decoders_first"
    channels: PositiveInt | None = None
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
    fusion_module: FusionModuleConfig = FusionModuleConfig()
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
