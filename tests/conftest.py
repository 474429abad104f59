"""Shared fixtures: the repository's recipes folder and a recipe writer for bad-recipe cases."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
RECIPES = REPO / "recipes"


@pytest.fixture
def write_recipe(tmp_path: Path):
    """Write a recipe mapping (extending the CPU demo unless told otherwise) and return its path."""

    def write(data: dict, name: str = "recipe.yaml", extends: str | None = str(RECIPES / "demo_cpu.yaml")) -> Path:
        body = dict(data)
        if extends:
            body = {"extends": extends, **body}
        path = tmp_path / name
        path.write_text(yaml.safe_dump(body, sort_keys=False))
        return path

    return write
