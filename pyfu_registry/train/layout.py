"""Where a stage's files live, which checkpoint it starts from, and its fingerprint.

Two layouts: ``out_dir/<stage>/`` (``pyfu train``), or a *stage store* ``store/<fingerprint>/``
(``pyfu study``), where a stage whose fingerprint already has a finished checkpoint is reused
instead of retrained, and the next stage starts from the upstream stage's folder in the store.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from ..recipe.schema import Recipe
from .checkpoint import FILENAME, resolve_checkpoint_path
from .fingerprint import StageFingerprint, stage_fingerprint


@dataclass(frozen=True)
class StagePlace:
    """One stage's folder, the checkpoint it starts from (None: from scratch) and its fingerprint."""

    index: int
    name: str
    directory: Path
    source: Path | None
    fingerprint: StageFingerprint

    @property
    def checkpoint(self) -> Path:
        return self.directory / FILENAME


def stage_place(recipe: Recipe, index: int, out_dir: Path, store: Path | None, device_type: str) -> StagePlace:
    """Place of stage ``index``. Its upstream fingerprint is the one recorded in the checkpoint it
    really starts from when that exists (out_dir layout), else the recipe's own chain."""
    chain: list[StagePlace] = []
    for j in range(index + 1):
        config = recipe.train.stages[j]
        if config.init_from:
            source: Path | None = resolve_checkpoint_path(config.init_from)
            upstream = {"init_from": checkpoint_digest(source)}
        elif j == 0:
            source, upstream = None, {}
        else:
            previous = chain[j - 1]
            source = previous.checkpoint
            recorded = recorded_fingerprint(source) if store is None and j == index else None
            upstream = {previous.name: recorded or previous.fingerprint.digest}
        fingerprint = stage_fingerprint(recipe, j, upstream, device_type=device_type)
        directory = store / fingerprint.digest if store is not None else out_dir / config.name
        chain.append(StagePlace(j, config.name, directory, source, fingerprint))
    return chain[index]


def recorded_fingerprint(path: Path) -> str | None:
    """The fingerprint digest a pyfu checkpoint records (None when absent or unreadable)."""
    from .checkpoint import CheckpointError, load_checkpoint

    if not path.is_file():
        return None
    try:
        payload = load_checkpoint(path)
    except CheckpointError:
        return None  # the hand-over reports the real problem
    recorded = payload.get("fingerprint")
    return str(recorded["digest"]) if isinstance(recorded, dict) and "digest" in recorded else None


def checkpoint_digest(path: Path) -> str:
    """What identifies a checkpoint a stage starts from: its recorded fingerprint, else a hash of its bytes."""
    recorded = recorded_fingerprint(path)
    if recorded:
        return recorded
    if not path.is_file():
        return f"missing:{path}"
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return "sha256:" + digest.hexdigest()[:20]
