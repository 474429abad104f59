"""``pyfu plugins new``: the skeleton installs for real and passes ``pyfu check-plugin`` and its
own conformance test unchanged; an existing non-empty --out is refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pyfu_registry.interfaces import KINDS
from thirdparty_packages import InstalledPackage, activated, pip_install, run_pyfu, subprocess_env


def _scaffold(kind: str, name: str, tmp_path: Path) -> tuple[Path, InstalledPackage]:
    from pyfu_registry.cli.main import main

    out = tmp_path / "package"
    assert main(["plugins", "new", kind, name, "--out", str(out)]) == 0  # the CLI's main, in this process
    assert {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} == {
        "pyproject.toml", "README.md", f"pyfu_{name}/__init__.py", f"pyfu_{name}/{name}.py", f"tests/test_{name}.py"}
    site = pip_install(out, tmp_path / "install")
    dist = "pyfu-" + name.replace("_", "-")
    return out, InstalledPackage(dist, "0.1.0", f"pyfu_{name}", site)


@pytest.mark.parametrize("kind", KINDS)
def test_the_skeleton_installs_and_passes_check_plugin(kind: str, tmp_path: Path, capsys) -> None:
    """Installed for real with pip; ``pyfu check-plugin`` through the CLI's main in this process
    (the installed console script: tests/test_cli_errors.py and the guard's installed-command test)."""
    from pyfu_registry.cli.main import main

    name = f"my_{kind}"
    _, package = _scaffold(kind, name, tmp_path)
    capsys.readouterr()
    # export is left out here (seconds per kind); the skeleton's own test below runs it
    with activated(package):
        code = main(["check-plugin", f"{package.distribution}:{name}", "--skip", "export"])
    out, err = capsys.readouterr()
    assert code == 0, out + err
    assert "FAIL" not in out and f"{package.distribution}:{name}: " in out
    assert out.startswith(f"{kind} {package.distribution}:{name} 0.1.0 (pyfu_{name}.{name})"), out


@pytest.mark.slow
def test_the_skeletons_own_test_runs_the_conformance_suite(tmp_path: Path) -> None:
    out, package = _scaffold("fusion_block", "gated_sum", tmp_path)
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(out / "tests")]
    # run outside the source tree, so the installed copy (not ./pyfu_gated_sum) is imported
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env=subprocess_env(package))
    assert done.returncode == 0 and "1 passed" in done.stdout, done.stdout + done.stderr
    # the test really checks: a plugin that shrinks its grid makes it fail
    plugin = package.site / "pyfu_gated_sum" / "gated_sum.py"
    plugin.write_text(plugin.read_text().replace("padding=params.kernel // 2", "padding=0"))
    failed = subprocess.run([*command, "--pyfu-conformance-skip=export"], capture_output=True, text=True, timeout=300,
                            cwd=tmp_path, env=subprocess_env(package))
    assert failed.returncode == 1 and "output_shapes" in failed.stdout, failed.stdout + failed.stderr


def test_an_existing_non_empty_out_is_refused(tmp_path: Path, capsys) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    done = run_pyfu("plugins", "new", "head", "my_head", "--out", str(out))
    assert done.returncode == 2 and str(out) in done.stderr and "Traceback" not in done.stderr
    assert [p.name for p in out.iterdir()] == ["keep.txt"] and (out / "keep.txt").read_text() == "mine"
    from pyfu_registry.cli.main import main

    capsys.readouterr()
    assert main(["plugins", "new", "head", "My-Head", "--out", str(tmp_path / "x")]) == 2
    assert "'My-Head'" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_an_empty_out_is_filled(tmp_path: Path) -> None:
    out = tmp_path / "empty"
    out.mkdir()
    from pyfu_registry.cli.main import main

    assert main(["plugins", "new", "lidar_backbone", "ring_net", "--out", str(out)]) == 0
    assert 'ring_net = "pyfu_ring_net.ring_net:RingNet"' in (out / "pyproject.toml").read_text()
