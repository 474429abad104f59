"""The Ray executor's driver by hand, on a scripted stand-in of the ``ray`` API (submit, wait, get,
cancel; Ray's own exception classes): what each task is submitted with, the order results are
taken in, a stage retried with its dependants, a run failed for good and the rest finished, a
dependant seen failing before its upstream, the cluster left clean on an interrupt, joining a
cluster, the task bodies on stand-in training, and the one-line failure reasons.
tests/test_study_ray.py runs the same driver on a real local cluster."""

from __future__ import annotations

import re
import socket
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason='needs the ray extra: pip install -e ".[ray]"')

from pyfu_registry.errors import PyfuError  # noqa: E402
from pyfu_registry.study import load_study, ray_executor  # noqa: E402
from pyfu_registry.study.plan import plan_study  # noqa: E402
from pyfu_registry.study.ray_executor import RayOptions, RayStudy, check_reachable, failure_reason  # noqa: E402
from pyfu_registry.study.runner import recipe_sha256  # noqa: E402

from ray_fixtures import free_port  # noqa: E402
from study_fixtures import write_tiny_study  # noqa: E402


class _Ref:
    def __init__(self, kind: str, args: tuple, outcome) -> None:
        self.kind, self.args, self.outcome = kind, args, outcome

    @property
    def label(self) -> str:
        return self.args[4] if self.kind == "stage" else self.args[2]

    @property
    def attempt(self) -> int:
        return self.args[5] if self.kind == "stage" else self.args[3]


class _Remote:
    def __init__(self, fake: _Ray, function) -> None:
        kinds = {ray_executor.train_stage_task: "stage", ray_executor.evaluate_run_task: "evaluation"}
        self.fake, self.kind = fake, kinds[function]  # only the two task bodies are ever remote

    def options(self, **options) -> _Remote:
        self.fake.options[self.kind] = options
        return self

    def remote(self, *args) -> _Ref:
        return self.fake.submit(self.kind, args)


class _Ray:
    """Runs each task when it is submitted (its upstream results are ready then: the driver submits in
    topological order); ``fails`` maps (label, attempt) to the exception that attempt raises, and
    ``wait`` hands back the live results first-submitted first, or last first."""

    exceptions = ray.exceptions

    def __init__(self, fails: dict | None = None, last_first: bool = False, interrupt_at: int | None = None) -> None:
        self.fails, self.last_first, self.interrupt_at = fails or {}, last_first, interrupt_at
        self.options, self.submitted, self.cancelled, self.waits = {}, [], [], 0
        self.inited: dict | None = None
        self.resources = {"CPU": 2.0}

    def remote(self, function) -> _Remote:
        return _Remote(self, function)

    def submit(self, kind: str, args: tuple) -> _Ref:
        ref = _Ref(kind, args, None)
        self.submitted.append(ref)
        upstream = [a for a in args if isinstance(a, _Ref)]
        broken = next((u.outcome for u in upstream if isinstance(u.outcome, Exception)), None)
        error = self.fails.get((ref.label, ref.attempt))
        if broken is not None:
            ref.outcome = broken  # Ray fails a task whose argument failed with that error
        elif error is not None:
            ref.outcome = error
        elif kind == "stage":
            ref.outcome = {"name": args[1], "fingerprint": ref.label, "checkpoint": f"/store/{args[1]}.pt",
                           "reused": args[1] == "camera", "worker": "node:1", "seconds": 1.5}
        else:
            ref.outcome = {"report": {"lidar": ref.label}, "stages": [u.outcome for u in upstream],
                           "worker": "node:2", "seconds": 0.5}
        return ref

    def wait(self, refs, num_returns=1, timeout=None):
        if timeout == 0:
            return [r for r in refs if r.outcome is not None], [r for r in refs if r.outcome is None]
        self.waits += 1
        if self.interrupt_at is not None and self.waits == self.interrupt_at:
            raise KeyboardInterrupt
        chosen = refs[-1] if self.last_first else refs[0]
        return [chosen], [r for r in refs if r is not chosen]

    def get(self, ref):
        if isinstance(ref.outcome, Exception):
            raise ref.outcome
        return ref.outcome

    def cancel(self, ref) -> None:
        self.cancelled.append(ref)

    def init(self, **options) -> None:
        self.inited = options

    def cluster_resources(self) -> dict:
        return self.resources


def _task_error(error: Exception) -> Exception:
    return ray.exceptions.RayTaskError("train_stage_task", "Traceback ...", error)


@pytest.fixture(scope="module")
def plan(tiny_root, tmp_path_factory):
    """Two seeds of lidar only and PyFu: 2 lidar stages (shared), 2 camera, 2 fusion, 4 runs."""
    folder = tmp_path_factory.mktemp("ray_driver")
    study = load_study(write_tiny_study(folder / "files", tiny_root, seeds=(0, 1),
                                        variants={"lidar only": {"recipe": "lidar_only.yaml"}, "PyFu": {}}))
    todo = []
    for seed in study.seeds:
        for variant in study.variants:
            recipe = variant.recipe(seed, folder / "runs" / variant.name / str(seed))
            todo.append((variant.name, seed, recipe, recipe_sha256(recipe)))
    return plan_study(todo, folder / "store", "cpu")


def _driver(fake: _Ray, retries: int = 2, gpus: float = 0.0, address: str | None = None):
    lines: list[str] = []
    driver = RayStudy(RayOptions(address=address, cpus_per_run=1.5, gpus_per_run=gpus, retries=retries),
                      Path("/shared/store"), lines.append)
    driver.ray = fake
    return driver, lines


def _label(stages, name: str, seed: int) -> str:
    return next(n.label for n in stages.values() if n.name == name and n.recipe.train.seed == seed)


def test_every_stage_and_run_is_submitted_once_with_its_upstream_and_each_run_handed_back(plan) -> None:
    stages, runs = plan
    fake = _Ray()
    driver, lines = _driver(fake)
    handed: list = []
    assert driver.run(stages, runs, lambda run, value: handed.append((run.label, value))) == []
    assert fake.options == {"stage": {"name": "pyfu-stage", "num_cpus": 1.5, "num_gpus": 0.0, "max_retries": 0},
                            "evaluation": {"name": "pyfu-evaluation", "num_cpus": 1.5, "num_gpus": 0.0, "max_retries": 0}}
    kinds = [r.kind for r in fake.submitted]
    assert kinds == ["stage"] * 6 + ["evaluation"] * 4 and all(r.attempt == 1 for r in fake.submitted)
    by_label = {r.label: r for r in fake.submitted}
    for node in stages.values():
        ref = by_label[node.label]
        assert ref.args[:5] == (node.recipe, node.name, "/shared/store", 1.5, node.label)
        assert [a.label for a in ref.args[6:]] == [stages[u].label for u in node.upstream]
    for run in runs:
        ref = by_label[run.label]
        assert ref.args[:3] == (run.recipe, 1.5, run.label)
        assert [a.label for a in ref.args[4:]] == [stages[k].label for k in run.stages]
    assert [label for label, _ in handed] == [r.label for r in runs]
    pyfu = dict(handed)["PyFu seed 1"]
    assert [s["name"] for s in pyfu["stages"]] == ["lidar", "camera", "fusion"] and pyfu["report"] == {"lidar": "PyFu seed 1"}
    lidar = _label(stages, "lidar", 0)
    assert f"done {lidar} on node:1 in 1.5 s" in lines
    assert f"done {_label(stages, 'camera', 0)} on node:1 in 1.5 s (reused from the store)" in lines
    assert "done evaluation of PyFu seed 0 on node:2 in 0.5 s" in lines
    assert len(lines) == 10 and fake.cancelled == []


@pytest.mark.parametrize("last_first", [False, True], ids=["upstream first", "dependants first"])
def test_a_failed_stage_is_retried_with_its_dependants_and_the_study_finishes(plan, last_first) -> None:
    stages, runs = plan
    camera = _label(stages, "camera", 1)
    fake = _Ray(fails={(camera, 1): ray.exceptions.WorkerCrashedError()}, last_first=last_first)
    driver, lines = _driver(fake)
    handed: list = []
    assert driver.run(stages, runs, lambda run, value: handed.append(run.label)) == []
    assert sorted(handed) == sorted(r.label for r in runs) and len(handed) == 4
    assert f"retrying {camera} (attempt 2 of 3): its Ray worker died (WorkerCrashedError); it resumes from its last " \
           "checkpoint in the store" in lines
    again = [(r.label, r.attempt) for r in fake.submitted if r.attempt == 2]
    fusion = _label(stages, "fusion", 1)
    assert again == [(camera, 2), (fusion, 2), ("PyFu seed 1", 2)]  # the stage, then its dependants in order
    assert not any(line.startswith("retrying") and camera not in line for line in lines)


def test_a_stage_that_keeps_failing_fails_its_runs_once_and_the_others_finish(plan) -> None:
    stages, runs = plan
    fusion = _label(stages, "fusion", 0)
    boom = _task_error(ValueError("loss  is\nNaN"))
    fake = _Ray(fails={(fusion, attempt): boom for attempt in (1, 2)})
    driver, lines = _driver(fake, retries=1)
    handed: list = []
    failures = driver.run(stages, runs, lambda run, value: handed.append(run.label))
    assert failures == [f"{fusion}: ValueError: loss is NaN"]  # the run it fails is not listed again
    assert handed == ["lidar only seed 0", "lidar only seed 1", "PyFu seed 1"]
    assert f"retrying {fusion} (attempt 2 of 2): ValueError: loss is NaN; it resumes from its last checkpoint in the store" in lines
    assert f"FAILED {fusion} after 2 attempt(s): ValueError: loss is NaN" in lines
    assert sum(r.label == fusion for r in fake.submitted) == 2
    assert sum(r.label == "PyFu seed 0" for r in fake.submitted) == 2  # again with the stage's retry, not after its failure


def test_without_retries_a_failure_is_final_at_once_and_an_evaluation_retry_evaluates_again(plan) -> None:
    stages, runs = plan
    fake = _Ray(fails={("lidar only seed 1", 1): _task_error(OSError("disk full"))})
    driver, lines = _driver(fake, retries=0)
    assert driver.run(stages, runs, lambda run, value: None) == ["evaluation of lidar only seed 1: OSError: disk full"]
    assert "FAILED evaluation of lidar only seed 1 after 1 attempt(s): OSError: disk full" in lines
    assert not any(line.startswith("retrying") for line in lines)
    fake = _Ray(fails={("lidar only seed 1", 1): _task_error(OSError("disk full"))})
    driver, lines = _driver(fake, retries=1)
    assert driver.run(stages, runs, lambda run, value: None) == []
    assert "retrying evaluation of lidar only seed 1 (attempt 2 of 2): OSError: disk full; it evaluates again" in lines


def test_an_interrupt_cancels_everything_still_live_and_goes_on(plan) -> None:
    stages, runs = plan
    fake = _Ray(interrupt_at=3)
    driver, _ = _driver(fake)
    with pytest.raises(KeyboardInterrupt):
        driver.run(stages, runs, lambda run, value: None)
    assert [r.label for r in fake.cancelled] == [r.label for r in fake.submitted[2:]]


def test_joining_a_cluster_checks_its_address_and_resources(monkeypatch) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.delenv("RAY_DEDUP_LOGS", raising=False)
    fake = _Ray()
    driver, lines = _driver(fake)
    driver.connect()
    assert fake.inited == {"include_dashboard": False, "log_to_driver": True, "logging_level": "warning"}
    assert lines == ["ray: a local cluster with 2 CPU(s), 0 GPU(s); 1.5 CPU(s) and 0 GPU(s) per run"]
    import os
    assert os.environ["RAY_DEDUP_LOGS"] == "0"
    listening = socket.socket()
    listening.bind(("127.0.0.1", 0))
    listening.listen()
    address = f"127.0.0.1:{listening.getsockname()[1]}"
    monkeypatch.setenv("RAY_ADDRESS", address)
    fake.resources = {"CPU": 4.0, "GPU": 1.0}
    driver, lines = _driver(fake, gpus=1.0)
    driver.connect()
    listening.close()
    assert fake.inited == {"address": address, "log_to_driver": True, "logging_level": "warning"}
    assert lines == [f"ray: cluster at {address} with 4 CPU(s), 1 GPU(s); 1.5 CPU(s) and 1 GPU(s) per run"]
    driver, _ = _driver(fake, gpus=2.0, address="auto")
    with pytest.raises(PyfuError, match=r"^--cpus-per-run 1.5 / --gpus-per-run 2 exceed what the Ray cluster has"):
        driver.connect()
    assert fake.inited["address"] == "auto"  # --address wins over RAY_ADDRESS

    def refuse(**options):
        raise ConnectionError("no GCS")

    fake.init = refuse
    driver, _ = _driver(fake, address="auto")
    with pytest.raises(PyfuError, match="^cannot reach the Ray cluster at auto: no GCS$"):
        driver.connect()
    monkeypatch.delenv("RAY_ADDRESS")
    driver, _ = _driver(fake)
    with pytest.raises(PyfuError, match="^cannot reach the Ray cluster at a new local one: no GCS$"):
        driver.connect()


def test_an_address_must_accept_a_connection_unless_ray_resolves_it() -> None:
    for address in ("auto", "ray://head:10001", "head", "head:port"):
        check_reachable(address)
    port = free_port()  # nothing listens there
    with pytest.raises(PyfuError) as refused:
        check_reachable(f"127.0.0.1:{port}", timeout_s=2.0)
    assert str(refused.value).startswith(f"cannot reach the Ray cluster at 127.0.0.1:{port} (--address or RAY_ADDRESS): ")
    assert str(refused.value).endswith("; start one with `ray start --head` or give its address")


def test_a_failure_reason_is_one_line_naming_what_failed() -> None:
    assert failure_reason(ray, ray.exceptions.WorkerCrashedError()) == "its Ray worker died (WorkerCrashedError)"
    assert failure_reason(ray, ray.exceptions.LocalRayletDiedError()) == "its Ray worker died (LocalRayletDiedError)"
    assert failure_reason(ray, _task_error(RuntimeError("a\n  b"))) == "RuntimeError: a b"
    assert failure_reason(ray, _task_error(RuntimeError("x" * 500))) == "RuntimeError: " + "x" * 400
    assert failure_reason(ray, ray.exceptions.GetTimeoutError("slow\nto come")) == "GetTimeoutError: slow to come"
    assert failure_reason(ray, ValueError("y" * 450)) == "ValueError: " + "y" * 400


def test_the_task_bodies_train_one_stage_quietly_and_evaluate_the_last(plan, monkeypatch, capsys) -> None:
    import torch

    from pyfu_registry import evaluate
    from pyfu_registry.train import engine

    stages, runs = plan
    node = next(n for n in stages.values() if n.name == "camera")
    seen: dict = {}

    class Result:
        name, checkpoint, reused, complete, iterations, max_iterations = "camera", Path("/s/c.pt"), True, True, 4, 4
        fingerprint = type("F", (), {"digest": "abc"})()

    def train(recipe, *, stages, stage_store):
        seen.update(progress=recipe.train.progress, stages=stages, store=stage_store, threads=torch.get_num_threads())
        return [Result()]

    monkeypatch.setattr(engine, "train", train)
    threads = torch.get_num_threads()
    loud = node.recipe.model_copy(update={"train": node.recipe.train.model_copy(update={"progress": True})})
    try:
        value = ray_executor.train_stage_task(loud, "camera", "/s", 1.0, node.label, 2, {"upstream": 1})
        assert seen == {"progress": False, "stages": ["camera"], "store": "/s", "threads": 1}
        assert {k: value[k] for k in ("name", "fingerprint", "checkpoint", "reused")} == {
            "name": "camera", "fingerprint": "abc", "checkpoint": "/s/c.pt", "reused": True}
        assert value["worker"] == ray_executor.worker_name() and 0 <= value["seconds"] < 600
        assert loud.train.progress is True  # the task's quiet copy leaves the recipe as it was
        assert capsys.readouterr().err == f"[study] start {node.label} on {ray_executor.worker_name()} (attempt 2)\n"
        Result.complete, Result.iterations = False, 2
        with pytest.raises(PyfuError, match="^" + re.escape(f"{node.label}: stopped at iteration 2 of 4") + "$"):
            ray_executor.train_stage_task(node.recipe, "camera", "/s", 3.0, node.label, 1)
        assert seen["threads"] == 3
        capsys.readouterr()

        def fake_evaluate(recipe, checkpoint):
            seen.update(evaluated=checkpoint, recipe=recipe, threads=torch.get_num_threads())
            return {"fused": 1, "lidar": 2, "camera": 3}

        monkeypatch.setattr(evaluate, "evaluate", fake_evaluate)
        run = runs[1]
        stage_values = [{"checkpoint": "a"}, {"checkpoint": "b"}, {"checkpoint": "c"}]
        value = ray_executor.evaluate_run_task(run.recipe, 0.5, run.label, 1, *stage_values)
        assert seen["evaluated"] == "c" and seen["recipe"] is run.recipe and seen["threads"] == 1
        assert value["report"] == {"fused": 1, "lidar": 2} and value["stages"] == stage_values
        assert value["worker"] == ray_executor.worker_name() and 0 <= value["seconds"] < 600
        assert capsys.readouterr().err == f"[study] start evaluation of {run.label} on {ray_executor.worker_name()} (attempt 1)\n"
    finally:
        torch.set_num_threads(threads)


def test_without_ray_installed_the_executor_names_the_install_line(monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(PyfuError) as refused:
        ray_executor.require_ray()
    assert str(refused.value) == f"--executor ray needs Ray, which is not installed; {ray_executor.INSTALL}"


@pytest.mark.parametrize("resources, cpus, gpus, refused", [
    ({"CPU": 1.5}, 1.5, 0.0, False),   # exactly what the cluster has is enough
    ({}, 1.0, 0.0, True),              # a cluster without CPUs
    ({"CPU": 4.0}, 1.0, 0.5, True),    # a GPU asked of a cluster without one
    ({"CPU": 4.0, "GPU": 1.0}, 1.0, 1.0, False),
])
def test_the_resources_per_run_must_fit_the_cluster(resources, cpus, gpus, refused, monkeypatch) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    fake = _Ray()
    fake.resources = resources
    lines: list[str] = []
    driver = RayStudy(RayOptions(cpus_per_run=cpus, gpus_per_run=gpus), Path("/s"), lines.append)
    driver.ray = fake
    if refused:
        with pytest.raises(PyfuError, match=r"exceed what the Ray cluster has"):
            driver.connect()
    else:
        driver.connect()
    shown = f"{resources.get('CPU', 0):g} CPU(s), {resources.get('GPU', 0):g} GPU(s)"
    assert lines == [f"ray: a local cluster with {shown}; {cpus:g} CPU(s) and {gpus:g} GPU(s) per run"]


def test_a_refused_address_names_the_systems_reason_and_a_host_with_colons_keeps_them(monkeypatch) -> None:
    port = free_port()  # nothing listens there
    with pytest.raises(PyfuError) as refused:
        check_reachable(f"127.0.0.1:{port}", timeout_s=2.0)
    assert f"(--address or RAY_ADDRESS): Connection refused; start one" in str(refused.value)
    with pytest.raises(PyfuError, match="^cannot reach the Ray cluster at no-such-host.invalid:1:2 "):
        check_reachable("no-such-host.invalid:1:2", timeout_s=2.0)  # host "no-such-host.invalid:1", port 2


def test_only_a_ray_task_error_is_read_for_its_cause() -> None:
    class Wrapped(Exception):
        cause = ValueError("inner")

    assert failure_reason(ray, Wrapped("outer")) == "Wrapped: outer"


def test_a_dependant_seen_failing_first_does_not_break_the_final_failure(plan) -> None:
    stages, runs = plan
    fusion = _label(stages, "fusion", 0)
    boom = _task_error(ValueError("boom"))
    fake = _Ray(fails={(fusion, attempt): boom for attempt in (1, 2)}, last_first=True)
    driver, lines = _driver(fake, retries=1)
    handed: list = []
    assert driver.run(stages, runs, lambda run, value: handed.append(run.label)) == [f"{fusion}: ValueError: boom"]
    assert sorted(handed) == ["PyFu seed 1", "lidar only seed 0", "lidar only seed 1"]
