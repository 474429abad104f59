"""The records ``study.json`` holds: one per finished (variant, seed) run and its stages."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import PyfuError
from ..outputs import write_bytes_guarded


@dataclass(frozen=True)
class StageRecord:
    """A stage of a run: its fingerprint, whether it was reused from the store, its checkpoint."""

    name: str
    fingerprint: str
    reused: bool
    checkpoint: str


@dataclass(frozen=True)
class RunRecord:
    """A finished run. ``miou`` / ``per_class`` are fractions (0–1) of the fused point mIoU on the
    overlap FoV, or the lidar backbone's for a variant without fusion (``source``)."""

    variant: str
    seed: int
    stages: list[StageRecord]
    miou: float
    per_class: dict[str, float]
    source: str  # "fused" or "lidar"
    recipe_sha256: str  # the resolved recipe, output paths left out: a changed variant reruns
    wall_s: float = 0.0

    def to_payload(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_payload(cls, data: dict[str, Any]) -> RunRecord:
        stages = [StageRecord(**s) for s in data["stages"]]
        return cls(**{**data, "stages": stages})


@dataclass
class StudyRecord:
    """``OUT/study.json``: the study's identity and its finished runs (all seeds ever run into OUT)."""

    name: str
    study_file: str
    seeds: list[int]
    variants: list[str]
    stage_store: str
    runs: list[RunRecord] = field(default_factory=list)
    complete: bool = False

    def to_payload(self) -> dict[str, Any]:
        return {"name": self.name, "study_file": self.study_file, "seeds": self.seeds, "variants": self.variants,
                "stage_store": self.stage_store, "complete": self.complete,
                "runs": [r.to_payload() for r in self.runs]}

    def finished(self, variant: str, seed: int, recipe_sha256: str) -> RunRecord | None:
        """The recorded run of ``(variant, seed)`` when its recipe is unchanged and its checkpoints exist."""
        for run in self.runs:
            if (run.variant, run.seed, run.recipe_sha256) == (variant, seed, recipe_sha256) and \
                    all(Path(s.checkpoint).is_file() for s in run.stages):
                return run
        return None

    def replace(self, run: RunRecord) -> None:
        """Record ``run``, replacing an earlier record of the same (variant, seed)."""
        self.runs = [r for r in self.runs if (r.variant, r.seed) != (run.variant, run.seed)] + [run]

    def write(self, path: Path) -> None:
        """Write atomically (temporary file + rename): an interrupt never leaves half a file."""
        write_text_atomic(path, json.dumps(self.to_payload(), indent=2) + "\n")


def write_text_atomic(path: Path, text: str) -> None:
    """``path`` gets ``text`` whole or keeps its old content (the guarded write path: a failure names it)."""
    write_bytes_guarded(path, text.encode("utf-8"), "study file")


def read_runs(path: Path) -> list[RunRecord]:
    """The finished runs of an earlier ``study.json`` (none when there is no file)."""
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return [RunRecord.from_payload(r) for r in data.get("runs", [])]
    except (ValueError, TypeError, KeyError) as error:
        raise PyfuError(f"{path} is not a study record ({error}); move it away or choose another --out") from None
