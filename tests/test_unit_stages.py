"""What each training stage binds, feeds and compares with, on stand-in modules that record their
calls: which module the trainable part holds, which tensors reach it, logits brought to the input
size, and the refusals of a model that lacks a stage's modules."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from pyfu_registry.errors import PyfuError
from pyfu_registry.specs import Crop
from pyfu_registry.train.config import StageConfig
from pyfu_registry.train.stages import BackbonePart, FusionPart, build_stage


class HalfLogits(nn.Module):
    """A backbone whose logits come at half the input size (as a strided backbone's do)."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[torch.Tensor] = []

    def forward(self, image):
        self.seen.append(image)
        return SimpleNamespace(logits=image[:, :2, ::2, ::2] * 3 + 1, image=image)


class Records(nn.Module):
    """A fusion network that returns what it was given."""

    def forward(self, *args):
        return args


class Model(nn.Module):
    def __init__(self, camera: bool = True, fusion: bool = True) -> None:
        super().__init__()
        self.lidar_backbone = HalfLogits()
        if camera:
            self.camera_backbone = HalfLogits()
        if fusion:
            self.fusion_network = Records()
        self.crop = Crop(top=1, left=2, height=3, width=4)


def config(name: str, **fields) -> StageConfig:
    return StageConfig(name=name, iterations=1, **fields)


def test_a_backbone_part_brings_its_logits_to_the_input_size_bilinearly() -> None:
    image = torch.arange(2 * 3 * 6 * 8, dtype=torch.float32).reshape(2, 3, 6, 8)
    backbone = HalfLogits()
    out = BackbonePart(backbone)(image)
    half = image[:, :2, ::2, ::2] * 3 + 1
    assert torch.equal(out, F.interpolate(half, size=(6, 8), mode="bilinear", align_corners=False))
    assert backbone.seen[0] is image
    assert not torch.equal(out, F.interpolate(half, size=(6, 8), mode="bilinear", align_corners=True))


def test_logits_already_at_the_input_size_are_passed_through_untouched() -> None:
    class Full(nn.Module):
        def forward(self, image):
            return SimpleNamespace(logits=image[:, :1])

    image = torch.randn(1, 2, 3, 5)
    out = BackbonePart(Full())(image)
    assert out.data_ptr() == image.data_ptr() and out.shape == (1, 1, 3, 5)


def test_the_lidar_and_camera_stages_train_their_own_backbone_of_the_model() -> None:
    model = Model()
    lidar = build_stage(config("lidar"), model)
    assert lidar.model is model and lidar.part.backbone is model.lidar_backbone and lidar.trainable == ("lidar_backbone",)
    camera = build_stage(config("camera"), model)
    assert camera.model is model and camera.part.backbone is model.camera_backbone
    assert camera.trainable == ("camera_backbone",) and camera.purpose == "camera" and camera.crop == model.crop


def test_the_fusion_stage_feeds_frozen_features_and_the_mapping_to_the_fusion_network() -> None:
    model = Model()
    batch = {"range_image": torch.randn(2, 3, 4, 6), "camera_image": torch.randn(2, 3, 8, 10),
             "mapping": torch.zeros(2, 3, 4, 2), "range_labels": torch.arange(2 * 4 * 6).reshape(2, 4, 6)}
    fusion = build_stage(config("fusion"), model)
    assert fusion.model is model and fusion.part.fusion_network is model.fusion_network
    assert fusion.part.camera_backbone is None and fusion.trainable == ("fusion_network",)
    lidar, camera, mapping = fusion.frozen_inputs(batch)
    assert lidar.image is batch["range_image"] and camera.image is batch["camera_image"] and mapping is batch["mapping"]
    assert not lidar.logits.requires_grad
    given = fusion.part(lidar, camera, mapping)
    assert given[0] is lidar and given[1] is camera and given[2] is mapping
    assert torch.equal(fusion.target(batch), batch["range_labels"][:, 1:4, 2:6])


def test_a_trainable_camera_runs_inside_the_fusion_part() -> None:
    model = Model()
    stage = build_stage(config("fusion", train_camera=True), model)
    assert stage.part.camera_backbone is model.camera_backbone and stage.find_unused_parameters
    image = torch.randn(1, 3, 4, 4)
    lidar, camera, mapping = stage.frozen_inputs({"range_image": image, "camera_image": image, "mapping": image})
    assert camera is image  # raw: the part runs the camera backbone
    given = stage.part(lidar, camera, mapping)
    assert given[1].image is image and given[0] is lidar and given[2] is mapping


def test_a_fusion_part_without_a_camera_backbone_passes_the_camera_features_on() -> None:
    network = Records()
    part = FusionPart(network)
    assert part.fusion_network is network
    features = object()
    assert part("lidar", features, "mapping") == ("lidar", features, "mapping")


@pytest.mark.parametrize("camera, fusion, stage, message", [
    (False, True, "camera", "stage 'camera' needs model.camera_backbone, which this recipe does not have"),
    (False, False, "fusion", "stage 'fusion' needs a camera backbone and a fusion network (model.camera_backbone "
                             "and model.fusion / model.late_fusion); this recipe is lidar-only"),
    (True, False, "fusion", "stage 'fusion' needs a camera backbone and a fusion network"),
    (False, True, "fusion", "stage 'fusion' needs a camera backbone and a fusion network"),
])
def test_a_model_without_a_stages_modules_is_refused(camera, fusion, stage, message) -> None:
    with pytest.raises(PyfuError) as refused:
        build_stage(config(stage), Model(camera=camera, fusion=fusion))
    assert str(refused.value).startswith(message)
