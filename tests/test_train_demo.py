"""The demo end to end at toy size: data, three stages, the late-fusion variant, table, pictures,
and the next commands it prints, run on its outputs."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import os
import shlex
from pathlib import Path

import pytest

from pyfu_registry.cli.main import main


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> tuple[Path, str]:
    """A toy demo run with a relative --out, from its own folder as a user runs it from the clone:
    ``(folder it ran in, what it printed)``."""
    here = tmp_path_factory.mktemp("demo_cwd")
    before = Path.cwd()
    printed = io.StringIO()
    os.chdir(here)
    try:
        with contextlib.redirect_stdout(printed):
            assert main(["demo", "--out", "demo", "--scans", "3", "--iterations", "2", "--batch-size", "2",
                         "--no-progress"]) == 0
    finally:
        os.chdir(before)
    return here, printed.getvalue()


def next_commands(printed: str) -> list[str]:
    """The commands the demo printed after its table."""
    return [line.strip() for line in printed.split("next, on the demo's outputs")[1].splitlines()[1:]
            if line.strip().startswith("pyfu ")]


def test_demo_runs_end_to_end_and_its_next_commands_work(demo_run, capsys, monkeypatch):
    here, printed = demo_run
    monkeypatch.chdir(here)
    out = here / "demo"
    summary = json.loads((out / "results.json").read_text())
    variants = [row["variant"] for row in summary["table"]]
    assert variants == ["lidar only (lidar backbone)", "late fusion only (LF)", "PyFu (PFB + PFH)"]
    assert all(0.0 <= row["miou_points"] <= 1.0 for row in summary["table"])
    assert (out / "results.md").read_text().startswith("mIoU (%)")
    assert summary["timings_s"]["total"] > 0
    assert list((out / "pictures").glob("scan_08_*.png")) and list((out / "pictures").glob("curves_pyfu_*.png"))
    assert set(summary["fit"]) == {"lidar only (lidar backbone)", "PyFu (PFB + PFH)"}
    assert "other-vehicle" in summary["table"][0]["per_class_points"]
    assert "training vs validation mIoU" in (out / "results.md").read_text()
    assert list((out / "predictions" / "sequences" / "08" / "predictions").glob("*.label"))
    # Every stage's validation names its area; the lidar stage's is also on the overlap crop.
    assert set(summary["stage_validation"]["lidar"]) == {"full range view", "overlap crop"}
    assert set(summary["stage_validation"]["camera"]) == {"camera image"}
    assert set(summary["stage_validation"]["fusion"]) == {"overlap crop"}
    # The late-fusion variant started from the PyFu run's camera-stage checkpoint.
    start = [json.loads(line) for line in (out / "runs" / "late_fusion" / "fusion" / "metrics.jsonl").open()][0]
    assert start["source"].endswith("pyfu/camera/checkpoint.pt")

    # The printed next commands work on the demo's outputs, from the folder the demo ran in.
    commands = next_commands(printed)
    assert commands == summary["next_commands"]
    assert {shlex.split(c)[1] for c in commands} == {"eval", "predict", "eval-labels", "export"}
    for command in commands:
        argv = shlex.split(command)[1:]
        if argv[0] == "export":
            continue  # a minute of CPU: test_demo_export_command_writes_the_onnx_file (slow)
        if argv[0] in ("eval", "predict"):
            argv.append("--no-progress")
        assert main(argv) == 0, command
        result = capsys.readouterr()
        assert "error" not in result.err, (command, result.err)
        if argv[0] == "eval":
            assert "fused (PyFu)" in result.out and "points (kNN), overlap crop" in result.out
    assert sorted(p.name for p in (out / "predict" / "pictures").glob("*.png"))  # predict --pictures
    assert main(["demo", "--out", "demo", "--variants", "nope"]) == 2


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("onnxruntime") is None, reason="the export extra is not installed")
def test_demo_export_command_writes_the_onnx_file(demo_run, capsys, monkeypatch):
    here, printed = demo_run
    monkeypatch.chdir(here)
    [command] = [c for c in next_commands(printed) if c.startswith("pyfu export ")]
    assert main(shlex.split(command)[1:]) == 0
    assert "max |diff|" in capsys.readouterr().out
    assert (here / "demo" / "pyfu.onnx").stat().st_size > 0
