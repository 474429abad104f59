"""``pyfu plugins new``: the skeleton of a plugin package that installs and conforms unchanged.

The package has a ``pyproject.toml`` whose ``pyfu.plugins`` entry point names the plugin class,
the plugin file (a small working plugin of the kind), a test running the conformance suite
through the ``pyfu_conformance`` fixture, and a README. The templates are string constants
here; only the plugin's forward differs per kind.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from .errors import PyfuError
from .interfaces import KINDS

_PYPROJECT = '''[build-system]
requires = ["setuptools>=64"]
build-backend = "setuptools.build_meta"

[project]
name = "{dist}"
version = "0.1.0"
description = "pyfu {kind} plugin {name}"
requires-python = ">=3.10"
dependencies = ["pyfu-registry>=0.1"]

[project.entry-points."pyfu.plugins"]
{name} = "{package}.{name}:{cls}"

[tool.setuptools]
packages = ["{package}"]
'''

_README = '''# {dist}

A pyfu `{kind}` plugin, `{name}` (class `{cls}` in `{package}/{name}.py`).

    pip install -e .
    pyfu plugins show {name}
    pyfu check-plugin {dist}:{name}
    pytest

Use it from a recipe by name ({usage}). Replace the code in `{package}/{name}.py`
with yours, keeping `output_spec` and `build` in step; the guide is `docs/plugins.md` of
pyfu-registry.
'''

_TEST = '''"""The plugin keeps every promise of its kind (the pyfu conformance suite)."""


def test_{name}_conforms(pyfu_conformance):
    pyfu_conformance("{dist}:{name}")
'''

_BACKBONE = '''"""{kind_title} ``{name}``: three strided conv stages and a one-layer decoder."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from pyfu_registry.interfaces import BackboneFeatures, {base}, PluginParams
from pyfu_registry.specs import BackboneInput, BackboneSpec, FeatureSpec

STAGE_STRIDES = {strides}


class {cls}Params(PluginParams):
    width: int = Field(16, ge=1, description="channels of the first stage; doubled by each later stage")

    def stage_widths(self) -> list[int]:
        return [self.width * 2**i for i in range(len(STAGE_STRIDES))]


def tap_strides() -> list[tuple[int, int]]:
    """Stride of each stage's output relative to the input image."""
    strides, sh, sw = [], 1, 1
    for h, w in STAGE_STRIDES:
        sh, sw = sh * h, sw * w
        strides.append((sh, sw))
    return strides


class {cls}Net(nn.Module):
    def __init__(self, params: {cls}Params, input_spec: BackboneInput) -> None:
        super().__init__()
        widths = params.stage_widths()
        ins = [input_spec.channels, *widths[:-1]]
        # padding = kernel // 2 maps n pixels to ceil(n / stride), the size rule pyfu checks
        self.stages = nn.ModuleList(
            nn.Sequential(nn.Conv2d(i, o, 3, s, padding=1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True))
            for i, o, s in zip(ins, widths, STAGE_STRIDES)
        )
        self.laterals = nn.ModuleList(nn.Conv2d(w, params.width, 1) for w in widths)
        self.classifier = nn.Conv2d(params.width, input_spec.num_classes, 1)

    def forward(self, x: torch.Tensor) -> BackboneFeatures:
        taps, features = [], x
        for stage in self.stages:
            features = stage(features)
            taps.append(features)
        finest = taps[0].shape[-2:]
        final = sum(F.interpolate(lateral(t), size=finest, mode="bilinear", align_corners=False)
                    for lateral, t in zip(self.laterals, taps))
        logits = F.interpolate(self.classifier(final), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return BackboneFeatures(tuple(taps), final, logits)


class {cls}({base}[{cls}Params]):
    name = "{name}"
    summary = "{kind_title} {name}"
    conformance_params = {{"width": 4}}

    def output_spec(self, params: {cls}Params, input_spec: BackboneInput) -> BackboneSpec:
        strides = tap_strides()
        return BackboneSpec(
            pyramid=tuple(FeatureSpec(w, s) for w, s in zip(params.stage_widths(), strides)),
            final=FeatureSpec(params.width, strides[0]),
            logits=FeatureSpec(input_spec.num_classes, (1, 1)),
        )

    def build(self, params: {cls}Params, input_spec: BackboneInput) -> nn.Module:
        return {cls}Net(params, input_spec)
'''

_FUSION = '''"""Fusion block ``{name}``: one convolution from the concatenated input to ``out_channels``."""

from __future__ import annotations

from pydantic import Field
from torch import nn

from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.specs import FusionBlockInput


class {cls}Params(PluginParams):
    kernel: int = Field(3, ge=1, description="odd kernel size (padding kernel // 2 keeps the grid)")


class {cls}(FusionBlock[{cls}Params]):
    name = "{name}"
    summary = "Fusion block {name}"

    def build(self, params: {cls}Params, input_spec: FusionBlockInput) -> nn.Module:
        # input: primary features first, then out_channels of secondary features, on one grid
        return nn.Sequential(
            nn.Conv2d(input_spec.features.channels, input_spec.out_channels, params.kernel,
                      padding=params.kernel // 2, bias=False),
            nn.BatchNorm2d(input_spec.out_channels), nn.ReLU(inplace=True))
'''

_HEAD = '''"""Head ``{name}``: each fused level through a 1x1 convolution, summed at the finest level."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from pyfu_registry.interfaces import Head, PluginParams
from pyfu_registry.specs import FeatureSpec, HeadInput, HeadSpec


class {cls}Params(PluginParams):
    features: int = Field(32, ge=1, description="channels of the aggregated features")
    late_fusion: bool = Field(False, description="ask the core for the two late-fusion modules")


class {cls}Net(nn.Module):
    def __init__(self, params: {cls}Params, input_spec: HeadInput) -> None:
        super().__init__()
        self.laterals = nn.ModuleList(nn.Conv2d(level.channels, params.features, 1) for level in input_spec.pyramid)

    def forward(self, pyramid: list[torch.Tensor]) -> torch.Tensor:
        finest = pyramid[0].shape[-2:]
        return sum(F.interpolate(lateral(level), size=finest, mode="bilinear", align_corners=False)
                   for lateral, level in zip(self.laterals, pyramid))


class {cls}(Head[{cls}Params]):
    name = "{name}"
    summary = "Head {name}"
    conformance_params = {{"features": 8}}

    def output_spec(self, params: {cls}Params, input_spec: HeadInput) -> HeadSpec:
        return HeadSpec(FeatureSpec(params.features, input_spec.pyramid[0].stride), late_fusion=params.late_fusion)

    def build(self, params: {cls}Params, input_spec: HeadInput) -> nn.Module:
        return {cls}Net(params, input_spec)
'''

_LOGGER = '''"""Logger ``{name}``: each stage's metrics as CSV rows (step, name, value) in the stage folder."""

from __future__ import annotations

import csv
from collections.abc import Mapping

from pydantic import Field

from pyfu_registry.interfaces import LogArtefacts, Logger, LoggerSession, LogRun, PluginParams


class {cls}Params(PluginParams):
    file_name: str = Field("{name}.csv", description="CSV file written in the stage folder")


class {cls}Session(LoggerSession):
    def __init__(self, params: {cls}Params, run: LogRun) -> None:
        self.handle = open(run.stage_dir / params.file_name, "a", newline="", encoding="utf-8")  # noqa: SIM115
        self.rows = csv.writer(self.handle)
        for key, value in sorted(run.params.items()):
            self.rows.writerow([run.start_iteration, f"param/{{key}}", value])

    def log_metrics(self, step: int, metrics: Mapping[str, float]) -> None:
        for key, value in metrics.items():
            self.rows.writerow([step, key, float(value)])

    def log_artefacts(self, artefacts: LogArtefacts) -> None:
        self.rows.writerow(["end", "checkpoint", str(artefacts.checkpoint)])

    def close(self) -> None:
        self.handle.close()


class {cls}(Logger[{cls}Params]):
    name = "{name}"
    summary = "Logger {name}"

    def start(self, params: {cls}Params, run: LogRun) -> {cls}Session:
        return {cls}Session(params, run)
'''

#: Per kind: the plugin template, its extra fields, and how a recipe names the plugin.
_KIND_TEMPLATES: dict[str, tuple[str, dict[str, str], str]] = {
    "lidar_backbone": (_BACKBONE, {"base": "LidarBackbone", "kind_title": "Lidar backbone",
                                   "strides": "((2, 4), (2, 2), (2, 2))"}, "model.lidar_backbone.name: {name}"),
    "camera_backbone": (_BACKBONE, {"base": "CameraBackbone", "kind_title": "Camera backbone",
                                    "strides": "((4, 4), (2, 2), (2, 2))"}, "model.camera_backbone.name: {name}"),
    "fusion_block": (_FUSION, {}, "model.fusion.levels[k].block.name: {name} or model.late_fusion.block.name: {name}"),
    "head": (_HEAD, {}, "model.head.name: {name}"),
    "logger": (_LOGGER, {}, "train.loggers: [{{name: {name}}}]"),
}


def skeleton_files(kind: str, name: str) -> dict[str, str]:
    """Relative path → text of every file of the skeleton of plugin ``name`` of ``kind``."""
    if kind not in KINDS:
        raise PyfuError(f"unknown plugin kind {kind!r}; kinds are {', '.join(KINDS)}")
    if not name.isidentifier() or name != name.lower():
        raise PyfuError(f"plugin name {name!r} must be a lower-case Python identifier (e.g. my_{kind})")
    template, extra, usage = _KIND_TEMPLATES[kind]
    fields = {"kind": kind, "name": name, "dist": "pyfu-" + name.replace("_", "-"), "package": f"pyfu_{name}",
              "cls": "".join(part.capitalize() for part in name.split("_") if part), **extra}
    fields["usage"] = "`" + usage.format(name=name) + "`"
    package = fields["package"]
    return {
        "pyproject.toml": _PYPROJECT.format(**fields),
        "README.md": _README.format(**fields),
        f"{package}/__init__.py": f'"""The pyfu {kind} plugin {name}."""\n',
        f"{package}/{name}.py": template.format(**fields),
        f"tests/test_{name}.py": _TEST.format(**fields),
    }


def write_skeleton(kind: str, name: str, out: Path) -> list[Path]:
    """Write the skeleton into ``out`` (absent or empty), all at once; returns the files written."""
    files = skeleton_files(kind, name)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise PyfuError(f"{out}: already exists and is not an empty folder; pick another --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    # build next to the target, then rename: an interrupted run leaves no half-written package
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for relative, text in files.items():
            path = staging / relative
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
        if out.exists():
            out.rmdir()
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return [out / relative for relative in files]
