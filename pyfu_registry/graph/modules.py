"""The PyFu modules the resolver assembles around the plugins: fusion module, Pyramid Fusion
Backbone, the fusion network (PFB + head + late fusion + classifier) and the full model."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from ..geometry.resample import pool_mapping, resample_to_crop, sample_camera_features
from ..interfaces import BackboneFeatures
from ..layers import ConvNormAct, InvertedResidual, two_way_aggregate
from ..specs import Crop, Stride


class FusionModule(nn.Module):
    """Paper Fig. 3: bring both inputs onto the crop grid, align the secondary one with an IRB,
    concatenate (primary first) and apply the recipe's fusion block.

    The primary input is range-view features at ``primary_stride`` (cropped and bilinearly
    resampled) or, with ``primary_on_grid``, already on the output grid; the secondary is camera
    features (sampled through the projection mapping) or range-view features (cropped and
    resampled, no transformation). The aligning IRB expands
    4x its *output* channels (the paper does not say; 4x the wider side would give 8192 hidden
    channels at PSPNet's 2048-channel tap, 18.6 M parameters for one PFB level).
    """

    def __init__(self, block: nn.Module, crop: Crop, grid_stride: Stride, grid_index: int, secondary_channels: int,
                 channels: int, primary_stride: Stride, primary_on_grid: bool, secondary_stride: Stride,
                 secondary_is_camera: bool) -> None:
        super().__init__()
        self.crop, self.grid_stride, self.grid_index = crop, tuple(grid_stride), grid_index
        self.primary_stride, self.primary_on_grid = tuple(primary_stride), primary_on_grid
        self.secondary_stride, self.secondary_is_camera = tuple(secondary_stride), secondary_is_camera
        self.align = InvertedResidual(secondary_channels, channels, expand_from="output")
        self.block = block

    def forward(self, primary: torch.Tensor, secondary: torch.Tensor, mapping: torch.Tensor | None) -> torch.Tensor:
        if not self.primary_on_grid:
            primary = resample_to_crop(primary, self.primary_stride, self.crop, self.grid_stride)
        if self.secondary_is_camera:
            assert mapping is not None, "camera fusion needs the projection mapping"
            secondary = sample_camera_features(secondary, mapping)
        else:
            secondary = resample_to_crop(secondary, self.secondary_stride, self.crop, self.grid_stride)
        return self.block(torch.cat([primary, self.align(secondary)], dim=1))


class PyramidFusionBackbone(nn.Module):
    """One fusion module per level, then bottom-up + top-down aggregation, summed, 3x3 conv."""

    def __init__(self, modules: list[FusionModule], channels: int) -> None:
        super().__init__()
        self.fusion_modules = nn.ModuleList(modules)
        self.outputs = nn.ModuleList(ConvNormAct(channels, channels, 3) for _ in modules)

    def forward(self, lidar_taps: tuple[torch.Tensor, ...], camera_taps: tuple[torch.Tensor, ...],
                mappings: list[torch.Tensor]) -> list[torch.Tensor]:
        fused = [m(lidar_taps[k], camera_taps[k], mappings[m.grid_index]) for k, m in enumerate(self.fusion_modules)]
        return two_way_aggregate(fused, fused, self.outputs)


class FusionNetwork(nn.Module):
    """Everything trained in the fusion stage: PFB (optional), head, late fusion, classifier.

    Returns class logits at stride (1, 1) of the overlap crop. ``grids`` are the plan's distinct
    module grids; each module reads its pooled mapping by its ``grid_index``.
    """

    def __init__(self, crop: Crop, grids: tuple[Stride, ...], pfb: PyramidFusionBackbone | None,
                 head: nn.Module | None, late_fusion: list[FusionModule], classifier_channels: int,
                 num_classes: int) -> None:
        super().__init__()
        self.crop, self.grids = crop, tuple(tuple(g) for g in grids)
        self.pfb, self.head = pfb, head
        self.late_fusion = nn.ModuleList(late_fusion)
        self.classifier = nn.Conv2d(classifier_channels, num_classes, 1)

    def pool_mappings(self, mapping: torch.Tensor) -> list[torch.Tensor]:
        """The stride-(1,1) mapping pooled once to every grid the modules use (in ``grids`` order)."""
        return [pool_mapping(mapping, g) for g in self.grids]

    def pyramid_backbone(self, lidar: BackboneFeatures, camera: BackboneFeatures,
                         mappings: list[torch.Tensor]) -> list[torch.Tensor] | None:
        """PFB: the fused multi-scale levels (None without a PFB)."""
        return None if self.pfb is None else self.pfb(lidar.pyramid, camera.pyramid, mappings)

    def pyramid_head(self, levels: list[torch.Tensor] | None, lidar: BackboneFeatures, camera: BackboneFeatures,
                     mappings: list[torch.Tensor]) -> torch.Tensor:
        """PFH: head over the levels, two late-fusion modules (camera final, then lidar final), classifier;
        without a PFB (the LF baseline) one module fuses the lidar decoder's features with the camera's."""
        features = lidar.final if levels is None else self.head(levels)
        for module, secondary in zip(self.late_fusion, (camera.final, lidar.final)):
            features = module(features, secondary, mappings[module.grid_index])
        logits = self.classifier(features)
        return F.interpolate(logits, size=self.crop.size, mode="bilinear", align_corners=False)

    def forward(self, lidar: BackboneFeatures, camera: BackboneFeatures, mapping: torch.Tensor) -> torch.Tensor:
        mappings = self.pool_mappings(mapping)
        return self.pyramid_head(self.pyramid_backbone(lidar, camera, mappings), lidar, camera, mappings)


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
