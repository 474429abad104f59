"""The one guarded write path: a full disk or a read-only folder while writing plots, reports,
predictions, pictures, synthetic data or exports is exit 2 naming the file, nothing half-written,
no temporary file left, SIGTERM included; outputs get the usual permissions."""

from __future__ import annotations

import errno
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pyfu_registry import outputs
from pyfu_registry.cli.main import main
from pyfu_registry.outputs import OutputError, guarded_path, write_bytes_guarded
from train_fixtures import tiny_recipe_data, trained_run, write_recipe  # noqa: F401  (fixture)

ENV = dict(os.environ, OMP_NUM_THREADS="1")


def _full_disk(monkeypatch) -> None:
    """Renames into place fail as on a full disk (the write got as far as the temporary file)."""
    def replace(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "replace", replace)


def _leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*") if ".tmp" in p.name]


def test_a_full_disk_names_the_file_and_keeps_the_old_content(tmp_path, monkeypatch):
    target = tmp_path / "table.md"
    write_bytes_guarded(target, b"old")
    mask = os.umask(0o022)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask  # not mkstemp's 0600
    _full_disk(monkeypatch)
    with pytest.raises(OutputError, match=rf"cannot write file {target}: No space left on device; its previous"):
        write_bytes_guarded(target, b"new")
    assert target.read_bytes() == b"old" and not _leftovers(tmp_path)


def test_curves_and_study_pictures_on_a_full_disk(tmp_path, monkeypatch):
    from pyfu_registry.train.plots import plot_training_curves

    log = tmp_path / "metrics.jsonl"
    log.write_text('{"event": "train", "iteration": 1, "loss": 1.0, "lr": 0.1}\n')
    _full_disk(monkeypatch)
    with pytest.raises(OutputError, match=rf"training curves {tmp_path / 'curves.png'}: No space left"):
        plot_training_curves(log, tmp_path / "curves.png")
    assert not (tmp_path / "curves.png").exists() and not _leftovers(tmp_path)


def test_predict_with_pictures_on_a_full_disk_exits_2_naming_the_file(trained_run, tmp_path, monkeypatch, capsys):
    recipe, out, _ = trained_run
    path = write_recipe(tmp_path / "tiny.yaml", tiny_recipe_data(recipe.data.root, out))
    _full_disk(monkeypatch)
    pred = tmp_path / "pred"
    assert main(["predict", str(path), "--checkpoint", str(out / "fusion"), "--out", str(pred), "--pictures",
                 "--batch-size", "2"]) == 2
    err = capsys.readouterr().err
    assert "cannot write" in err and "No space left on device" in err and "Traceback" not in err
    assert not _leftovers(pred) and not _leftovers(Path(recipe.data.root))


def test_synthetic_data_on_a_read_only_file_system_exits_2(tmp_path, monkeypatch, capsys):
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(outputs.os, "replace", read_only)  # the folder checks pass, the first file fails
    assert main(["data", "synth", "--out", str(tmp_path / "d"), "--scans", "1", "--sequences", "00", "--beams", "16",
                 "--columns", "128", "--image-size", "32x96", "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert "Read-only file system" in err and f"cannot write file {tmp_path / 'd'}/" in err and "Traceback" not in err
    assert not _leftovers(tmp_path / "d")


HOLD = """
import sys, time
from pathlib import Path
from pyfu_registry.outputs import guarded_path, install_sigterm
install_sigterm()
with guarded_path(Path(sys.argv[1])) as tmp:
    tmp.write_text("half")
    print(tmp, flush=True)
    time.sleep(60)
"""


def test_sigterm_removes_the_temporary_file(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / "out.onnx")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    tmp = Path(proc.stdout.readline().strip())
    assert tmp.is_file() and tmp.name.startswith(".out.onnx.")
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    assert proc.returncode != 0
    assert not tmp.exists() and not (tmp_path / "out.onnx").exists()


@pytest.mark.slow
def test_sigterm_during_pyfu_export_leaves_no_hidden_file(trained_run, tmp_path):
    pytest.importorskip("onnxruntime")
    recipe, out, _ = trained_run
    path = write_recipe(tmp_path / "tiny.yaml", tiny_recipe_data(recipe.data.root, out))
    target = tmp_path / "onnx" / "m.onnx"
    target.parent.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "pyfu_registry.cli.main", "export", str(path), "--checkpoint",
                             str(out / "fusion"), "--out", str(target), "--no-optimize"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    deadline = time.monotonic() + 240
    while not list(target.parent.glob(".m.onnx.*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    # nothing hidden left, whatever the moment; the exporter's log (FILE.onnx.log) is an output of its own
    assert set(target.parent.iterdir()) <= {target, target.with_name("m.onnx.log")}, err
    if proc.returncode != 0:
        assert proc.returncode == 143 and "terminated (SIGTERM)" in err and "Traceback" not in err, err


def test_export_into_a_read_only_folder_exits_2_before_any_work(read_only_folder, monkeypatch, capsys):
    pytest.importorskip("onnxruntime")
    import pyfu_registry.export as export

    folder = read_only_folder("ro")

    def no_work(*args, **kwargs):  # the model is never loaded: the folder is refused first
        raise AssertionError("export loaded the model before checking its folder")

    monkeypatch.setattr(export, "load_model", no_work)
    recipe = Path(__file__).resolve().parent.parent / "recipes" / "demo_cpu.yaml"
    assert main(["export", str(recipe), "--out", str(folder / "m.onnx")]) == 2
    err = capsys.readouterr().err
    assert f"the export's folder (--out) {folder} cannot be written" in err and ("Read-only" in err or "Permission" in err), err
    assert "Traceback" not in err and list(folder.iterdir()) == []
