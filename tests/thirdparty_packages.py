"""Real installs of the plugin packages in ``tests/fixtures``, for the tests that need them.

A pytest plugin module (test modules load it with ``pytest_plugins``). Each package is
installed once per session by pip, from a copy of its sources (so the tree gets no build
artefacts), into a ``--target`` folder of its own: a real wheel build with real
``.dist-info`` metadata and entry points, but nothing written into the project's venv, so no
other test or process ever sees these plugins. A test *activates* a package by putting its
folder first on ``sys.path`` (``importlib.metadata`` then finds it as it finds site-packages)
and the fixture takes it away again afterwards; subprocesses get it through ``PYTHONPATH``.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

from pyfu_registry.registry import reset_registry

FIXTURES = Path(__file__).parent / "fixtures"
VENV_BIN = Path(sys.executable).parent


@dataclass(frozen=True)
class InstalledPackage:
    """A fixture package installed into ``site`` (a pip ``--target`` folder)."""

    distribution: str
    version: str
    top_level: str
    site: Path


def pip_install(source: Path, workdir: Path) -> Path:
    """Build and install ``source`` with pip into ``workdir/site``; returns that folder."""
    copy = workdir / "src"
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("build", "*.egg-info", "dist", "__pycache__"))
    site = workdir / "site"
    # --no-build-isolation: build with the venv's setuptools (nothing is downloaded);
    # --no-deps: pyfu-registry and torch are the venv's own.
    command = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index",
               "--disable-pip-version-check", "--target", str(site), str(copy)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    if done.returncode:
        raise RuntimeError(f"pip could not install {source.name}:\n{done.stdout}\n{done.stderr}")
    return site


def subprocess_env(*packages: InstalledPackage, **extra: str) -> dict[str, str]:
    """The environment of a subprocess that sees ``packages`` (through ``PYTHONPATH``)."""
    env = {k: v for k, v in os.environ.items() if k != "PYFU_DISABLE_PLUGINS"}
    paths = [str(p.site) for p in packages] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    env["PYTHONPATH"] = os.pathsep.join(paths)
    env.update(extra)
    return env


def run_pyfu(*args: str, packages: tuple[InstalledPackage, ...] = (), cwd: Path | None = None,
             **env: str) -> subprocess.CompletedProcess[str]:
    """The installed ``pyfu`` console script, as a user runs it, seeing ``packages``."""
    return subprocess.run([str(VENV_BIN / "pyfu"), *args], capture_output=True, text=True, timeout=300,
                          env=subprocess_env(*packages, **env), cwd=cwd)


PyfuCli = Callable[..., "subprocess.CompletedProcess[str]"]


@pytest.fixture
def pyfu_cli() -> PyfuCli:
    """:func:`run_pyfu` (a fixture, so test modules need not import this plugin module)."""
    return run_pyfu


@pytest.fixture(scope="session")
def example_plugins_site(tmp_path_factory: pytest.TempPathFactory) -> InstalledPackage:
    site = pip_install(FIXTURES / "thirdparty_plugin", tmp_path_factory.mktemp("pyfu-example-plugins"))
    return InstalledPackage("pyfu-example-plugins", "0.1.0", "pyfu_example_plugins", site)


@pytest.fixture(scope="session")
def conflicting_plugins_site(tmp_path_factory: pytest.TempPathFactory) -> InstalledPackage:
    site = pip_install(FIXTURES / "conflicting_plugin", tmp_path_factory.mktemp("pyfu-conflicting-plugins"))
    return InstalledPackage("pyfu-conflicting-plugins", "0.2.0", "pyfu_conflicting_plugins", site)


@pytest.fixture(scope="session")
def lying_plugins_site(tmp_path_factory: pytest.TempPathFactory) -> InstalledPackage:
    """``pyfu-lying-plugins``: plugins that break their promises, each in one way."""
    site = pip_install(FIXTURES / "lying_plugin", tmp_path_factory.mktemp("pyfu-lying-plugins"))
    return InstalledPackage("pyfu-lying-plugins", "0.1.0", "pyfu_lying_plugins", site)


@contextmanager
def activated(*packages: InstalledPackage) -> Iterator[None]:
    """Within the block ``packages`` are installed for this process: on sys.path, registry fresh."""
    saved = list(sys.path)
    sys.path[:0] = [str(p.site) for p in packages]
    importlib.invalidate_caches()
    reset_registry()
    try:
        yield
    finally:
        sys.path[:] = saved
        tops = {p.top_level for p in packages}
        for name in [m for m in sys.modules if m.split(".")[0] in tops]:
            del sys.modules[name]
        importlib.invalidate_caches()
        reset_registry()


@pytest.fixture
def example_plugins(example_plugins_site: InstalledPackage) -> Iterator[InstalledPackage]:
    """``pyfu-example-plugins`` is installed for this test (in this process)."""
    with activated(example_plugins_site):
        yield example_plugins_site


@pytest.fixture
def conflicting_plugins(
    example_plugins_site: InstalledPackage, conflicting_plugins_site: InstalledPackage,
) -> Iterator[InstalledPackage]:
    """``pyfu-conflicting-plugins`` (a conflict, an import error, API 99) is installed for this
    test, next to ``pyfu-example-plugins``, so the test can see that the good ones still work."""
    with activated(example_plugins_site, conflicting_plugins_site):
        yield conflicting_plugins_site
