"""Run a study: every (seed, variant) trains its recipe's stages, then the validation split is
evaluated; ``study.json`` is rewritten after each run, so an interrupted study continues.

Stages live in the study's stage store, ``OUT/stages/<fingerprint>/`` (the training engine's
``stage_store``): a stage whose fingerprint is finished there is reused, so the rows of a table
share the lidar and camera stages of their seed and only the fusion stages differ; an
unfinished one resumes from its last checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..recipe.schema import Recipe
from .records import RunRecord, StageRecord, StudyRecord, read_runs, write_text_atomic
from .report import format_table, plot_study, summarize
from .schema import Study, Variant

if TYPE_CHECKING:
    from .plan import RunNode
    from .ray_executor import RayOptions

Say = Callable[[str], None]


class StudyRunFailed(Exception):
    """Runs of the study failed for good (after their retries); the finished ones are recorded."""


def say(message: str) -> None:
    from tqdm import tqdm

    tqdm.write(f"[study] {message}", file=sys.stderr)  # above the study's bar, when one is shown
    sys.stderr.flush()


def recipe_sha256(recipe: Recipe) -> str:
    """Digest of the resolved recipe without what only says where and how loudly it runs: a study
    reruns a recorded (variant, seed) when its recipe changed. Not a stage fingerprint."""
    data = recipe.model_dump(mode="json")
    for key in ("out_dir", "progress", "log_every", "loggers"):
        data["train"].pop(key, None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode("utf-8")).hexdigest()


def slug(name: str) -> str:
    """A variant name as a folder name (``PFB+PFH 2xIRB`` -> ``PFB+PFH_2xIRB``)."""
    return re.sub(r"[^A-Za-z0-9+._-]+", "_", name).strip("_") or "variant"


#: Where a study run's mIoU is measured (the fused prediction, or the lidar backbone's without fusion).
MIOU_AREA = "on points (kNN) of the overlap crop"


@dataclass
class StudyRunner:
    """Runs the study's missing runs into ``out`` and writes ``study.json``, ``table.md``, ``study.png``."""

    study: Study
    out: Path
    announce: Say = say
    #: The stage store (default ``OUT/stages``); studies that share one reuse each other's stages.
    store: Path | None = None
    #: Run the stages as Ray tasks with these options (None: one after another in this process).
    ray: RayOptions | None = None

    def __post_init__(self) -> None:
        self.store = Path(self.store) if self.store is not None else self.out / "stages"
        self.json_path = self.out / "study.json"

    def run(self) -> StudyRecord:
        """Every (seed, variant) not yet finished, in seed order, with ``out`` locked against a second
        study writing it (:mod:`..locks`); returns the study's record."""
        from ..locks import folder_lock

        with folder_lock(self.out, "study folder (--out)"):
            return self._run_all()

    def _run_all(self) -> StudyRecord:
        study = self.study
        record = StudyRecord(study.name, str(study.path), list(study.seeds), [v.name for v in study.variants],
                             str(self.store), read_runs(self.json_path))
        total = len(study.seeds) * len(study.variants)
        done = 0
        t_study = time.perf_counter()
        todo: list[tuple[str, int, Recipe, str]] = []
        for seed in study.seeds:
            for variant in study.variants:
                done += 1
                recipe = variant.recipe(seed, self._run_dir(variant, seed))
                sha = recipe_sha256(recipe)
                finished = record.finished(variant.name, seed, sha)
                if finished is not None:
                    self.announce(f"{done}/{total} {variant.name} seed {seed}: mIoU {100 * finished.miou:.1f} "
                                  f"{MIOU_AREA} (finished earlier, kept)")
                    continue
                if self.ray is not None:
                    todo.append((variant.name, seed, recipe, sha))
                    continue
                run = self._run(variant, seed, recipe, sha)
                self._record(record, run)
                self.announce(f"{done}/{total} {variant.name} seed {seed}: mIoU {100 * run.miou:.1f} "
                              f"{MIOU_AREA} ({run.source}; {self._stages_text(run)}) in {run.wall_s:.0f} s, "
                              f"study {time.perf_counter() - t_study:.0f} s")
        if todo:
            self._run_on_ray(record, todo)
        record.complete = True
        record.write(self.json_path)
        self.write_table(record)
        plot_study(study.name, self._rows(record), record.runs, list(study.seeds), self.out / "study.png")
        return record

    def _record(self, record: StudyRecord, run: RunRecord) -> None:
        """Keep ``run`` in ``study.json`` and the table at once (an interrupted study keeps it)."""
        record.replace(run)
        record.write(self.json_path)
        self.write_table(record)

    @staticmethod
    def _stages_text(run: RunRecord) -> str:
        return ", ".join(f"{s.name} {'reused' if s.reused else 'trained'}" for s in run.stages)

    def _run_on_ray(self, record: StudyRecord, todo: list[tuple[str, int, Recipe, str]]) -> None:
        """The missing runs as Ray tasks (:mod:`.ray_executor`); raises :class:`StudyRunFailed` when some
        failed for good, after recording every run that finished."""
        from tqdm import tqdm

        from .plan import plan_study
        from .ray_executor import RayStudy, check_store

        assert self.ray is not None and self.store is not None
        store = check_store(self.store)
        executor = RayStudy(self.ray, store, self.announce)
        stages, runs = plan_study(todo, store, ray_device_type(todo[0][2], self.ray.gpus_per_run))
        claimed: dict[str, str] = {}  # stage -> the first run (study order) that needs it: that one trains it
        for run in runs:
            for key in run.stages:
                claimed.setdefault(key, run.label)
        bar = None
        t_study = time.perf_counter()

        def finished(run: RunNode, value: dict[str, Any]) -> None:
            stage_records, wall = [], float(value["seconds"])
            for key, stage in zip(run.stages, value["stages"]):
                reused = bool(stage["reused"]) or claimed[key] != run.label
                wall += 0.0 if reused else float(stage["seconds"])
                stage_records.append(StageRecord(stage["name"], stage["fingerprint"], reused, stage["checkpoint"]))
            result = run_record(run.variant, run.seed, stage_records, value["report"], run.sha, wall)
            self._record(record, result)
            bar.update(1)
            self.announce(f"{run.label}: mIoU {100 * result.miou:.1f} {MIOU_AREA} ({result.source}; {self._stages_text(result)}), "
                          f"study {time.perf_counter() - t_study:.0f} s")

        try:
            executor.connect()
            bar = tqdm(total=len(runs), desc=f"study {self.study.name}", unit="run", file=sys.stderr,
                       dynamic_ncols=True)
            failures = executor.run(stages, runs, finished)
        finally:
            if bar is not None:
                bar.close()
            executor.ray.shutdown()  # leaves a cluster we joined; stops the local one we started
        order = {(v.name, s): i for i, (s, v) in enumerate((s, v) for s in self.study.seeds for v in self.study.variants)}
        record.runs.sort(key=lambda r: order.get((r.variant, r.seed), -1))  # study order, like the local executor
        record.write(self.json_path)
        if failures:
            raise StudyRunFailed("run(s) of the study failed (the finished ones are in study.json; rerun to "
                                 "continue):\n" + "\n".join(f"- {f}" for f in failures))

    def _run_dir(self, variant: Variant, seed: int) -> Path:
        """The run's ``train.out_dir`` (its stages live in the store; the recipe names this folder)."""
        return self.out / "runs" / slug(variant.name) / f"seed-{seed}"

    def _run(self, variant: Variant, seed: int, recipe: Recipe, sha: str) -> RunRecord:
        """Train (or reuse) the stages of one run, evaluate its last stage, and record it."""
        from ..evaluate import evaluate
        from ..train.engine import train

        self.announce(f"{variant.name} seed {seed}: stages {', '.join(s.name for s in recipe.train.stages)}")
        t0 = time.perf_counter()
        results = train(recipe, stage_store=self.store)
        stages = [StageRecord(r.name, r.fingerprint.digest, r.reused, str(r.checkpoint)) for r in results]
        report = evaluate(recipe, str(results[-1].checkpoint))
        return run_record(variant.name, seed, stages, report, sha, time.perf_counter() - t0)

    def _rows(self, record: StudyRecord):
        return summarize(record.runs, record.variants, list(self.study.seeds), list(self.study.classes))

    def write_table(self, record: StudyRecord) -> Path:
        """``table.md`` from the runs finished so far."""
        text = format_table(self.study.name, self._rows(record), list(self.study.classes), list(self.study.seeds))
        path = self.out / "table.md"
        write_text_atomic(path, text)
        return path


def run_record(variant: str, seed: int, stages: list[StageRecord], report: dict[str, Any], sha: str,
               wall_s: float) -> RunRecord:
    """A finished run from its stages and its evaluation report: the fused point mIoU, else the lidar's."""
    source = "fused" if report.get("fused") else "lidar"
    points = report[source]["points"]
    return RunRecord(variant, seed, stages, float(points["miou"]), dict(points["per_class"]), source, sha,
                     round(wall_s, 1))


def ray_device_type(recipe: Recipe, gpus_per_run: float) -> str:
    """The device type the Ray tasks train on (part of each stage fingerprint): CUDA only with GPUs per run."""
    device = recipe.train.device
    return "cuda" if device.startswith("cuda") or (device == "auto" and gpus_per_run > 0) else "cpu"


def run_study(study: Study, out: str | Path, *, announce: Say = say, store: str | Path | None = None,
              ray: RayOptions | None = None) -> StudyRecord:
    """Run ``study`` into ``out``, its stages in ``store`` (default ``OUT/stages``; see :class:`StudyRunner`),
    in this process or, with ``ray``, as tasks on a Ray cluster."""
    return StudyRunner(study, Path(out), announce, store, ray).run()
