"""Shared fixtures: the repository's recipes folder, a recipe writer for bad-recipe cases, and the
tiny training data and run (session-scoped: built once per test run, whichever modules use them)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
RECIPES = REPO / "recipes"


def pytest_configure(config: pytest.Config) -> None:
    """The on-disk spec cache (``pyfu_registry.spec_cache``) in a folder of this test run, not the user's."""
    import os
    import tempfile

    os.environ.setdefault("PYFU_CACHE_DIR", tempfile.mkdtemp(prefix="pyfu-test-cache-"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """An exhaustive test is a slow one too, so the quick tier ``-m "not slow"`` (whose ``-m``
    replaces the default ``not exhaustive``) leaves it out as well."""
    for item in items:
        if item.get_closest_marker("exhaustive") and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)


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


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory) -> Path:
    """A tiny synthetic SemanticKITTI-layout data set (sequences 00 and 08, 6 scans each)."""
    from train_fixtures import make_tiny_root  # imported here: collection stays free of torch

    return make_tiny_root(tmp_path_factory.mktemp("train_data"))


@pytest.fixture(scope="session")
def trained_run(tiny_root, tmp_path_factory):
    """The three stages of the tiny recipe trained once (fp32): ``(recipe, out_dir, results)``, shared by
    the tests that inspect their outputs. Treat the outputs as read-only."""
    from train_fixtures import train_tiny_run

    return train_tiny_run(tiny_root, tmp_path_factory.mktemp("train_run") / "run")
