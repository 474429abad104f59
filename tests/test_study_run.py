"""``pyfu study`` end to end at tiny size: outputs in the issue's format, stages shared between the
rows of a seed through the stage store, and an interrupted study that continues where it stopped."""

from __future__ import annotations

import json
from collections import Counter

import pytest

from pyfu_registry.cli.main import main
from pyfu_registry.study import load_study
from pyfu_registry.study.runner import StudyRunner, run_study

from study_fixtures import write_tiny_study

@pytest.fixture(scope="session")
def tiny_study_run(tiny_root, tmp_path_factory):
    """The tiny study (three variants x two seeds) run once through the CLI."""
    folder = tmp_path_factory.mktemp("study")
    path = write_tiny_study(folder / "files", tiny_root)
    out = folder / "out"
    assert main(["study", str(path), "--out", str(out)]) == 0
    return path, out, json.loads((out / "study.json").read_text())


def test_outputs_have_the_issue_format(tiny_study_run):
    _, out, record = tiny_study_run
    assert record["complete"] is True and record["seeds"] == [0, 1]
    assert [(r["variant"], r["seed"]) for r in record["runs"]] == [
        (v, s) for s in (0, 1) for v in ("lidar only", "LF", "PyFu")]
    for run in record["runs"]:
        assert 0.0 <= run["miou"] <= 1.0 and "car" in run["per_class"]
        assert [s["name"] for s in run["stages"]] == (["lidar"] if run["variant"] == "lidar only"
                                                        else ["lidar", "camera", "fusion"])
        for stage in run["stages"]:
            assert set(stage) == {"name", "fingerprint", "reused", "checkpoint"}
            assert isinstance(stage["reused"], bool)
        assert run["source"] == ("lidar" if run["variant"] == "lidar only" else "fused")
    table = (out / "table.md").read_text()
    for text in ("| lidar only | 2 |", "| LF | 2 |", "| PyFu | 2 |", "±", "other-vehicle", "Δ vs first"):
        assert text in table
    assert (out / "study.png").stat().st_size > 1000


def test_miou_is_the_evaluation_of_the_last_stage(tiny_study_run):
    from pyfu_registry.evaluate import evaluate

    path, out, record = tiny_study_run
    study = load_study(path)
    run = record["runs"][1]  # LF, seed 0
    variant = next(v for v in study.variants if v.name == run["variant"])
    report = evaluate(variant.recipe(0, out / "x"), run["stages"][-1]["checkpoint"])
    assert report["fused"]["points"]["miou"] == pytest.approx(run["miou"])


def test_rows_of_a_seed_share_the_lidar_and_camera_stages(tiny_study_run):
    _, out, record = tiny_study_run
    trained = Counter((r["seed"], s["name"]) for r in record["runs"] for s in r["stages"] if not s["reused"])
    assert trained == {(0, "lidar"): 1, (0, "camera"): 1, (0, "fusion"): 2,
                       (1, "lidar"): 1, (1, "camera"): 1, (1, "fusion"): 2}
    for seed in (0, 1):
        lidar = {s["fingerprint"] for r in record["runs"] if r["seed"] == seed for s in r["stages"]
                 if s["name"] == "lidar"}
        assert len(lidar) == 1 and (out / "stages" / lidar.pop()).is_dir()
    fusion = [s["fingerprint"] for r in record["runs"] for s in r["stages"] if s["name"] == "fusion"]
    assert len(set(fusion)) == 4  # two variants x two seeds


class Interrupted(Exception):
    """Stands for Ctrl-C / a kill in the middle of a run."""


def _counting_train(monkeypatch, calls: list, fail_on_run: int | None = None):
    """Wrap the engine's ``train``: record the recipes it trains; optionally interrupt a run."""
    from pyfu_registry.train import engine

    real = engine.train

    def train(recipe, **kwargs):
        calls.append(recipe.name)
        if fail_on_run is not None and len(calls) == fail_on_run:
            raise Interrupted
        return real(recipe, **kwargs)

    monkeypatch.setattr(engine, "train", train)


def test_interrupted_study_continues_without_retraining(tiny_root, tmp_path, monkeypatch):
    path = write_tiny_study(tmp_path / "files", tiny_root, seeds=(0,),
                            variants={"lidar only": {"recipe": "lidar_only.yaml"}, "PyFu": {}})
    study = load_study(path)
    out = tmp_path / "out"
    calls: list = []
    _counting_train(monkeypatch, calls, fail_on_run=2)
    with pytest.raises(Interrupted):
        run_study(study, out, announce=lambda _: None)
    first = json.loads((out / "study.json").read_text())
    assert [r["variant"] for r in first["runs"]] == ["lidar only"] and first["complete"] is False

    monkeypatch.undo()
    calls.clear()
    _counting_train(monkeypatch, calls)
    lines: list[str] = []
    record = run_study(study, out, announce=lines.append)
    assert calls == ["tiny"]  # only the unfinished run trains
    assert any("lidar only seed 0" in line and "kept" in line for line in lines)
    assert record.complete and [r.variant for r in record.runs] == ["lidar only", "PyFu"]
    assert record.runs[0].to_payload() == first["runs"][0]  # the finished run is kept as it was
    # the PyFu run's lidar stage is the lidar-only run's, from the store
    assert record.runs[1].stages[0].reused and not record.runs[1].stages[1].reused
    assert record.runs[1].stages[0].fingerprint == record.runs[0].stages[0].fingerprint

    calls.clear()
    run_study(study, out, announce=lambda _: None)
    assert calls == []  # nothing left to do


def test_progress_line_and_a_changed_variant_reruns(tiny_root, tmp_path, monkeypatch):
    path = write_tiny_study(tmp_path / "files", tiny_root, seeds=(0,),
                            variants={"lidar only": {"recipe": "lidar_only.yaml"}})
    out = tmp_path / "out"
    lines: list[str] = []
    StudyRunner(load_study(path), out, lines.append).run()
    done = [line for line in lines if line.startswith("1/1 lidar only seed 0: mIoU ")]
    assert len(done) == 1 and "lidar trained" in done[0]  # one progress line per finished run
    calls: list = []
    _counting_train(monkeypatch, calls)
    run_study(load_study(path, sets=["train.stages[0].optimizer.lr=0.004"]), out, announce=lambda _: None)
    assert calls == ["tiny_lidar_only"]
    record = json.loads((out / "study.json").read_text())
    assert len(record["runs"]) == 1  # replaced, not duplicated


def test_two_studies_share_a_store(tiny_root, tmp_path):
    """``--store``: a second study's rows reuse the first study's stages (Table II after Table I)."""
    first = write_tiny_study(tmp_path / "one", tiny_root, seeds=(0,), variants={"lidar only": {"recipe": "lidar_only.yaml"}})
    second = write_tiny_study(tmp_path / "two", tiny_root, seeds=(0,), variants={"PyFu": {}})
    store = tmp_path / "store"
    assert main(["study", str(first), "--out", str(tmp_path / "out1"), "--store", str(store)]) == 0
    assert main(["study", str(second), "--out", str(tmp_path / "out2"), "--store", str(store)]) == 0
    one = json.loads((tmp_path / "out1" / "study.json").read_text())["runs"][0]["stages"]
    two = json.loads((tmp_path / "out2" / "study.json").read_text())["runs"][0]["stages"]
    assert two[0]["reused"] and two[0]["fingerprint"] == one[0]["fingerprint"]
    assert not two[1]["reused"] and not (tmp_path / "out2" / "stages").exists()
