"""Tiny synthetic data and recipes for the training-engine tests (imported by test_train_*.py).

16x128 range images, 32x96 camera images, 6 scans per sequence, narrow small backbones: each
stage trains a few iterations in about a second on two CPU cores.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, write_dataset
from pyfu_registry.recipe import Recipe, load_recipe

REPO = Path(__file__).resolve().parent.parent
CROP = {"top": 0, "left": 48, "height": 10, "width": 32}


#: The stages of the DDP tests: every stage, two iterations or one, plain SGD.
DDP_STAGES = [
    {"name": "lidar", "iterations": 2, "batch_size": 2, "optimizer": {"name": "sgd", "lr": 0.01}},
    {"name": "camera", "iterations": 1, "batch_size": 2, "optimizer": {"name": "sgd", "lr": 0.01}},
    {"name": "fusion", "iterations": 2, "batch_size": 2, "optimizer": {"name": "sgd", "lr": 0.01}},
]


def tiny_recipe_data(root: Path, out_dir: Path, stages: list[dict] | None = None, **train) -> dict:
    """A complete tiny PyFu recipe as a mapping."""
    stages = stages if stages is not None else [
        {"name": "lidar", "iterations": 3, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}},
        {"name": "camera", "iterations": 2, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}},
        {"name": "fusion", "iterations": 3, "batch_size": 2, "optimizer": {"name": "sgd", "lr": 0.01}},
    ]
    return {
        "name": "tiny",
        "data": {"dataset": "synthetic", "root": str(root),
                 "range_image": {"height": 16, "width": 128, "fov_up_deg": 2.0, "fov_down_deg": -24.8},
                 "camera_image": {"height": 32, "width": 96}, "overlap": CROP,
                 "train_sequences": ["00"], "valid_sequences": ["08"]},
        "model": {
            "num_classes": 20,
            "lidar_backbone": {"name": "small_rv", "params": {"widths": [8, 8, 12, 16, 16], "fpn_channels": 8,
                                                              "head_channels": 8}},
            "camera_backbone": {"name": "small_camera", "params": {"widths": [8, 12, 16, 16], "fpn_channels": 8,
                                                                   "head_channels": 8}},
            "fusion": {"neck": {"channels": 8}, "levels": [{"grid_stride": [1, 1]}, {"grid_stride": [2, 8]},
                                                           {"grid_stride": [4, 16]}]},
            "head": {"name": "pyramid_fusion", "params": {"channels": 8}},
        },
        "train": {"out_dir": str(out_dir), "progress": False, "log_every": 1, "stages": stages, **train},
    }


def write_recipe(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def tiny_recipe(root: Path, out_dir: Path, stages: list[dict] | None = None, overrides=(), **train) -> Recipe:
    path = write_recipe(out_dir.parent / f"{out_dir.name}.yaml", tiny_recipe_data(root, out_dir, stages, **train))
    return load_recipe(path, list(overrides))


def make_tiny_root(base: Path) -> Path:
    """Write a tiny synthetic SemanticKITTI-layout data set (sequences 00 and 08, 6 scans each) under ``base``."""
    root = base / "synthetic"
    write_dataset(root, SynthConfig(sequences=("00", "08"), scans=6, seed=3,
                                    scanner=ScannerConfig(beams=16, columns=128), image_hw=(32, 96)))
    return root


def train_tiny_run(root: Path, out: Path) -> tuple[Recipe, Path, list]:
    """Train the three stages of the tiny recipe once (fp32) into ``out``."""
    from pyfu_registry.train.engine import train

    recipe = tiny_recipe(root, out)
    return recipe, out, train(recipe)


# The fixtures ``tiny_root`` and ``trained_run`` live in conftest.py, session-scoped, so each is built
# once per test run. These names stay importable (test modules import them beside the helpers, as
# before); they are not fixtures here, so a test asking for ``tiny_root`` gets the conftest one.
tiny_root = trained_run = None
