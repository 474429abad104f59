"""The plugin kinds and their contracts: four model kinds and the training ``logger``.

A plugin is a class with a static side (``output_spec``: pure, cheap, no tensors) and a
runtime side (``build``: an ``nn.Module`` whose forward returns exactly what the static
side promised). Parameters are a pydantic model that rejects unknown keys. The resolver
validates recipes with the static side only; the conformance kit checks the promise.

Contracts, per kind (shapes are ``B x C x H x W``; strides relative to the module input,
sizes by the ceil rule of :mod:`pyfu_registry.specs`):

* ``lidar_backbone``: input range image ``B x 5 x H x W`` (range, x, y, z, remission,
  normalised). Forward returns :class:`BackboneFeatures`.
* ``camera_backbone``: input image ``B x 3 x H x W`` (ImageNet-normalised RGB). Forward
  returns :class:`BackboneFeatures`.
* ``fusion_block``: input ``B x in x h x w`` on a range-view grid; forward returns
  ``B x out x h x w`` (same resolution).
* ``head``: input a list of fused pyramid tensors (fine to coarse) on the overlap crop;
  forward returns one tensor with the spec's channels at the finest level's resolution.
* ``logger``: no tensors. ``start(params, run)`` gets the stage's parameters and recipe and
  returns a :class:`LoggerSession` that takes scalar metrics per step, the artefacts at the
  end, and is closed last (:mod:`pyfu_registry.train.loggers` calls it on rank 0 only).

Every model kind, beyond shapes: outputs in the input's dtype (under autocast, the autocast dtype
or float32), finite for a finite input, and the inputs left unmodified
(:mod:`pyfu_registry.contracts`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Generic, NamedTuple, TypeVar, get_args

import torch
from pydantic import BaseModel, ConfigDict
from torch import nn

from .kinds import KINDS, MODEL_KINDS
from .specs import BackboneInput, BackboneSpec, FeatureSpec, FusionBlockInput, HeadInput, HeadSpec

#: Version of the plugin API this core implements; plugins declare the one they target.
#: Version 1: an entry point of ``pyfu.plugins`` names a module implementing the
#: ``pyfu_plugins`` hook or one plugin class (``pkg.module:Class``).
PLUGIN_API_VERSION = 1
#: The entry-point forms a plugin of :data:`PLUGIN_API_VERSION` may use.
ENTRY_POINT_FORMS = ("module with the pyfu_plugins hook", "plugin class (pkg.module:Class)")


class PluginParams(BaseModel):
    """Base of every plugin's parameter model: unknown keys are an error, values are checked."""

    model_config = ConfigDict(extra="forbid", frozen=True)


P = TypeVar("P", bound=PluginParams)


class BackboneFeatures(NamedTuple):
    """Backbone forward result: encoder taps (fine to coarse), decoder features, own logits."""

    pyramid: tuple[torch.Tensor, ...]
    final: torch.Tensor
    logits: torch.Tensor


class Plugin(ABC, Generic[P]):
    """Common metadata of all plugin kinds.

    Subclasses set ``name`` and ``summary``, and name their parameter model once, as the
    generic argument (``class Mine(LidarBackbone[MyParams])``) or as ``Params = MyParams``;
    ``kind`` comes from the kind base.
    Instances are stateless: the registry creates one per class.
    """

    kind: ClassVar[str]
    name: ClassVar[str]
    summary: ClassVar[str] = ""
    Params: ClassVar[type[PluginParams]] = PluginParams
    api_version: ClassVar[int] = PLUGIN_API_VERSION
    #: Small parameters for the conformance suite (narrow widths for big backbones).
    conformance_params: ClassVar[dict[str, Any]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """``Params`` stated once: taken from the generic argument (``LidarBackbone[MyParams]``)
        when the class does not set it itself; ``Params = MyParams`` keeps working."""
        super().__init_subclass__(**kwargs)
        if "Params" in cls.__dict__:
            return
        for base in getattr(cls, "__orig_bases__", ()):
            args = [a for a in get_args(base) if isinstance(a, type) and issubclass(a, PluginParams)]
            if args:
                cls.Params = args[0]
                return

    def parse_params(self, raw: dict | PluginParams | None) -> P:
        """Validate raw recipe parameters into this plugin's ``Params`` (raises pydantic errors)."""
        if isinstance(raw, self.Params):
            return raw  # type: ignore[return-value]
        return self.Params.model_validate(raw or {})  # type: ignore[return-value]


class BackbonePlugin(Plugin[P]):
    """A backbone: image in, pyramid taps + decoder features + own logits out."""

    @abstractmethod
    def output_spec(self, params: P, input_spec: BackboneInput) -> BackboneSpec:
        """Channels and strides of every output for this input; no tensors."""

    @abstractmethod
    def build(self, params: P, input_spec: BackboneInput) -> nn.Module:
        """The module; ``forward(x) -> BackboneFeatures`` matching ``output_spec``."""


class LidarBackbone(BackbonePlugin[P]):
    """Lidar backbone on the 5-channel range image (range, x, y, z, remission)."""

    kind: ClassVar[str] = "lidar_backbone"


class CameraBackbone(BackbonePlugin[P]):
    """Camera backbone on the RGB image."""

    kind: ClassVar[str] = "camera_backbone"


class FusionBlock(Plugin[P]):
    """Learned fusion after concatenation: ``in`` channels to ``out``, same resolution."""

    kind: ClassVar[str] = "fusion_block"

    def output_spec(self, params: P, input_spec: FusionBlockInput) -> FeatureSpec:
        """A fusion block keeps the grid and emits ``out_channels`` (override only to refuse)."""
        return input_spec.expected_output()

    @abstractmethod
    def build(self, params: P, input_spec: FusionBlockInput) -> nn.Module:
        """The module; ``forward(x: B x in x h x w) -> B x out x h x w``."""


class Head(Plugin[P]):
    """Semantic aggregation of the fused pyramid into one feature map at the finest level."""

    kind: ClassVar[str] = "head"

    @abstractmethod
    def output_spec(self, params: P, input_spec: HeadInput) -> HeadSpec:
        """Feature channels at the finest stride, and whether late fusion is requested."""

    @abstractmethod
    def build(self, params: P, input_spec: HeadInput) -> nn.Module:
        """The module; ``forward(pyramid: list[Tensor]) -> Tensor`` matching ``output_spec``."""


@dataclass(frozen=True)
class LogRun:
    """What a logger is told when a stage run starts: where, which stage, its parameters and recipe.

    ``params`` are the recipe's values as dotted paths (``train.stages.0.optimizer.lr``) with
    scalar values; ``run_dir`` is the run's output folder, ``stage_dir`` the stage's own.
    """

    recipe_name: str
    stage: str
    run_dir: Path
    stage_dir: Path
    fingerprint: str
    start_iteration: int
    max_iterations: int
    world_size: int
    params: Mapping[str, str | int | float | bool | None] = field(default_factory=dict)
    recipe_yaml: str = ""


@dataclass(frozen=True)
class LogArtefacts:
    """What a finished stage leaves: files to keep (curves, metrics log) and the final checkpoint."""

    files: tuple[Path, ...]
    checkpoint: Path
    summary: Mapping[str, float] = field(default_factory=dict)


class LoggerSession(ABC):
    """One stage run's connection to a logging back end (an MLflow run, a TensorBoard writer)."""

    @abstractmethod
    def log_metrics(self, step: int, metrics: Mapping[str, float]) -> None:
        """Scalar metrics at iteration ``step`` (``train/loss``, ``train/lr``, ``valid/miou``, ...)."""

    @abstractmethod
    def log_artefacts(self, artefacts: LogArtefacts) -> None:
        """Once, when the stage completed: its curves, metrics log and final checkpoint path."""

    @abstractmethod
    def close(self) -> None:
        """Always, last (also when the stage stopped early or failed); flush and release."""


class Logger(Plugin[P]):
    """A training logger: gets each stage run's parameters, metrics and artefacts on rank 0."""

    kind: ClassVar[str] = "logger"

    @abstractmethod
    def start(self, params: P, run: LogRun) -> LoggerSession:
        """Open a session for one stage run and record its parameters and recipe."""


KIND_BASES: dict[str, type[Plugin]] = {
    "lidar_backbone": LidarBackbone,
    "camera_backbone": CameraBackbone,
    "fusion_block": FusionBlock,
    "head": Head,
    "logger": Logger,
}
