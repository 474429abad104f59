"""Which tensor reaches which module: dependency tests of the assembled PyFu graph.

Shapes cannot show wiring: swapping two inputs of a concatenation, dropping the two-way
aggregation or exchanging the late-fusion inputs keeps every shape. These tests perturb one
backbone output at a time and follow gradients from the fused logits back to every backbone
output, with hooks on each fusion module, its block and the neck. The expectations are written
from docs/architecture.md ("The paper models", "The authors' network, point by point") and
docs/plugins.md (the fusion block's input layout), one row per variant — not from the code.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from train_fixtures import tiny_recipe_data, write_recipe

from pyfu_registry import build_model, load_recipe, validate_recipe

LIDAR_TAPS = tuple(f"lidar_backbone.pyramid[{k}]" for k in range(3))
CAMERA_TAPS = tuple(f"camera_backbone.pyramid[{k}]" for k in range(3))
FINALS = ("lidar_backbone.final", "camera_backbone.final")
PYRAMID = LIDAR_TAPS + CAMERA_TAPS

DECODERS_FIRST = [("lidar_backbone.final", "camera_backbone.final"), ("previous", "head")]
HEAD_FIRST = [("head", "camera_backbone.final"), ("previous", "lidar_backbone.final")]


def _levels(block: dict) -> list[dict]:
    return [{"grid_stride": g, "block": block} for g in ([1, 1], [2, 8], [4, 16])]


BRB = {"name": "brb_bb"}
IRB1, IRB2 = {"name": "irb"}, {"name": "irb", "params": {"repeats": 2}}
PFB_ONLY = {"head": {"name": "lidar_semantic", "params": {"channels": 8}}, "late_fusion": None}

#: variant -> (model section changes, backbone outputs that reach the fused logits, late-fusion
#: inputs (primary, secondary) in module order). From docs/architecture.md: the LF baseline is one
#: module (lidar final + camera final); PFB-only rows classify the head's output of the fused
#: pyramid; PFB + PFH adds the late-fusion modules in ``late_fusion.order``.
ROWS: dict[str, tuple[dict, set[str] | None, list[tuple[str, str]]]] = {
    "lidar only": ({"camera_backbone": None, "fusion": None, "head": None}, None, []),
    "LF": ({"fusion": None, "head": None, "late_fusion": {"block": BRB}}, set(FINALS), DECODERS_FIRST[:1]),
    "PFB 1xIRB": ({**PFB_ONLY, "fusion": {"neck": {"channels": 8}, "levels": _levels(IRB1)}}, set(PYRAMID), []),
    "PFB 2xIRB": ({**PFB_ONLY, "fusion": {"neck": {"channels": 8}, "levels": _levels(IRB2)}}, set(PYRAMID), []),
    "PFB BRB+BB": ({**PFB_ONLY, "fusion": {"neck": {"channels": 8}, "levels": _levels(BRB)}}, set(PYRAMID), []),
    "PFB+PFH BRB+BB": ({"fusion": {"neck": {"channels": 8}, "levels": _levels(BRB)}, "late_fusion": {"block": BRB}},
                       set(PYRAMID + FINALS), DECODERS_FIRST),
    "PFB+PFH 2xIRB": ({"fusion": {"neck": {"channels": 8}, "levels": _levels(IRB2)}, "late_fusion": {"block": IRB2}},
                      set(PYRAMID + FINALS), DECODERS_FIRST),
    "PFB+PFH head first": ({"late_fusion": {"block": BRB, "order": "head_first"}}, set(PYRAMID + FINALS),
                           HEAD_FIRST),
    "PFB+PFH nearest sampling": ({"fusion_module": {"sampling": "nearest"}}, set(PYRAMID + FINALS),
                                 DECODERS_FIRST),
    "PFB+PFH no laterals": ({"fusion": {"channels": 8, "neck": {"channels": None, "laterals": False},
                                        "levels": _levels(BRB)}}, set(PYRAMID + FINALS), DECODERS_FIRST),
}


def _recipe(tmp: Path, name: str, changes: dict):
    data = tiny_recipe_data(tmp / "data", tmp / "runs")
    data["model"].update(changes)
    if data["model"].get("camera_backbone", True) is None:
        data["train"]["stages"] = data["train"]["stages"][:1]  # the lidar stage alone
    return load_recipe(write_recipe(tmp / f"{name.replace(' ', '_').replace('+', '')}.yaml", data))


def _inputs(recipe, valid: float = 0.8) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    data = recipe.data
    crop = data.overlap.crop()
    g = torch.Generator().manual_seed(1)
    rng = torch.randn(1, 5, data.range_image.height, data.range_image.width, generator=g)
    cam = torch.randn(1, 3, data.camera_image.height, data.camera_image.width, generator=g)
    uv = torch.rand(1, 2, crop.height, crop.width, generator=g) * 1.8 - 0.9
    present = (torch.rand(1, 1, crop.height, crop.width, generator=g) < valid).float()
    return rng, cam, torch.cat([uv * present, present], dim=1)


class Wired:
    """A variant's model with its backbone outputs as leaf tensors, run through the fusion network."""

    def __init__(self, tmp: Path, name: str) -> None:
        changes, self.reaches, self.late_sources = ROWS[name]
        self.recipe = _recipe(tmp, name, changes)
        self.plan = validate_recipe(self.recipe)
        torch.manual_seed(0)
        self.model = build_model(self.recipe).eval()
        self.range_image, self.camera_image, self.mapping = _inputs(self.recipe)
        with torch.no_grad():
            lidar = self.model.lidar_backbone(self.range_image)
            camera = self.model.camera_backbone(self.camera_image) if self.model.camera_backbone else None
        self.base = {f"lidar_backbone.pyramid[{k}]": t for k, t in enumerate(lidar.pyramid)}
        self.base["lidar_backbone.final"] = lidar.final
        if camera is not None:
            self.base.update({f"camera_backbone.pyramid[{k}]": t for k, t in enumerate(camera.pyramid)})
            self.base["camera_backbone.final"] = camera.final
        self.lidar_logits, self.camera_logits = lidar.logits, camera.logits if camera else None

    def features(self, values: dict[str, torch.Tensor]):
        from pyfu_registry.interfaces import BackboneFeatures

        def side(prefix: str, logits):
            return BackboneFeatures(tuple(values[f"{prefix}.pyramid[{k}]"] for k in range(3)),
                                    values[f"{prefix}.final"], logits)

        return side("lidar_backbone", self.lidar_logits), side("camera_backbone", self.camera_logits)

    def run(self, values: dict[str, torch.Tensor] | None = None, mapping: torch.Tensor | None = None):
        lidar, camera = self.features(values or self.base)
        return self.model.fusion_network(lidar, camera, self.mapping if mapping is None else mapping)

    def perturbed(self, source: str) -> dict[str, torch.Tensor]:
        values = dict(self.base)
        noise = torch.randn(values[source].shape, generator=torch.Generator().manual_seed(7))
        values[source] = values[source] + noise
        return values

    def record(self, values: dict[str, torch.Tensor] | None = None) -> dict[str, object]:
        """Every fusion module's block input and output, the neck's outputs, the head's output."""
        seen: dict[str, object] = {}
        network = self.model.fusion_network
        modules = [(m.name, network.pfb.fusion_modules[k]) for k, m in enumerate(self.plan.levels)] if network.pfb \
            else []
        modules += [(m.name, network.late_fusion[k]) for k, m in enumerate(self.plan.late)]
        hooks = []
        for name, module in modules:
            hooks.append(module.block.register_forward_pre_hook(
                lambda _m, args, name=name: seen.__setitem__(f"{name}.block_input", args[0].detach().clone())))
            hooks.append(module.register_forward_pre_hook(
                lambda _m, args, name=name: seen.__setitem__(f"{name}.args", args[:2])))
            hooks.append(module.register_forward_hook(
                lambda _m, _a, out, name=name: seen.__setitem__(f"{name}.out", out)))
        if network.pfb is not None:
            hooks.append(network.pfb.neck.register_forward_hook(
                lambda _m, _a, out: seen.__setitem__("neck", [o.detach().clone() for o in out])))
        if network.head is not None:
            hooks.append(network.head.register_forward_hook(lambda _m, _a, out: seen.__setitem__("head", out)))
        try:
            with torch.no_grad():
                seen["logits"] = self.run(values)
        finally:
            for hook in hooks:
                hook.remove()
        return seen


def _deps(plan, source: str, previous: set[str]) -> set[str]:
    """Backbone outputs a module input depends on, by the documented rules: a backbone output is
    itself; the head reads the whole fused pyramid; ``previous`` is the module before."""
    if source == "head":
        return set(PYRAMID)
    if source == "previous":
        return previous
    return {source}


@pytest.fixture(scope="module")
def tmp(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("wiring")


@pytest.mark.parametrize("name", sorted(ROWS))
def test_what_reaches_the_fused_logits(tmp: Path, name: str) -> None:
    """Gradients from the fused logits reach exactly the backbone outputs the variant fuses."""
    wired = Wired(tmp, name)
    if wired.reaches is None:  # lidar only: no fusion network, the lidar backbone's own logits
        assert wired.model.fusion_network is None
        out = wired.model(wired.range_image, wired.camera_image, wired.mapping)
        assert out.logits is None and out.camera_logits is None
        return
    leaves = {k: v.clone().requires_grad_(True) for k, v in wired.base.items()}
    logits = wired.run(leaves)
    weights = torch.randn(logits.shape, generator=torch.Generator().manual_seed(3))
    grads = torch.autograd.grad((logits * weights).sum(), list(leaves.values()), allow_unused=True)
    reached = {k for k, g in zip(leaves, grads) if g is not None and g.abs().sum() > 0}
    assert reached == wired.reaches
    # without the camera image the model falls back to the lidar backbone's logits alone
    out = wired.model(wired.range_image)
    assert out.logits is None and torch.equal(out.lidar_logits, wired.model.lidar_backbone(wired.range_image).logits)


@pytest.mark.parametrize("name", sorted(n for n, row in ROWS.items() if row[1] is not None))
def test_camera_features_reach_the_logits_only_through_the_mapping(tmp: Path, name: str) -> None:
    """With no crop pixel mapped into the image, no camera output changes the fused logits."""
    wired = Wired(tmp, name)
    empty = torch.zeros_like(wired.mapping)
    reference = wired.run(mapping=empty)
    for source in (s for s in wired.base if s.startswith("camera_backbone")):
        lidar, camera = wired.features(wired.perturbed(source))
        with torch.no_grad():
            assert torch.equal(wired.model.fusion_network(lidar, camera, empty), reference), source


@pytest.mark.parametrize("name", sorted(n for n, row in ROWS.items() if row[1] is not None))
def test_each_concatenation_puts_the_primary_first(tmp: Path, name: str) -> None:
    """Perturbing one backbone output changes the primary part of a block's input exactly when the
    module's primary depends on it, the secondary part exactly when its secondary does."""
    wired = Wired(tmp, name)
    reference = wired.record()
    modules = [*wired.plan.levels, *wired.plan.late]
    for source in wired.base:
        seen = wired.record(wired.perturbed(source))
        previous: set[str] = set()
        for module in modules:
            split = module.primary.channels
            before, after = reference[f"{module.name}.block_input"], seen[f"{module.name}.block_input"]
            assert before.shape[1] == split + (module.align_channels or module.secondary.channels)
            primary_deps = _deps(wired.plan, module.primary_source, previous)
            secondary_deps = _deps(wired.plan, module.secondary_source, previous)
            assert (not torch.equal(before[:, :split], after[:, :split])) == (source in primary_deps), \
                (module.name, source, "primary")
            assert (not torch.equal(before[:, split:], after[:, split:])) == (source in secondary_deps), \
                (module.name, source, "secondary")
            if module in wired.plan.late:
                previous = primary_deps | secondary_deps


@pytest.mark.parametrize("name", sorted(n for n, row in ROWS.items() if row[1] and set(PYRAMID) <= row[1]))
def test_a_tap_feeds_its_own_level_and_the_two_way_fpn_mixes_all(tmp: Path, name: str) -> None:
    """A lidar or camera tap perturbed changes its own fusion module only; through the two-way
    aggregation (top-down and bottom-up) every level of the neck changes."""
    wired = Wired(tmp, name)
    reference = wired.record()
    for k, source in [*enumerate(LIDAR_TAPS), *enumerate(CAMERA_TAPS)]:
        seen = wired.record(wired.perturbed(source))
        changed = [not torch.equal(reference[f"pfb.level{j}.out"], seen[f"pfb.level{j}.out"]) for j in range(3)]
        assert changed == [j == k for j in range(3)], source
        assert all(not torch.equal(a, b) for a, b in zip(reference["neck"], seen["neck"])), source


@pytest.mark.parametrize("name", sorted(n for n, row in ROWS.items() if row[2]))
def test_each_late_fusion_module_gets_the_documented_inputs(tmp: Path, name: str) -> None:
    """The late-fusion modules receive, in order, the (primary, secondary) tensors of the docs' table."""
    wired = Wired(tmp, name)
    assert [(m.primary_source, m.secondary_source) for m in wired.plan.late] == wired.late_sources
    seen = wired.record()
    previous = None
    for module, (primary, secondary) in zip(wired.plan.late, wired.late_sources):
        expected = {**wired.base, "head": seen.get("head"), "previous": previous}
        got_primary, got_secondary = seen[f"{module.name}.args"]
        assert got_primary is expected[primary], (module.name, "primary", primary)
        assert got_secondary is expected[secondary], (module.name, "secondary", secondary)
        previous = seen[f"{module.name}.out"]
    with torch.no_grad():  # the classifier reads the last module's output (all at stride (1, 1) here)
        assert torch.equal(wired.model.fusion_network.classifier(previous), seen["logits"])
