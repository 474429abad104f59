"""The PyFu modules the resolver assembles around the plugins: fusion module, Pyramid Fusion
Backbone, the fusion network (PFB + head + late fusion + classifier) and the full model."""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch
from torch import nn

from ..geometry.resample import (ResampleMode, pool_mapping, resample_to_crop, resample_to_size,
                                 sample_camera_features)
from ..interfaces import BackboneFeatures
from ..layers import ConvNormAct, TwoWayFPN, two_way_aggregate
from ..specs import Crop, Stride, output_size


class FusionModule(nn.Module):
    """Paper Fig. 3: bring both inputs onto the output grid of the crop, align the secondary one
    with an IRB (where it has one), concatenate (primary first) and apply the recipe's block.

    A range-view input at ``primary_stride`` / ``secondary_stride`` is cropped and bilinearly
    resampled; camera features are sampled through the projection mapping (``sampling``:
    ``bilinear`` at the grid's pooled mapping, or ``nearest``: the containing camera cell at the
    full-resolution crop, aligned there, then nearest-resized to the grid, as the authors do);
    an input ``on_grid`` is used as it is. ``align`` is ``None`` where the secondary has no IRB.
    """

    def __init__(self, block: nn.Module, align: nn.Module | None, crop: Crop, grid_stride: Stride, grid_index: int,
                 primary_stride: Stride | None, secondary_stride: Stride | None, secondary_is_camera: bool,
                 camera_hw: tuple[int, int], sampling: ResampleMode = "bilinear") -> None:
        super().__init__()
        self.crop, self.grid_stride, self.grid_index = crop, tuple(grid_stride), grid_index
        self.primary_stride = None if primary_stride is None else tuple(primary_stride)
        self.secondary_stride = None if secondary_stride is None else tuple(secondary_stride)
        self.secondary_is_camera, self.camera_hw, self.sampling = secondary_is_camera, tuple(camera_hw), sampling
        self.align = align
        self.block = block

    def _aligned(self, x: torch.Tensor) -> torch.Tensor:
        return x if self.align is None else self.align(x)

    def _camera(self, features: torch.Tensor, mapping: torch.Tensor, full_mapping: torch.Tensor) -> torch.Tensor:
        assert self.secondary_stride is not None
        if self.sampling == "bilinear":
            return self._aligned(sample_camera_features(features, mapping, self.secondary_stride, self.camera_hw))
        full = self._aligned(sample_camera_features(features, full_mapping, self.secondary_stride, self.camera_hw,
                                                    "nearest"))
        return resample_to_size(full, output_size(self.crop.size, self.grid_stride), "nearest")

    def forward(self, primary: torch.Tensor, secondary: torch.Tensor, mapping: torch.Tensor | None,
                full_mapping: torch.Tensor | None = None) -> torch.Tensor:
        if self.primary_stride is not None:
            primary = resample_to_crop(primary, self.primary_stride, self.crop, self.grid_stride)
        if self.secondary_is_camera:
            assert mapping is not None, "camera fusion needs the projection mapping"
            secondary = self._camera(secondary, mapping, mapping if full_mapping is None else full_mapping)
        else:
            if self.secondary_stride is not None:
                secondary = resample_to_crop(secondary, self.secondary_stride, self.crop, self.grid_stride)
            secondary = self._aligned(secondary)
        return self.block(torch.cat([primary, secondary], dim=1))


class PyramidFusionBackbone(nn.Module):
    """One fusion module per level, then the two-way FPN over the fused levels (``neck``)."""

    def __init__(self, modules: list[FusionModule], neck: TwoWayFPN | TwoWayAggregation) -> None:
        super().__init__()
        self.fusion_modules = nn.ModuleList(modules)
        self.neck = neck

    def forward(self, lidar_taps: tuple[torch.Tensor, ...], camera_taps: tuple[torch.Tensor, ...],
                mappings: list[torch.Tensor], full_mapping: torch.Tensor | None = None) -> list[torch.Tensor]:
        fused = [m(lidar_taps[k], camera_taps[k], mappings[m.grid_index], full_mapping)
                 for k, m in enumerate(self.fusion_modules)]
        return self.neck(fused)


class TwoWayAggregation(nn.Module):
    """The two-way FPN without laterals: the fused levels (one width) enter both paths as they are."""

    def __init__(self, channels: int, levels: int, resample: ResampleMode = "bilinear") -> None:
        super().__init__()
        self.resample = resample
        self.outputs = nn.ModuleList(ConvNormAct(channels, channels, 3) for _ in range(levels))

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        return two_way_aggregate(features, features, self.outputs, self.resample)


#: Where each late-fusion module's inputs come from, by the plan's source names.
LateSource = Literal["lidar_backbone.final", "camera_backbone.final", "head", "previous"]


class FusionNetwork(nn.Module):
    """Everything trained in the fusion stage: PFB (optional), head, late fusion, classifier.

    Returns class logits on the overlap crop (upsampled from the classifier's grid when that is
    coarser than (1, 1)). ``grids`` are the plan's distinct module grids; each module reads its
    pooled mapping by its ``grid_index``. ``late_sources`` says, per late-fusion module, which
    tensors it fuses (primary, secondary).
    """

    def __init__(self, crop: Crop, grids: tuple[Stride, ...], pfb: PyramidFusionBackbone | None,
                 head: nn.Module | None, late_fusion: list[FusionModule],
                 late_sources: list[tuple[LateSource, LateSource]], classifier_channels: int,
                 num_classes: int) -> None:
        super().__init__()
        self.crop, self.grids = crop, tuple(tuple(g) for g in grids)
        self.pfb, self.head = pfb, head
        self.late_fusion = nn.ModuleList(late_fusion)
        self.late_sources = [tuple(pair) for pair in late_sources]
        self.classifier = nn.Conv2d(classifier_channels, num_classes, 1)

    def pool_mappings(self, mapping: torch.Tensor) -> list[torch.Tensor]:
        """The stride-(1,1) mapping pooled once to every grid the modules use (in ``grids`` order)."""
        return [pool_mapping(mapping, g) for g in self.grids]

    def pyramid_backbone(self, lidar: BackboneFeatures, camera: BackboneFeatures,
                         mappings: list[torch.Tensor], mapping: torch.Tensor | None = None) -> list[torch.Tensor] | None:
        """PFB: the fused multi-scale levels (None without a PFB)."""
        return None if self.pfb is None else self.pfb(lidar.pyramid, camera.pyramid, mappings, mapping)

    def pyramid_head(self, levels: list[torch.Tensor] | None, lidar: BackboneFeatures, camera: BackboneFeatures,
                     mappings: list[torch.Tensor], mapping: torch.Tensor | None = None) -> torch.Tensor:
        """PFH: head over the levels, the late-fusion modules in the plan's order, classifier; without a
        PFB (the LF baseline) one module fuses the lidar decoder's features with the camera's."""
        sources: dict[str, torch.Tensor | None] = {
            "lidar_backbone.final": lidar.final, "camera_backbone.final": camera.final,
            "head": None if levels is None else self.head(levels)}
        features = sources["head"]
        for module, (primary, secondary) in zip(self.late_fusion, self.late_sources):
            first = features if primary == "previous" else sources[primary]
            features = module(first, sources[secondary], mappings[module.grid_index], mapping)
        assert features is not None
        logits = self.classifier(features)
        return resample_to_size(logits, self.crop.size)

    def forward(self, lidar: BackboneFeatures, camera: BackboneFeatures, mapping: torch.Tensor) -> torch.Tensor:
        mappings = self.pool_mappings(mapping)
        return self.pyramid_head(self.pyramid_backbone(lidar, camera, mappings, mapping), lidar, camera, mappings,
                                 mapping)


class PyFuOutput(NamedTuple):
    """Model outputs: fused logits on the crop (None without camera or fusion), the lidar
    backbone's own logits on the full range view, the camera backbone's own logits."""

    logits: torch.Tensor | None
    lidar_logits: torch.Tensor
    camera_logits: torch.Tensor | None


class PyFuModel(nn.Module):
    """Lidar backbone, camera backbone and fusion network; runs with the camera missing."""

    def __init__(self, lidar_backbone: nn.Module, camera_backbone: nn.Module | None,
                 fusion_network: FusionNetwork | None, crop: Crop, variant: str) -> None:
        super().__init__()
        self.lidar_backbone = lidar_backbone
        self.camera_backbone = camera_backbone
        self.fusion_network = fusion_network
        self.crop = crop
        self.variant = variant

    def forward(self, range_image: torch.Tensor, camera_image: torch.Tensor | None = None,
                mapping: torch.Tensor | None = None) -> PyFuOutput:
        lidar = self.lidar_backbone(range_image)
        if camera_image is None or self.camera_backbone is None:
            return PyFuOutput(None, lidar.logits, None)
        camera = self.camera_backbone(camera_image)
        logits = None
        if self.fusion_network is not None and mapping is not None:
            logits = self.fusion_network(lidar, camera, mapping)
        return PyFuOutput(logits, lidar.logits, camera.logits)
