"""pyfu train / eval / predict from the command line: outputs, layout, and bad input (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pyfu_registry.cli.main import main
from pyfu_registry.data.label_config import load_label_config
from pyfu_registry.data.semantic_kitti import read_label
from train_fixtures import tiny_recipe_data, tiny_root, trained_run, write_recipe  # noqa: F401  (fixtures)


@pytest.fixture
def recipe_file(trained_run, tmp_path):
    recipe, out, _ = trained_run
    data = tiny_recipe_data(recipe.data.root, out)
    return write_recipe(tmp_path / "tiny.yaml", data), out


def test_eval_reports_fused_and_lidar_fallback(recipe_file, capsys):
    path, out = recipe_file
    assert main(["eval", str(path), "--checkpoint", str(out / "fusion" / "checkpoint.pt"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["scans"] == 6 and report["stage"] == "fusion"
    for part in (report["fused"]["range_view"], report["fused"]["points"], report["lidar"]["points"]):
        assert 0.0 <= part["miou"] <= 1.0 and part["points"] > 0
        assert len(part["per_class"]) == 19 and "car" in part["per_class"]
    # A lidar-stage checkpoint has no fusion network: only the fallback is reported.
    assert main(["eval", str(path), "--checkpoint", str(out / "lidar"), "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["fused"] is None and "no trained fusion network" in captured.err
    assert main(["eval", str(path), "--checkpoint", str(out / "fusion")]) == 0
    assert "lidar fallback" in capsys.readouterr().out


def test_predict_writes_semantic_kitti_layout(recipe_file, tmp_path, capsys):
    path, out = recipe_file
    pred = tmp_path / "pred"
    assert main(["predict", str(path), "--checkpoint", str(out / "fusion"), "--out", str(pred), "--pictures",
                 "--max-pictures", "3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    files = sorted((pred / "sequences" / "08" / "predictions").glob("*.label"))
    assert [f.name for f in files] == [f"{i:06d}.label" for i in range(6)]
    raw_ids = set(load_label_config("semantic-kitti").learning_map_inv.tolist())
    total = 0
    for f in files:
        semantic, _ = read_label(f)
        assert set(np.unique(semantic).tolist()) <= raw_ids
        total += semantic.size
    assert total == summary["points"] == summary["fused"] + summary["lidar_fallback"] and summary["fused"] > 0
    assert "fused" in summary["choice"]
    pictures = sorted(p.name for p in (pred / "pictures").glob("*.png"))
    assert summary["pictures"] and [Path(p).name for p in summary["pictures"]] == pictures
    assert pictures == ["08_000000.png", "08_000002.png", "08_000005.png"]  # spread over the split, not the first 3
    # Without the camera every point takes the lidar fallback.
    assert main(["predict", str(path), "--checkpoint", str(out / "fusion"), "--out", str(tmp_path / "nocam"),
                 "--no-camera", "--json"]) == 0
    nocam = json.loads(capsys.readouterr().out)
    assert nocam["fused"] == 0 and nocam["lidar_fallback"] == summary["points"] and not nocam["camera_used"]


@pytest.mark.parametrize("argv, message", [
    (["train", "{recipe}", "--stages", "lidar,bogus"], "not in the recipe"),
    (["train", "{recipe}", "--set", "train.precision=fp16", "--set", "train.device=cpu"], "fp16 needs a CUDA"),
    (["train", "{recipe}", "--stop-after", "0"], "--stop-after"),
    (["train", "{recipe}", "--set", "train.stages[0].iterations=0"], "iterations"),
    (["eval", "{recipe}", "--checkpoint", "{missing}"], "does not exist"),
    (["predict", "{recipe}", "--checkpoint", "{notckpt}", "--out", "{tmp}/p"], "cannot be read safely"),
])
def test_cli_bad_input_exits_2(recipe_file, tmp_path, capsys, argv, message):
    path, _ = recipe_file
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    values = {"recipe": str(path), "missing": str(tmp_path / "none.pt"), "notckpt": str(tmp_path / "junk.pt"),
              "tmp": str(tmp_path)}
    assert main([a.format(**values) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
