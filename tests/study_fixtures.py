"""A tiny study (imported by test_study_*.py): three variants of the tiny training recipe.

``lidar only`` trains the lidar stage alone; ``LF`` and ``PyFu`` train lidar -> camera -> fusion
with the same lidar and camera stages, so with a stage store each seed trains those once.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from train_fixtures import tiny_recipe_data, write_recipe


def write_tiny_study(folder: Path, root: Path, seeds=(0, 1), variants: dict | None = None) -> Path:
    """Recipes and ``study.yaml`` in ``folder``; returns the study file."""
    folder.mkdir(parents=True, exist_ok=True)
    base = tiny_recipe_data(root, folder / "unused")
    write_recipe(folder / "base.yaml", base)
    lidar_only = {"extends": "base.yaml", "name": "tiny_lidar_only",
                  "model": {"camera_backbone": None, "fusion": None, "head": None},
                  "train": {"stages": base["train"]["stages"][:1]}}
    late = {"extends": "base.yaml", "name": "tiny_lf",
            "model": {"fusion": None, "head": None, "late_fusion": {"block": {"name": "brb_bb"}, "channels": 8}}}
    write_recipe(folder / "lidar_only.yaml", lidar_only)
    write_recipe(folder / "lf.yaml", late)
    study = {"name": "tiny_study", "base": "base.yaml", "seeds": list(seeds),
             "variants": variants if variants is not None else
             {"lidar only": {"recipe": "lidar_only.yaml"}, "LF": {"recipe": "lf.yaml"}, "PyFu": {}}}
    path = folder / "study.yaml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    return path
