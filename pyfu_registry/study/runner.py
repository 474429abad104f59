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

from ..recipe.schema import Recipe
from .records import RunRecord, StageRecord, StudyRecord, read_runs, write_text_atomic
from .report import format_table, plot_study, summarize
from .schema import Study, Variant

Say = Callable[[str], None]


def say(message: str) -> None:
    print(f"[study] {message}", file=sys.stderr, flush=True)


def recipe_sha256(recipe: Recipe) -> str:
    """Digest of the resolved recipe without what only says where and how loudly it runs: a study
    reruns a recorded (variant, seed) when its recipe changed. Not a stage fingerprint."""
    data = recipe.model_dump(mode="json")
    for key in ("out_dir", "progress", "log_every"):
        data["train"].pop(key, None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode("utf-8")).hexdigest()


def slug(name: str) -> str:
    """A variant name as a folder name (``PFB+PFH 2xIRB`` -> ``PFB+PFH_2xIRB``)."""
    return re.sub(r"[^A-Za-z0-9+._-]+", "_", name).strip("_") or "variant"


@dataclass
class StudyRunner:
    """Runs the study's missing runs into ``out`` and writes ``study.json``, ``table.md``, ``study.png``."""

    study: Study
    out: Path
    announce: Say = say
    #: The stage store (default ``OUT/stages``); studies that share one reuse each other's stages.
    store: Path | None = None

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
        for seed in study.seeds:
            for variant in study.variants:
                done += 1
                recipe = variant.recipe(seed, self._run_dir(variant, seed))
                sha = recipe_sha256(recipe)
                finished = record.finished(variant.name, seed, sha)
                if finished is not None:
                    self.announce(f"{done}/{total} {variant.name} seed {seed}: mIoU {100 * finished.miou:.1f} "
                                  "(finished earlier, kept)")
                    continue
                run = self._run(variant, seed, recipe, sha)
                record.replace(run)
                record.write(self.json_path)
                self.write_table(record)
                stages = ", ".join(f"{s.name} {'reused' if s.reused else 'trained'}" for s in run.stages)
                self.announce(f"{done}/{total} {variant.name} seed {seed}: mIoU {100 * run.miou:.1f} "
                              f"({run.source}; {stages}) in {run.wall_s:.0f} s, study {time.perf_counter() - t_study:.0f} s")
        record.complete = True
        record.write(self.json_path)
        self.write_table(record)
        plot_study(study.name, self._rows(record), record.runs, list(study.seeds), self.out / "study.png")
        return record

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
        source = "fused" if report["fused"] else "lidar"
        points = report[source]["points"]
        return RunRecord(variant.name, seed, stages, float(points["miou"]), dict(points["per_class"]), source, sha,
                         round(time.perf_counter() - t0, 1))

    def _rows(self, record: StudyRecord):
        return summarize(record.runs, record.variants, list(self.study.seeds), list(self.study.classes))

    def write_table(self, record: StudyRecord) -> Path:
        """``table.md`` from the runs finished so far."""
        text = format_table(self.study.name, self._rows(record), list(self.study.classes), list(self.study.seeds))
        path = self.out / "table.md"
        write_text_atomic(path, text)
        return path


def run_study(study: Study, out: str | Path, *, announce: Say = say, store: str | Path | None = None) -> StudyRecord:
    """Run ``study`` into ``out``, its stages in ``store`` (default ``OUT/stages``; see :class:`StudyRunner`)."""
    return StudyRunner(study, Path(out), announce, store).run()
