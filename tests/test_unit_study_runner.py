"""The study runner by hand, with stand-ins for training and evaluation (tests/test_study_run.py
trains for real): the order runs go in, what is recorded after each, the progress lines, what a
rerun keeps, the stage store, the Ray path's bookkeeping (which run trained a shared stage, wall
time, study order, failures) on a stand-in executor, and the helpers' values."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

from pyfu_registry import locks
from pyfu_registry.errors import PyfuError
from pyfu_registry.recipe.plugin_ref import PluginRef
from pyfu_registry.study import load_study, ray_executor, runner
from pyfu_registry.study.plan import run_stage_keys
from pyfu_registry.study.records import RunRecord, StageRecord, StudyRecord
from pyfu_registry.study.report import format_table, summarize
from pyfu_registry.study.runner import (
    MIOU_AREA, StudyRunFailed, StudyRunner, ray_device_type, recipe_sha256, run_record, run_study, slug,
)

from study_fixtures import write_tiny_study


@dataclass
class _Fingerprint:
    digest: str


@dataclass
class _Result:
    name: str
    fingerprint: _Fingerprint
    reused: bool
    checkpoint: Path


class _Training:
    """Stand-in ``train`` and ``evaluate``: a stage is "trained" once per (stage, seed, recipe) into
    the store (its checkpoint a file there) and reused after; the evaluation's mIoU encodes the run."""

    def __init__(self, out: Path) -> None:
        self.out, self.trained, self.calls, self.evaluated = out, set(), [], []

    def train(self, recipe, *, stage_store):
        assert Path(self.out).resolve() in locks._HELD  # the study folder is locked while it runs
        recorded = json.loads((self.out / "study.json").read_text())["runs"] if (self.out / "study.json").exists() else []
        self.calls.append((recipe.name, recipe.train.seed, Path(recipe.train.out_dir), Path(stage_store), len(recorded)))
        results = []
        for stage in recipe.train.stages:
            key = f"{stage.name}-{recipe.train.seed}" + ("" if stage.name != "fusion" else f"-{recipe.name}")
            checkpoint = Path(stage_store) / key / "last.pt"
            checkpoint.parent.mkdir(parents=True, exist_ok=True)
            checkpoint.write_bytes(b"weights")
            results.append(_Result(stage.name, _Fingerprint(key), key in self.trained, checkpoint))
            self.trained.add(key)
        return results

    def evaluate(self, recipe, checkpoint):
        self.evaluated.append((recipe.name, checkpoint))
        miou = 0.1 * (1 + recipe.train.seed) + (0.05 if recipe.model.fusion is not None else 0.0)
        points = {"points": {"miou": miou, "per_class": {"car": miou / 2}}}
        return {"lidar": points, **({"fused": points} if recipe.model.camera_backbone is not None else {})}


@pytest.fixture
def study_path(tiny_root, tmp_path) -> Path:
    return write_tiny_study(tmp_path / "files", tiny_root, seeds=(0, 1),
                            variants={"lidar only": {"recipe": "lidar_only.yaml"}, "PyFu v2": {}})


@pytest.fixture
def stand_in(monkeypatch, tmp_path) -> _Training:
    from pyfu_registry import evaluate
    from pyfu_registry.train import engine

    training = _Training(tmp_path / "out")
    monkeypatch.setattr(engine, "train", training.train)
    monkeypatch.setattr(evaluate, "evaluate", training.evaluate)
    return training


def test_a_local_study_trains_each_run_in_seed_order_and_records_each_at_once(study_path, stand_in, tmp_path) -> None:
    out = tmp_path / "out"
    study = load_study(study_path)
    lines: list[str] = []
    record = StudyRunner(study, out, lines.append).run()
    store = out / "stages"
    assert [c[:2] for c in stand_in.calls] == [("tiny_lidar_only", 0), ("tiny", 0), ("tiny_lidar_only", 1), ("tiny", 1)]
    assert [c[2] for c in stand_in.calls] == [out / "runs" / "lidar_only" / "seed-0", out / "runs" / "PyFu_v2" / "seed-0",
                                              out / "runs" / "lidar_only" / "seed-1", out / "runs" / "PyFu_v2" / "seed-1"]
    assert {c[3] for c in stand_in.calls} == {store}
    assert [c[4] for c in stand_in.calls] == [0, 1, 2, 3]  # each run is in study.json before the next starts
    assert stand_in.evaluated == [("tiny_lidar_only", str(store / "lidar-0" / "last.pt")),
                                  ("tiny", str(store / "fusion-0-tiny" / "last.pt")),
                                  ("tiny_lidar_only", str(store / "lidar-1" / "last.pt")),
                                  ("tiny", str(store / "fusion-1-tiny" / "last.pt"))]
    assert record.complete and [(r.variant, r.seed, r.source) for r in record.runs] == [
        ("lidar only", 0, "lidar"), ("PyFu v2", 0, "fused"), ("lidar only", 1, "lidar"), ("PyFu v2", 1, "fused")]
    assert [round(r.miou, 6) for r in record.runs] == [0.1, 0.15, 0.2, 0.25]
    assert record.runs[1].per_class == {"car": pytest.approx(0.075)}
    assert [[(s.name, s.reused) for s in r.stages] for r in record.runs[:2]] == [
        [("lidar", False)], [("lidar", True), ("camera", False), ("fusion", False)]]
    assert record.runs[1].stages[2] == StageRecord("fusion", "fusion-0-tiny", False, str(store / "fusion-0-tiny" / "last.pt"))
    assert record.runs[0].recipe_sha256 == recipe_sha256(study.variants[0].recipe(0, out / "runs" / "lidar_only" / "seed-0"))
    saved = json.loads((out / "study.json").read_text())
    assert saved == record.to_payload() and saved["stage_store"] == str(store) and saved["complete"] is True
    assert saved["name"] == "tiny_study" and saved["study_file"] == str(study_path) and saved["variants"] == ["lidar only", "PyFu v2"]
    rows = summarize(record.runs, record.variants, [0, 1], list(study.classes))
    assert (out / "table.md").read_text() == format_table("tiny_study", rows, list(study.classes), [0, 1])
    assert (out / "study.png").stat().st_size > 1000
    starts = [line for line in lines if ": stages " in line]
    assert starts == ["lidar only seed 0: stages lidar", "PyFu v2 seed 0: stages lidar, camera, fusion",
                      "lidar only seed 1: stages lidar", "PyFu v2 seed 1: stages lidar, camera, fusion"]
    done = [line for line in lines if ": stages " not in line]
    assert len(done) == 4
    assert re.fullmatch(rf"2/4 PyFu v2 seed 0: mIoU 15\.0 {re.escape(MIOU_AREA)} \(fused; lidar reused, camera trained, "
                        r"fusion trained\) in \d+ s, study \d+ s", done[1]), done[1]
    assert done[2].startswith(f"3/4 lidar only seed 1: mIoU 20.0 {MIOU_AREA} (lidar; lidar trained) in ")
    assert all(int(n) < 600 for line in done for n in re.findall(r"(\d+) s", line))  # seconds, not a clock reading
    assert all(0 <= r.wall_s < 600 for r in record.runs)


def test_the_study_folder_is_locked_by_name_and_the_picture_is_titled_with_the_study(
        study_path, stand_in, tmp_path, monkeypatch) -> None:
    from contextlib import contextmanager

    held, drawn = [], []
    real_lock, real_plot = locks.folder_lock, runner.plot_study

    @contextmanager
    def lock(folder, what="output folder", **options):
        held.append((Path(folder), what))
        with real_lock(folder, what, **options):
            yield folder

    monkeypatch.setattr(locks, "folder_lock", lock)
    monkeypatch.setattr(runner, "plot_study", lambda name, *args: drawn.append(name) or real_plot(name, *args))
    run_study(load_study(study_path, seeds=[0]), tmp_path / "out", announce=lambda _: None)
    assert held == [(tmp_path / "out", "study folder (--out)")] and drawn == ["tiny_study"]


def test_a_rerun_keeps_finished_runs_and_trains_a_run_whose_checkpoint_is_gone(study_path, stand_in, tmp_path) -> None:
    out = tmp_path / "out"
    study = load_study(study_path)
    first = run_study(study, out, announce=lambda _: None)
    stand_in.calls.clear()
    lines: list[str] = []
    again = run_study(study, out, announce=lines.append)
    assert stand_in.calls == [] and again.runs == first.runs and again.complete
    assert lines == [f"{i}/4 {v} seed {s}: mIoU {m} {MIOU_AREA} (finished earlier, kept)"
                     for i, (v, s, m) in enumerate([("lidar only", 0, "10.0"), ("PyFu v2", 0, "15.0"),
                                                    ("lidar only", 1, "20.0"), ("PyFu v2", 1, "25.0")], start=1)]
    Path(first.runs[3].stages[2].checkpoint).unlink()
    stand_in.trained.discard("fusion-1-tiny")
    run_study(study, out, announce=lambda _: None)
    assert [c[:2] for c in stand_in.calls] == [("tiny", 1)]


def test_a_given_store_holds_the_stages_and_is_recorded(study_path, stand_in, tmp_path) -> None:
    store = tmp_path / "shared"
    record = run_study(load_study(study_path, seeds=[3]), tmp_path / "out", announce=lambda _: None, store=store)
    assert {c[3] for c in stand_in.calls} == {store} and record.stage_store == str(store)
    assert not (tmp_path / "out" / "stages").exists() and (store / "lidar-3" / "last.pt").is_file()
    assert StudyRunner(load_study(study_path), tmp_path / "o2").store == tmp_path / "o2" / "stages"
    assert StudyRunner(load_study(study_path), tmp_path / "o2", store=str(store)).store == store
    assert StudyRunner(load_study(study_path), tmp_path / "o2").json_path == tmp_path / "o2" / "study.json"


def test_the_recipe_digest_leaves_out_where_and_how_loudly_a_run_goes(study_path, tmp_path) -> None:
    recipe = load_study(study_path).variants[1].recipe(0, tmp_path / "a")
    digest = recipe_sha256(recipe)
    assert re.fullmatch(r"[0-9a-f]{64}", digest)
    quiet = recipe.model_copy(update={"train": recipe.train.model_copy(update={
        "out_dir": str(tmp_path / "b"), "progress": not recipe.train.progress, "log_every": 7, "loggers": []})})
    assert recipe_sha256(quiet) == digest
    assert recipe.train.out_dir == str(tmp_path / "a")  # the recipe itself is left as it was
    logged = recipe.model_copy(update={"train": recipe.train.model_copy(update={"loggers": [PluginRef(name="mlflow")]})})
    assert recipe_sha256(logged) == digest
    backbone = recipe.model.lidar_backbone
    reordered = recipe.model_copy(update={"model": recipe.model.model_copy(update={"lidar_backbone": backbone.model_copy(
        update={"params": dict(reversed(list(backbone.params.items())))})})})
    assert len(backbone.params) > 1 and list(reordered.model.lidar_backbone.params) != list(backbone.params)
    assert recipe_sha256(reordered) == digest  # the same recipe written in another key order
    seed = recipe.model_copy(update={"train": recipe.train.model_copy(update={"seed": 9})})
    assert recipe_sha256(seed) != digest
    other = load_study(study_path, sets=["train.stages[0].optimizer.lr=0.004"]).variants[1].recipe(0, tmp_path / "a")
    assert recipe_sha256(other) != digest


@pytest.mark.parametrize("name, folder", [("PFB+PFH 2xIRB", "PFB+PFH_2xIRB"), ("lidar only", "lidar_only"),
                                          (" a/b ", "a_b"), ("v1.2-x_y", "v1.2-x_y"), ("///", "variant"), ("", "variant"),
                                          ("XL model X", "XL_model_X"), ("XX", "XX")])
def test_a_variant_name_becomes_a_folder_name(name, folder) -> None:
    assert slug(name) == folder


def test_a_run_record_takes_the_fused_points_else_the_lidars() -> None:
    stages = [StageRecord("lidar", "f", False, "c")]
    fused = {"fused": {"points": {"miou": 0.5, "per_class": {"car": 0.25}}}, "lidar": {"points": {"miou": 0.1, "per_class": {}}}}
    assert run_record("PyFu", 2, stages, fused, "sha", 12.345) == RunRecord("PyFu", 2, stages, 0.5, {"car": 0.25}, "fused", "sha", 12.3)
    lidar = {"fused": None, "lidar": {"points": {"miou": 0.1, "per_class": {"road": 0.2}}}}
    assert run_record("lidar only", 0, stages, lidar, "s", 1.0) == RunRecord("lidar only", 0, stages, 0.1, {"road": 0.2}, "lidar", "s", 1.0)
    assert run_record("x", 0, stages, {"lidar": {"points": {"miou": 1, "per_class": {}}}}, "s", 0.0).source == "lidar"


def test_ray_tasks_train_on_cuda_only_with_gpus(study_path, tmp_path) -> None:
    recipe = load_study(study_path).variants[0].recipe(0, tmp_path)

    def on(device: str):
        return recipe.model_copy(update={"train": recipe.train.model_copy(update={"device": device})})

    assert [ray_device_type(on("auto"), 0.0), ray_device_type(on("auto"), 0.5), ray_device_type(on("cpu"), 1.0),
            ray_device_type(on("cuda"), 0.0), ray_device_type(on("cuda:1"), 0.0)] == ["cpu", "cuda", "cpu", "cuda", "cuda"]


def test_progress_goes_to_standard_error_marked_as_the_studys(capsys) -> None:
    runner.say("3/4 done")
    captured = capsys.readouterr()
    assert captured.err == "[study] 3/4 done\n" and captured.out == ""


class _Executor:
    """Stand-in :class:`RayStudy`: hands back the runs in reverse order with stage results, or fails."""

    made: list = []
    #: What the next executors' run reports as failed, or raises (set by _ray_study).
    failures: list[str] = []
    raises: BaseException | None = None

    def __init__(self, options, store, announce) -> None:
        self.options, self.store, self.announce, self.events = options, store, announce, []
        self.ray = self
        _Executor.made.append(self)

    def connect(self) -> None:
        self.events.append("connect")

    def shutdown(self) -> None:
        self.events.append("shutdown")

    def run(self, stages, runs, on_run):
        self.events.append(("run", list(stages), [r.label for r in runs]))
        if self.raises is not None:
            raise self.raises
        for run in reversed(runs):
            value = {"seconds": 2.0, "report": {"fused": {"points": {"miou": 0.5, "per_class": {"car": 0.5}}}},
                     "stages": [{"name": stages[k].name, "fingerprint": k, "checkpoint": f"/store/{k[:6]}.pt",
                                 "reused": stages[k].name == "camera", "seconds": 10.0} for k in run.stages]}
            on_run(run, value)
        return self.failures


@pytest.fixture
def on_ray(monkeypatch):
    _Executor.made, _Executor.failures, _Executor.raises = [], [], None
    monkeypatch.setattr(ray_executor, "RayStudy", _Executor)
    return _Executor


def _ray_study(study_path, tmp_path, executor, failures=(), raises=None, announce=None):
    executor.failures, executor.raises = list(failures), raises
    return run_study(load_study(study_path), tmp_path / "out", announce=announce or (lambda _: None),
                     store=tmp_path / "store", ray=ray_executor.RayOptions(cpus_per_run=1.0))


def test_the_ray_path_records_which_run_trained_each_shared_stage_in_study_order(study_path, tmp_path, on_ray) -> None:
    lines: list[str] = []
    record = _ray_study(study_path, tmp_path, on_ray, announce=lines.append)
    finished = [line for line in lines if "mIoU" in line]
    executor = on_ray.made[0]
    assert executor.store == tmp_path / "store" and executor.options.cpus_per_run == 1.0
    assert executor.announce == lines.append
    assert executor.events[0] == "connect" and executor.events[-1] == "shutdown"
    _, stage_keys, labels = executor.events[1]
    assert labels == ["lidar only seed 0", "PyFu v2 seed 0", "lidar only seed 1", "PyFu v2 seed 1"]
    assert len(stage_keys) == 2 + 2 * 2  # a lidar stage per seed (shared), a camera and a fusion stage per seed
    assert [(r.variant, r.seed) for r in record.runs] == [("lidar only", 0), ("PyFu v2", 0), ("lidar only", 1), ("PyFu v2", 1)]
    lidar_only, pyfu = record.runs[0], record.runs[1]
    # The runs came back last first: the PyFu run did not train the lidar stage (lidar only, first in study order, did).
    assert [(s.name, s.reused) for s in pyfu.stages] == [("lidar", True), ("camera", True), ("fusion", False)]
    assert [(s.name, s.reused) for s in lidar_only.stages] == [("lidar", False)]
    assert pyfu.wall_s == 12.0 and lidar_only.wall_s == 12.0  # evaluation + the stages it trained
    assert pyfu.stages[0].checkpoint.startswith("/store/") and pyfu.miou == 0.5 and pyfu.source == "fused"
    assert pyfu.stages[0].fingerprint == lidar_only.stages[0].fingerprint
    recipe = load_study(study_path).variants[1].recipe(0, tmp_path / "out" / "runs" / "PyFu_v2" / "seed-0")
    keys = [key for _, key in run_stage_keys(recipe, tmp_path / "store", "cpu")]
    assert [s.fingerprint for s in pyfu.stages] == keys and set(keys) <= set(stage_keys)  # planned for the CPU
    seconds = [int(re.search(r"study (\d+) s$", line).group(1)) for line in finished]
    assert all(0 <= s < 600 for s in seconds)
    saved = json.loads((tmp_path / "out" / "study.json").read_text())
    assert saved["complete"] and [(r["variant"], r["seed"]) for r in saved["runs"]] == [
        ("lidar only", 0), ("PyFu v2", 0), ("lidar only", 1), ("PyFu v2", 1)]
    assert (tmp_path / "out" / "table.md").is_file()
    assert finished[0].startswith(f"PyFu v2 seed 1: mIoU 50.0 {MIOU_AREA} (fused; lidar reused, camera reused, fusion trained), study ")
    assert len(finished) == 4


def test_the_ray_path_names_the_failed_runs_after_recording_the_rest_and_always_leaves_the_cluster(
        study_path, tmp_path, on_ray) -> None:
    with pytest.raises(StudyRunFailed) as failed:
        _ray_study(study_path, tmp_path, on_ray, failures=["stage lidar abc: boom", "evaluation of x: bang"])
    assert str(failed.value) == ("run(s) of the study failed (the finished ones are in study.json; rerun to continue):\n"
                                 "- stage lidar abc: boom\n- evaluation of x: bang")
    saved = json.loads((tmp_path / "out" / "study.json").read_text())
    assert len(saved["runs"]) == 4 and not saved["complete"]
    assert on_ray.made[0].events[-1] == "shutdown"
    with pytest.raises(KeyboardInterrupt):
        _ray_study(study_path, tmp_path / "again", on_ray, raises=KeyboardInterrupt())
    assert on_ray.made[1].events[-1] == "shutdown"


def test_the_ray_path_needs_an_absolute_store_and_skips_finished_runs(study_path, tmp_path, on_ray, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(PyfuError, match=r"^--store store: --executor ray needs an absolute stage-store path"):
        run_study(load_study(study_path), tmp_path / "out", announce=lambda _: None, store=Path("store"),
                  ray=ray_executor.RayOptions())
    assert on_ray.made == []
    _ray_study(study_path, tmp_path, on_ray)
    (tmp_path / "ckpt.pt").write_bytes(b"w")
    record = StudyRecord("tiny_study", str(study_path), [0, 1], ["lidar only", "PyFu v2"], str(tmp_path / "store"),
                         [RunRecord.from_payload(r) for r in json.loads((tmp_path / "out" / "study.json").read_text())["runs"]])
    for run in record.runs:
        record.replace(RunRecord.from_payload({**run.to_payload(), "stages": [
            {**s.__dict__, "checkpoint": str(tmp_path / "ckpt.pt")} for s in run.stages]}))
    record.write(tmp_path / "out" / "study.json")
    _ray_study(study_path, tmp_path, on_ray)
    assert len(on_ray.made) == 1  # every run finished: no cluster is joined


def test_the_ray_path_shows_one_bar_of_the_studys_runs_and_plans_for_the_first_runs_device(
        study_path, tmp_path, on_ray, capsys) -> None:
    _ray_study(study_path, tmp_path, on_ray)
    bar = capsys.readouterr().err
    assert "study tiny_study: 100%" in bar and "4/4" in bar and "5/4" not in bar and "run/s" in bar
    mixed = write_tiny_study(tmp_path / "mixed", Path(load_study(study_path).variants[0].recipe(0, tmp_path).data.root),
                             seeds=(0,), variants={"lidar only": {"recipe": "lidar_only.yaml"},
                                                   "PyFu v2": {"set": {"train.device": "cuda"}}})
    record = _ray_study(mixed, tmp_path / "m", on_ray)
    pyfu = load_study(mixed).variants[1].recipe(0, tmp_path / "m" / "out" / "runs" / "PyFu_v2" / "seed-0")
    keys = [key for _, key in run_stage_keys(pyfu, tmp_path / "m" / "store", "cpu")]
    assert [s.fingerprint for s in record.runs[1].stages] == keys  # the first run's device (auto, no GPU): the CPU


def test_a_cluster_that_cannot_be_joined_is_the_error_and_it_is_still_shut_down(
        study_path, tmp_path, on_ray, monkeypatch) -> None:
    def refuse(self):
        raise PyfuError("cannot reach the Ray cluster at auto: no GCS")

    monkeypatch.setattr(on_ray, "connect", refuse)
    with pytest.raises(PyfuError, match="^cannot reach the Ray cluster at auto: no GCS$"):
        _ray_study(study_path, tmp_path, on_ray)
    assert on_ray.made[0].events == ["shutdown"]


def test_the_ray_path_keeps_runs_of_variants_no_longer_in_the_study_ahead_of_its_own(study_path, tmp_path, on_ray) -> None:
    out = tmp_path / "out"
    out.mkdir()
    old = RunRecord("dropped", 0, [StageRecord("lidar", "f", False, str(tmp_path / "gone.pt"))], 0.3, {}, "lidar", "s", 1.0)
    StudyRecord("tiny_study", str(study_path), [0], ["dropped"], str(tmp_path / "store"), [old]).write(out / "study.json")
    record = _ray_study(study_path, tmp_path, on_ray)
    assert [(r.variant, r.seed) for r in record.runs] == [
        ("dropped", 0), ("lidar only", 0), ("PyFu v2", 0), ("lidar only", 1), ("PyFu v2", 1)]
