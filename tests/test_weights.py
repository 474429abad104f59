"""Weight loading from local files: pyfu round trips, torchvision encoder state dicts (key mapping,
stem channel adaptation), reports of missing / unexpected / mismatched keys, refusals."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torchvision
from torch import nn
from torchvision.models import efficientnet as tv_efficientnet

from pyfu_plugins.backbones.efficientps_rv import EfficientPSRangeView
from pyfu_plugins.backbones.pspnet import PSPNet
from pyfu_registry.errors import DataError, PluginError
from pyfu_registry.specs import BackboneInput
from pyfu_registry.weights import load_weights, read_state_dict

LIDAR = BackboneInput(5, 20)
CAMERA = BackboneInput(3, 20)
SMALL = {"width_mult": 0.25, "depth_mult": 0.25, "fpn_channels": 16, "head_channels": 8}


def _lidar(seed: int, **raw) -> nn.Module:
    torch.manual_seed(seed)
    plugin = EfficientPSRangeView()
    return plugin.build(plugin.parse_params({**SMALL, **raw}), LIDAR)


def _torchvision_small_efficientnet(seed: int = 1) -> nn.Module:
    """A torchvision EfficientNet with the small variant's multipliers (same builder, other init)."""
    torch.manual_seed(seed)
    setting, last = tv_efficientnet._efficientnet_conf("efficientnet_b0", width_mult=0.25, depth_mult=0.25)
    return tv_efficientnet.EfficientNet(setting, 0.2, last_channel=last)


def _same(a: nn.Module, b: nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_pyfu_round_trip(tmp_path: Path) -> None:
    source, target = _lidar(0), _lidar(1)
    assert not _same(source, target)
    torch.save(source.state_dict(), tmp_path / "own.pt")
    report = load_weights(target, tmp_path / "own.pt", strict=True)
    assert report.source == "pyfu" and report.complete and _same(source, target)
    assert len(report.loaded) == len(source.state_dict())


def test_pyfu_checkpoint_with_prefix_and_ddp_wrapper(tmp_path: Path) -> None:
    source, target = _lidar(0), _lidar(1)
    whole = {f"module.lidar_backbone.{k}": v for k, v in source.state_dict().items()}
    whole["module.fusion_network.classifier.weight"] = torch.zeros(3, 3, 1, 1)
    torch.save({"format": "pyfu-checkpoint/1", "model": whole, "iteration": 7}, tmp_path / "ckpt.pt")
    report = load_weights(target, tmp_path / "ckpt.pt", prefix="lidar_backbone.", source="pyfu")
    assert report.complete and _same(source, target)
    with pytest.raises(DataError, match="no key starting with"):
        load_weights(target, tmp_path / "ckpt.pt", prefix="camera_backbone.")
    other = _lidar(2)
    report = load_weights(other, tmp_path / "ckpt.pt")  # auto finds the backbone's prefix
    assert report.complete and _same(source, other) and "'lidar_backbone.'" in report.notes[0]


def test_torchvision_efficientnet_into_range_view_encoder(tmp_path: Path) -> None:
    tv = _torchvision_small_efficientnet()
    torch.save(tv.state_dict(), tmp_path / "tv.pt")
    module = _lidar(0)
    report = load_weights(module, tmp_path / "tv.pt")  # auto -> torchvision
    assert report.source == "torchvision"
    assert report.missing == [] and report.unexpected == [] and report.mismatched == []
    # Truncated after stage 6 (= features[5]): stages 7-9 (features[6], [7], the 1x1 conv
    # features[8]) and the classifier are dropped by design, as the paper removes them.
    assert {k.split(".")[0] + "." + k.split(".")[1] for k in report.dropped if k.startswith("features")} == {
        "features.6", "features.7", "features.8"}
    assert any(k.startswith("classifier.") for k in report.dropped)
    assert report.uncovered and all(not k.startswith("encoder.") for k in report.uncovered)
    features = module.encoder.model.features
    assert torch.equal(features[3][0].block[0][0].weight, tv.features[3][0].block[0][0].weight)
    stem, tv_stem = features[0][0].weight, tv.features[0][0].weight
    assert stem.shape[1] == 5 and tv_stem.shape[1] == 3
    assert torch.equal(stem[:, :3], tv_stem)
    mean = tv_stem.mean(dim=1)
    assert torch.allclose(stem[:, 3], mean) and torch.allclose(stem[:, 4], mean)
    assert any("stem adapted from 3 to 5" in n for n in report.notes)
    assert "stem adapted" in str(report)


def test_full_size_b1_state_dict_maps_onto_efficientps_rv(tmp_path: Path) -> None:
    torch.save(torchvision.models.efficientnet_b1(weights=None).state_dict(), tmp_path / "b1.pt")
    plugin = EfficientPSRangeView()
    module = plugin.build(plugin.parse_params({}), LIDAR)
    report = load_weights(module, tmp_path / "b1.pt", source="torchvision", strict=True)
    assert report.complete and len(report.notes) == 1
    assert len(report.loaded) == len(module.encoder.state_dict())


def test_torchvision_resnet_into_pspnet_and_group_norm(tmp_path: Path) -> None:
    torch.manual_seed(3)
    tv = torchvision.models.resnet18(weights=None)
    torch.save(tv.state_dict(), tmp_path / "r18.pt")
    plugin = PSPNet()
    # a torchvision ResNet fits the 7x7 stem (the default deep-base stem fits PSPNet's own checkpoints)
    module = plugin.build(plugin.parse_params({"depth": 18, "ppm_channels": 16, "deep_stem": False}), CAMERA)
    report = load_weights(module, tmp_path / "r18.pt")
    assert report.source == "torchvision" and report.complete
    assert sorted(report.dropped) == ["fc.bias", "fc.weight"]
    assert torch.equal(module.encoder.model.layer4[1].conv2.weight, tv.layer4[1].conv2.weight)
    grouped = plugin.build(plugin.parse_params({"depth": 18, "ppm_channels": 16, "norm": "group", "deep_stem": False}),
                           CAMERA)
    report = load_weights(grouped, tmp_path / "r18.pt", source="torchvision")
    # GroupNorm takes BN's affine weights; BN running statistics have no place.
    assert report.missing == [] and report.mismatched == []
    assert report.unexpected and all(k.rsplit(".", 1)[1] in ("running_mean", "running_var", "num_batches_tracked")
                                     for k in report.unexpected)
    assert torch.equal(grouped.encoder.model.bn1.weight, tv.bn1.weight)


def test_shape_mismatch_reported_not_loaded_and_strict_refuses(tmp_path: Path) -> None:
    wide = _lidar(0, head_channels=12)
    torch.save(wide.state_dict(), tmp_path / "wide.pt")
    target = _lidar(1)
    before = {k: v.clone() for k, v in target.state_dict().items()}
    with pytest.raises(PluginError, match="do not fit"):
        load_weights(target, tmp_path / "wide.pt", strict=True)
    assert all(torch.equal(before[k], v) for k, v in target.state_dict().items())  # untouched
    report = load_weights(target, tmp_path / "wide.pt")
    assert report.mismatched and not report.complete
    key, file_shape, module_shape = report.mismatched[0]
    assert file_shape != module_shape
    assert torch.equal(target.state_dict()[key], before[key])
    assert torch.equal(target.state_dict()["encoder.model.features.1.0.block.0.0.weight"],
                       wide.state_dict()["encoder.model.features.1.0.block.0.0.weight"])
    assert "shape mismatch" in str(report)


def test_unexpected_and_missing_keys(tmp_path: Path) -> None:
    source = _lidar(0)
    state = source.state_dict()
    state.pop("classifier.weight")
    state["no.such.key"] = torch.zeros(1)
    torch.save(state, tmp_path / "partial.pt")
    report = load_weights(_lidar(1), tmp_path / "partial.pt", source="pyfu")
    assert report.missing == ["classifier.weight"] and report.unexpected == ["no.such.key"]


def test_refusals(tmp_path: Path) -> None:
    module = _lidar(0)
    with pytest.raises(PluginError, match="local file"):
        load_weights(module, "https://example.org/b1.pth")
    with pytest.raises(DataError, match="does not exist"):
        load_weights(module, tmp_path / "absent.pt")
    torch.save({"epoch": 3}, tmp_path / "nostate.pt")
    with pytest.raises(DataError, match="no state dict"):
        read_state_dict(tmp_path / "nostate.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a torch file")
    with pytest.raises(DataError, match="cannot be read safely"):
        load_weights(module, tmp_path / "garbage.pt")
    torch.save({"w": torch.zeros(1), "obj": nn.ReLU()}, tmp_path / "pickled.pt")  # not weights_only-safe
    with pytest.raises(DataError, match="cannot be read safely"):
        load_weights(module, tmp_path / "pickled.pt")
    with pytest.raises(PluginError, match="unknown weights source"):
        load_weights(module, tmp_path / "nostate.pt", source="timm")  # type: ignore[arg-type]


def test_torchvision_source_needs_one_encoder(tmp_path: Path) -> None:
    torch.save(_torchvision_small_efficientnet().state_dict(), tmp_path / "tv.pt")
    both = nn.ModuleDict({"a": _lidar(0), "b": _lidar(1)})
    with pytest.raises(PluginError, match="exactly one torchvision encoder"):
        load_weights(both, tmp_path / "tv.pt", source="torchvision")
    report = load_weights(both["a"], tmp_path / "tv.pt", source="torchvision")
    assert report.complete
