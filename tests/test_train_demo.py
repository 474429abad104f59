"""The demo end to end at toy size: data, three stages, the late-fusion variant, table, pictures."""

from __future__ import annotations

import json

from pyfu_registry.cli.main import main


def test_demo_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--scans", "3", "--iterations", "2", "--batch-size", "2", "--no-progress",
            "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    variants = [row["variant"] for row in summary["table"]]
    assert variants == ["lidar only (lidar backbone)", "late fusion only (LF)", "PyFu (PFB + PFH)"]
    assert all(0.0 <= row["miou_points"] <= 1.0 for row in summary["table"])
    assert (out / "results.md").read_text().startswith("mIoU (%)")
    assert json.loads((out / "results.json").read_text())["timings_s"]["total"] > 0
    assert list((out / "pictures").glob("scan_08_*.png")) and list((out / "pictures").glob("curves_pyfu_*.png"))
    assert set(summary["fit"]) == {"lidar only (lidar backbone)", "PyFu (PFB + PFH)"}
    assert "other-vehicle" in summary["table"][0]["per_class_points"]
    assert "training vs validation mIoU" in (out / "results.md").read_text()
    assert list((out / "predictions" / "sequences" / "08" / "predictions").glob("*.label"))
    # The late-fusion variant started from the PyFu run's camera-stage checkpoint.
    start = [json.loads(line) for line in (out / "runs" / "late_fusion" / "fusion" / "metrics.jsonl").open()][0]
    assert start["source"].endswith("pyfu/camera/checkpoint.pt")
    assert main(["demo", "--out", str(out), "--variants", "nope"]) == 2
