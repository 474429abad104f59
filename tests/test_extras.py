"""What the set-up installs: the demo's dependencies only; ``pyfu export`` names the ``export``
extra when it is missing (exit 2, the install line, no traceback); the package data ships."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

#: The pyfu command with one of the export extra's modules made unimportable (as when it is not installed).
WITHOUT_MODULE = """
import sys
sys.modules[sys.argv[1]] = None  # `import NAME` now raises ImportError, as for a missing package
from pyfu_registry.cli.main import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("missing", ["onnxruntime", "onnx"])
def test_export_without_the_extra_exits_2_with_the_install_line(tmp_path, missing):
    out = tmp_path / "model.onnx"
    done = subprocess.run([sys.executable, "-c", WITHOUT_MODULE, missing, "export", str(REPO / "recipes" / "demo_cpu.yaml"),
                           "--out", str(out), "--no-camera"], capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert done.returncode == 2, done.stderr
    error = [line for line in done.stderr.splitlines() if line.startswith("pyfu: error:")]
    assert len(error) == 1 and "'export' extra" in error[0] and f"{missing} is missing" in error[0]
    assert "bash scripts/setup.sh export" in error[0] and "-m pip install -e '.[export]'" in error[0]
    assert "Traceback" not in done.stderr and not out.exists()


FAKE_PYTHON = """#!/usr/bin/env bash
# Stands in for .venv/bin/python: records each call, installs nothing, every import "works".
echo "$*" >> "$(dirname "$0")/../../calls.log"
"""


def _setup(repo: Path, *extras: str) -> list[str]:
    """Run scripts/setup.sh in ``repo`` and return the pip calls it made."""
    log = repo / "calls.log"
    log.unlink(missing_ok=True)
    done = subprocess.run(["bash", str(repo / "scripts" / "setup.sh"), *extras], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    calls = log.read_text().splitlines() if log.exists() else []
    return [call for call in calls if call.startswith("-m pip")]


def test_setup_installs_the_demos_needs_adds_extras_asked_for_and_reuses_the_stamp(tmp_path):
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "setup.sh").write_text((REPO / "scripts" / "setup.sh").read_text())
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    python = tmp_path / ".venv" / "bin" / "python"
    python.parent.mkdir(parents=True)
    python.write_text(FAKE_PYTHON)
    python.chmod(0o755)
    assert _setup(tmp_path) == ["-m pip install --quiet --no-compile -e ."]
    assert _setup(tmp_path) == []
    assert _setup(tmp_path, "test", "export") == ["-m pip install --quiet --no-compile -e .[export,test]"]
    assert _setup(tmp_path, "export") == [] and _setup(tmp_path) == []
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'y'\n")  # changed: reinstall, extras kept
    assert _setup(tmp_path) == ["-m pip install --quiet --no-compile -e .[export,test]"]
    assert "bash scripts/setup.sh test export" in (REPO / "scripts" / "test.sh").read_text()
    assert "bash scripts/test.sh" in (REPO / ".ci" / "run").read_text()


def test_the_wheel_ships_the_label_configurations_without_setuptools_warnings(tmp_path):
    setuptools = pytest.importorskip("setuptools")  # built without isolation: this environment's setuptools
    if int(setuptools.__version__.split(".")[0]) < 77:
        pytest.skip(f"setuptools {setuptools.__version__} is older than pyproject.toml's build requirement (>=77)")
    source = tmp_path / "source"  # a copy: building in the work tree would leave build/ and *.egg-info there
    for name in ("pyfu_registry", "plugins"):
        shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, source / name)
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-v",
                           "-w", str(tmp_path), str(source)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "SetuptoolsDeprecationWarning" not in done.stdout + done.stderr
    assert "is absent from the `packages` configuration" not in done.stdout + done.stderr
    wheel = next(tmp_path.glob("pyfu_registry-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.name for p in (REPO / "pyfu_registry" / "data" / "resources").iterdir() if p.suffix == ".yaml"}
    assert shipped and {f"pyfu_registry/data/resources/{n}" for n in shipped} <= names
