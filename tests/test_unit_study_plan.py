"""A study's DAG by hand on the tiny study: which stages its runs share, each stage's upstream,
the runs that need it, the labels progress lines print, and the submission order (upstream
first, the most work first within a depth)."""

from __future__ import annotations

from pathlib import Path

import torch

from pyfu_registry.graph import build_model
from pyfu_registry.study import load_study
from pyfu_registry.study.plan import StageNode, longest_first, plan_study, stage_cost

from study_fixtures import write_tiny_study


def _plan(tmp_path: Path, seeds=(0, 1)):
    study = load_study(write_tiny_study(tmp_path / "s", tmp_path / "data", seeds=seeds))
    runs = [(v.name, seed, v.recipe(seed, tmp_path / "out" / v.name / str(seed)), f"sha-{v.name}-{seed}")
            for seed in study.seeds for v in study.variants]
    return plan_study(runs, tmp_path / "store", "cpu")


def test_runs_of_a_seed_share_their_lidar_and_camera_stages(tmp_path: Path) -> None:
    stages, runs = _plan(tmp_path)
    assert [(r.label, r.sha) for r in runs] == [("lidar only seed 0", "sha-lidar only-0"), ("LF seed 0", "sha-LF-0"),
                                                ("PyFu seed 0", "sha-PyFu-0"), ("lidar only seed 1", "sha-lidar only-1"),
                                                ("LF seed 1", "sha-LF-1"), ("PyFu seed 1", "sha-PyFu-1")]
    assert [n.name for n in stages.values()] == ["lidar", "camera", "fusion", "fusion"] * 2
    lidar, camera, late, pyfu = list(stages.values())[:4]
    assert lidar.runs == ["lidar only seed 0", "LF seed 0", "PyFu seed 0"] and camera.runs == ["LF seed 0", "PyFu seed 0"]
    assert (lidar.upstream, camera.upstream, late.upstream, pyfu.upstream) == ((), (lidar.key,), (camera.key,), (camera.key,))
    assert runs[0].stages == (lidar.key,) and runs[2].stages == (lidar.key, camera.key, pyfu.key)
    assert late.key != pyfu.key and late.runs == ["LF seed 0"]
    assert lidar.label == f"stage lidar {lidar.key[:10]} (lidar only seed 0, LF seed 0, PyFu seed 0)"


def test_a_stage_started_from_init_from_has_no_upstream_stage(tmp_path: Path) -> None:
    study = load_study(write_tiny_study(tmp_path / "s", tmp_path / "data", seeds=(0,)))
    checkpoint = tmp_path / "start.pt"
    pyfu = study.variants[2]
    recipe = pyfu.recipe(0, tmp_path / "out")
    stages = [s.model_copy(update={"init_from": str(checkpoint)}) if s.name == "camera" else s for s in recipe.train.stages]
    recipe = recipe.model_copy(update={"train": recipe.train.model_copy(update={"stages": stages})})
    nodes, _ = plan_study([("PyFu", 0, recipe, "sha")], tmp_path / "store", "cpu")
    lidar, camera, fusion = nodes.values()
    assert camera.upstream == () and fusion.upstream == (camera.key,)


def test_a_stages_cost_is_iterations_times_batch_times_its_models_parameters(tmp_path: Path) -> None:
    stages, _ = _plan(tmp_path, seeds=(0,))
    fusion = list(stages.values())[3]
    config = next(s for s in fusion.recipe.train.stages if s.name == "fusion")
    parameters = sum(p.numel() for p in build_model(fusion.recipe).parameters())
    counted: dict[str, int] = {}
    assert stage_cost(fusion, counted) == config.iterations * config.batch_size * parameters
    assert list(counted.values()) == [parameters]
    counted[next(iter(counted))] = 1  # the count of a model section is reused, not built again
    assert stage_cost(fusion, counted) == config.iterations * config.batch_size
    assert torch.empty(0).device.type == "cpu"


def test_submission_order_is_by_depth_then_the_most_work_first(tmp_path: Path) -> None:
    stages, _ = _plan(tmp_path)
    order = longest_first(stages)
    names = [stages[k].name for k in order]
    assert names == ["lidar", "lidar", "camera", "camera", "fusion", "fusion", "fusion", "fusion"]
    costs = [stage_cost(stages[k]) for k in order]
    assert costs[:2] == sorted(costs[:2], reverse=True) and costs[2:4] == sorted(costs[2:4], reverse=True)
    fused = [k for k in order if stages[k].name == "fusion"]
    assert [stage_cost(stages[k]) for k in fused] == sorted((stage_cost(stages[k]) for k in fused), reverse=True)


def test_depth_not_cost_decides_across_levels(monkeypatch) -> None:
    import pyfu_registry.study.plan as plan

    nodes = {"a": StageNode("a", "lidar", None, ()), "b": StageNode("b", "camera", None, ("a",)),
             "c": StageNode("c", "lidar", None, ())}
    costs = {"a": 1, "b": 100, "c": 5}
    monkeypatch.setattr(plan, "stage_cost", lambda node, parameters=None: costs[node.key])
    assert plan.longest_first(nodes) == ["c", "a", "b"]  # b costs most but waits for a


def test_stage_keys_are_the_fingerprints_for_the_device_type_given(tmp_path: Path) -> None:
    from pyfu_registry.train.fingerprint import stage_fingerprint

    study = load_study(write_tiny_study(tmp_path / "s", tmp_path / "data", seeds=(0,)))
    recipe = study.variants[2].recipe(0, tmp_path / "out")
    cpu, _ = plan_study([("PyFu", 0, recipe, "sha")], tmp_path / "store", "cpu")
    cuda, runs = plan_study([("PyFu", 0, recipe, "sha")], tmp_path / "store", "cuda")
    assert set(cpu).isdisjoint(cuda) and runs[0].recipe is recipe
    assert list(cuda)[0] == stage_fingerprint(recipe, 0, {}, device_type="cuda").digest


def test_each_model_section_is_counted_once_and_no_weights_are_read(tmp_path: Path, monkeypatch) -> None:
    import importlib

    assembler = importlib.import_module("pyfu_registry.graph.assemble")  # the package exports the function too
    stages, _ = _plan(tmp_path)
    built = []
    real = assembler.assemble
    monkeypatch.setattr(assembler, "assemble", lambda plan, load_checkpoints=True: (
        built.append(load_checkpoints), real(plan, load_checkpoints=load_checkpoints))[1])
    longest_first(stages)
    assert built == [False, False, False]  # lidar only, LF and PyFu: three model sections over 8 stages
