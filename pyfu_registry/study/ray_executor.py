"""``pyfu study --executor ray``: the study's stage DAG (:mod:`.plan`) as Ray tasks.

Every distinct stage is one task with ``--cpus-per-run`` / ``--gpus-per-run``; its upstream
stages' tasks are its arguments (Ray dependencies), so every stage whose upstream is done runs at
once, and a stage shared by several rows is trained once. Each (variant, seed) run is an
evaluation task depending on its stages. The stage store is the folder every worker reads and
writes; a failed task, or one whose worker died, is submitted again (at most ``retries`` times,
its dependants with it) and its stage resumes from the store's checkpoint (the engine's resume).
Ray is an optional extra (``pip install -e ".[ray]"``).
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import PyfuError
from ..recipe.schema import Recipe
from .plan import RunNode, StageNode, longest_first

INSTALL = 'pip install -e ".[ray]"  (or pip install "ray>=2.9")'

Say = Callable[[str], None]


def require_ray() -> Any:
    """The ``ray`` module, or bad input naming the install line."""
    try:
        import ray
    except ImportError:
        raise PyfuError(f"--executor ray needs Ray, which is not installed; {INSTALL}") from None
    return ray


def check_store(store: Path) -> Path:
    """The stage store of a Ray study: an absolute path (every worker must see the same folder)."""
    if not store.is_absolute():
        raise PyfuError(f"--store {store}: --executor ray needs an absolute stage-store path, a folder every Ray "
                        f"worker sees (a shared file system on a cluster), e.g. --store {store.resolve()}")
    return store


@dataclass(frozen=True)
class RayOptions:
    """Where and with what each task runs: cluster address (None: ``RAY_ADDRESS``, else a local one),
    resources per task, and how often a failed task is tried again."""

    address: str | None = None
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0
    retries: int = 2


# --- the task bodies (run on Ray workers) --------------------------------------------------------

def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _threads(cpus: float) -> None:
    import torch

    torch.set_num_threads(max(1, int(cpus)))


def train_stage_task(recipe: Recipe, stage: str, store: str, cpus: float, label: str, attempt: int,
                     *upstream: dict) -> dict:
    """Train (or reuse, or resume) one stage in the store; ``upstream`` are the results it waits for."""
    from ..train.engine import train

    _threads(cpus)
    worker, t0 = worker_name(), time.perf_counter()
    print(f"[study] start {label} on {worker} (attempt {attempt})", file=sys.stderr, flush=True)
    quiet = recipe.model_copy(update={"train": recipe.train.model_copy(update={"progress": False})})
    results = train(quiet, stages=[stage], stage_store=store)  # no bar per task: the study's bar is the driver's
    result = results[-1]
    if not result.complete:
        raise PyfuError(f"{label}: stopped at iteration {result.iterations} of {result.max_iterations}")
    return {"name": result.name, "fingerprint": result.fingerprint.digest, "checkpoint": str(result.checkpoint),
            "reused": bool(result.reused), "worker": worker, "seconds": time.perf_counter() - t0}


def evaluate_run_task(recipe: Recipe, cpus: float, label: str, attempt: int, *stages: dict) -> dict:
    """Evaluate a run's last stage (the validation split), once every stage of the run is done."""
    from ..evaluate import evaluate

    _threads(cpus)
    worker, t0 = worker_name(), time.perf_counter()
    print(f"[study] start evaluation of {label} on {worker} (attempt {attempt})", file=sys.stderr, flush=True)
    report = evaluate(recipe, stages[-1]["checkpoint"])
    return {"report": {k: report[k] for k in ("fused", "lidar") if k in report}, "stages": list(stages),
            "worker": worker, "seconds": time.perf_counter() - t0}


# --- the driver --------------------------------------------------------------------------------

@dataclass
class _Task:
    key: str
    label: str
    upstream: tuple[str, ...]
    submit: Callable[[int, list[Any]], Any]
    attempts: int = 0
    state: str = "waiting"  # waiting, running, done, failed
    value: Any = None
    error: str = ""
    downstream: list[str] = field(default_factory=list)


class RayStudy:
    """Submits the study's DAG to a Ray cluster, retries failed tasks, and hands back finished runs."""

    def __init__(self, options: RayOptions, store: Path, announce: Say) -> None:
        self.options, self.store, self.announce = options, store, announce
        self.ray = require_ray()

    def connect(self) -> None:
        """Join the cluster at ``--address`` / ``RAY_ADDRESS`` (``auto``: the one on this node), else start one."""
        ray = self.ray
        os.environ.setdefault("RAY_DEDUP_LOGS", "0")  # one progress line per task, never folded together
        address = self.options.address or os.environ.get("RAY_ADDRESS")
        if address:
            check_reachable(address)  # ray.init retries an unreachable GCS for minutes
        try:
            if address:
                ray.init(address=address, log_to_driver=True, logging_level="warning")
            else:
                ray.init(include_dashboard=False, log_to_driver=True, logging_level="warning")
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise PyfuError(f"cannot reach the Ray cluster at {address or 'a new local one'}: {error}") from None
        resources = ray.cluster_resources()
        self.announce(f"ray: {'cluster at ' + address if address else 'a local cluster'} with "
                      f"{resources.get('CPU', 0):g} CPU(s), {resources.get('GPU', 0):g} GPU(s); "
                      f"{self.options.cpus_per_run:g} CPU(s) and {self.options.gpus_per_run:g} GPU(s) per run")
        if self.options.cpus_per_run > resources.get("CPU", 0) or self.options.gpus_per_run > resources.get("GPU", 0):
            raise PyfuError(f"--cpus-per-run {self.options.cpus_per_run:g} / --gpus-per-run "
                            f"{self.options.gpus_per_run:g} exceed what the Ray cluster has ({resources})")

    def run(self, stages: dict[str, StageNode], runs: list[RunNode], on_run: Callable[[RunNode, dict], None]
            ) -> list[str]:
        """Run every task; ``on_run(run, result)`` as each run's evaluation finishes. Returns the failures."""
        ray, options = self.ray, self.options
        resources = {"num_cpus": options.cpus_per_run, "num_gpus": options.gpus_per_run, "max_retries": 0}
        train_remote = ray.remote(train_stage_task).options(name="pyfu-stage", **resources)
        eval_remote = ray.remote(evaluate_run_task).options(name="pyfu-evaluation", **resources)
        tasks: dict[str, _Task] = {}
        for key in longest_first(stages):  # the order Ray starts ready tasks in
            node = stages[key]
            tasks[key] = _Task(key, node.label, node.upstream,
                               lambda attempt, deps, node=node: train_remote.remote(
                                   node.recipe, node.name, str(self.store), options.cpus_per_run, node.label,
                                   attempt, *deps))
        by_run: dict[str, RunNode] = {}
        for run in runs:
            key = f"run:{run.variant}:{run.seed}"
            by_run[key] = run
            tasks[key] = _Task(key, f"evaluation of {run.label}", run.stages,
                               lambda attempt, deps, run=run: eval_remote.remote(
                                   run.recipe, options.cpus_per_run, run.label, attempt, *deps))
        for task in tasks.values():
            for up in task.upstream:
                tasks[up].downstream.append(task.key)
        live: dict[Any, str] = {}  # object ref -> task key (current attempts only)
        current: dict[str, Any] = {}

        def submit(key: str) -> None:
            task = tasks[key]
            task.attempts += 1
            task.state = "running"
            ref = task.submit(task.attempts, [current[u] for u in task.upstream])
            current[key] = ref
            live[ref] = key

        def descendants(key: str) -> list[str]:
            order, todo = [], list(tasks[key].downstream)
            while todo:
                k = todo.pop(0)
                if k not in order:
                    order.append(k)
                    todo += tasks[k].downstream
            return [k for k in tasks if k in order]  # submission (topological) order

        for key in tasks:
            submit(key)
        try:
            self._wait_all(tasks, by_run, live, current, submit, descendants, on_run)
        except BaseException:
            for ref in list(live):  # Ctrl-C or a driver error: leave nothing queued or running on the cluster
                try:
                    ray.cancel(ref)
                except Exception:  # noqa: BLE001, S110 - finished meanwhile, or the cluster is gone
                    pass
            raise
        return [f"{t.label}: {t.error}" for t in tasks.values() if t.state == "failed" and t.error]

    def _wait_all(self, tasks: dict[str, _Task], by_run: dict[str, RunNode], live: dict[Any, str],
                  current: dict[str, Any], submit: Callable[[str], None], descendants: Callable[[str], list[str]],
                  on_run: Callable[[RunNode, dict], None]) -> None:
        """Take each finished task as it comes: record it, or retry or fail it (:meth:`_failed`)."""
        ray = self.ray
        while live:
            ready, _ = ray.wait(list(live), num_returns=1)
            ref = ready[0]
            key = live.pop(ref)
            task = tasks[key]
            try:
                task.value = ray.get(ref)
            except ray.exceptions.RayError as error:
                self._failed(task, error, tasks, current, live, submit, descendants)
                continue
            task.state = "done"
            value = task.value
            self.announce(f"done {task.label} on {value['worker']} in {value['seconds']:.1f} s"
                          + (" (reused from the store)" if value.get("reused") else ""))
            if key in by_run:
                on_run(by_run[key], value)

    def _failed(self, task: _Task, error: Exception, tasks: dict[str, _Task], current: dict[str, Any],
                live: dict[Any, str], submit: Callable[[str], None], descendants: Callable[[str], list[str]]) -> None:
        """A task failed: a dependant of a failed upstream waits for that one's retry; its own failure
        is tried again (with its dependants) until ``retries`` are spent, then recorded."""
        ray = self.ray
        for up in task.upstream:
            if tasks[up].state == "failed" or _errored(ray, current[up]):
                task.state = "waiting"  # resubmitted with its upstream, or blocked by it
                return
        reason = failure_reason(ray, error)
        if task.attempts <= self.options.retries:
            how = "evaluates again" if task.key.startswith("run:") else "resumes from its last checkpoint in the store"
            self.announce(f"retrying {task.label} (attempt {task.attempts + 1} of {self.options.retries + 1}): "
                          f"{reason}; it {how}")
            submit(task.key)
            for key in descendants(task.key):
                old = current.get(key)
                live.pop(old, None)
                submit(key)
            return
        task.state, task.error = "failed", reason
        self.announce(f"FAILED {task.label} after {task.attempts} attempt(s): {reason}")
        for key in descendants(task.key):
            tasks[key].state = "failed"
            live.pop(current.get(key), None)


def check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """A ``host:port`` cluster address must accept a connection (``auto`` and ``ray://`` are left to Ray)."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        raise PyfuError(f"cannot reach the Ray cluster at {address} (--address or RAY_ADDRESS): "
                        f"{error.strerror or error}; start one with `ray start --head` or give its address") from None


def _errored(ray: Any, ref: Any) -> bool:
    """True when ``ref`` is finished and holds an error."""
    done, _ = ray.wait([ref], timeout=0)
    if not done:
        return False
    try:
        ray.get(ref)
    except ray.exceptions.RayError:
        return True
    return False


def failure_reason(ray: Any, error: Exception) -> str:
    """One line: the worker died, or the task's own exception (type and message)."""
    exceptions = ray.exceptions
    if isinstance(error, (exceptions.WorkerCrashedError, getattr(exceptions, "NodeDiedError", ()),
                          getattr(exceptions, "LocalRayletDiedError", ()))):
        return f"its Ray worker died ({type(error).__name__})"
    cause = getattr(error, "cause", None)
    if isinstance(error, exceptions.RayTaskError) and cause is not None:
        text = " ".join(str(cause).split())
        return f"{type(cause).__name__}: {text[:400]}"
    return f"{type(error).__name__}: {' '.join(str(error).split())[:400]}"
