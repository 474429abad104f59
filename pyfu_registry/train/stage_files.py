"""One home for a stage's files: where they are, what its checkpoint says, whether it may be
resumed or reused, the checkpoint it starts from, and the lock of its folder.

Two layouts: ``out_dir/<stage>/`` (``pyfu train``), or a *stage store* ``store/<fingerprint>/``
(``pyfu study``), where a stage whose fingerprint already has a finished checkpoint is reused
instead of retrained, and the next stage starts from the upstream stage's folder in the store.
The engine and the study ask :func:`stage_files` for a stage's :class:`StageFiles` and go through
its methods; the hand-over reads the upstream checkpoint through :func:`upstream_checkpoint`; the
checkpoint's format and digest stay in :mod:`.checkpoint`.
"""

from __future__ import annotations

from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..data.digest import hash_file
from ..errors import PyfuError
from ..locks import LockHeld, folder_lock
from ..recipe.schema import Recipe
from .distributed import DistContext, any_rank, barrier
from .checkpoint import (FILENAME, CheckpointError, CheckpointRecord, check_finite, load_checkpoint,
                         resolve_checkpoint_path, save_checkpoint, stale_temporaries)
from .fingerprint import StageFingerprint, format_diff, stage_fingerprint


class ResumeRefused(PyfuError):
    """A stage's checkpoint was written for a different fingerprint than the recipe's now."""


class OutputExists(PyfuError):
    """A fresh run would replace a stage's existing checkpoint without ``overwrite``."""


@dataclass(frozen=True)
class StageFiles:
    """One stage's folder, the checkpoint it starts from (None: from scratch), its fingerprint, and
    whether the folder is a stage-store entry (finished: reused; unfinished: resumed)."""

    index: int
    name: str
    directory: Path
    source: Path | None
    fingerprint: StageFingerprint
    in_store: bool = False

    @property
    def checkpoint(self) -> Path:
        return self.directory / FILENAME

    # -- the stage's own checkpoint ---------------------------------------------------------------

    def own_checkpoint(self, *, resume: bool, overwrite: bool) -> CheckpointRecord | None:
        """The stage's own checkpoint to continue from (None: start fresh).

        Raises :class:`OutputExists` for a fresh run over a checkpoint without ``overwrite``, and
        :class:`ResumeRefused` when the checkpoint's fingerprint is not the recipe's."""
        path = self.checkpoint
        if not path.is_file():
            return None
        if not (resume or self.in_store):
            if not overwrite:
                raise OutputExists(f"{path} exists (stage {self.name!r}): continue it with --resume, "
                                   "replace it with --overwrite, or train into another --out folder")
            return None
        payload = load_checkpoint(path)
        self.check_fingerprint(payload)
        return CheckpointRecord.from_payload(payload, f"checkpoint {path}")

    def check_fingerprint(self, payload: dict[str, Any]) -> None:
        """Refuse a checkpoint without a fingerprint or with another one, listing the changed recipe paths."""
        path, fingerprint = self.checkpoint, self.fingerprint
        recorded = payload.get("fingerprint")
        if not isinstance(recorded, dict):
            raise ResumeRefused(f"cannot resume stage {self.name!r} from {path}: it records no stage fingerprint "
                                "(written by an older pyfu), so it cannot be checked against the recipe; "
                                "train into a new --out folder")
        old = StageFingerprint.from_payload(recorded)
        if old.digest != fingerprint.digest and self.directory.name == fingerprint.digest:
            raise ResumeRefused(
                f"{path} records stage fingerprint {old.digest} but lies in the stage store's folder "
                f"{self.directory.name}: it was moved or copied there from another entry; move it back to "
                f"{self.directory.parent / old.digest} or delete {self.directory}")
        if old.digest != fingerprint.digest:
            raise ResumeRefused(
                f"cannot resume stage {self.name!r} from {path}: the recipe changed what determines the stage's "
                f"result (fingerprint {old.digest} -> {fingerprint.digest}); changed, checkpoint -> recipe:\n"
                f"{format_diff(old.diff(fingerprint))}\nundo these changes to resume, or train into a new --out folder")

    def save(self, record: CheckpointRecord) -> Path:
        """Write the stage's checkpoint atomically, with its content digest."""
        return save_checkpoint(self.checkpoint, record.to_payload())

    def stale_temporaries(self) -> list[Path]:
        """Temporary files a killed save left in the stage's folder."""
        return stale_temporaries(self.directory)

    # -- the folder's lock ------------------------------------------------------------------------

    def hold_lock(self, stack: ExitStack, ctx: DistContext) -> None:
        """In the stage store, hold the entry's lock (waiting while another run trains it); in an
        ``out_dir`` the run's folder lock covers the stage."""
        if self.in_store:
            hold_lock(stack, ctx, self.directory, f"stage store entry of stage {self.name!r}", wait=True)


def stage_files(recipe: Recipe, index: int, out_dir: Path, store: Path | None, device_type: str) -> StageFiles:
    """The files of stage ``index``. Its upstream fingerprint is the one recorded in the checkpoint it
    really starts from when that exists (out_dir layout), else the recipe's own chain."""
    chain: list[StageFiles] = []
    for j in range(index + 1):
        config = recipe.train.stages[j]
        if config.init_from:
            source: Path | None = resolve_checkpoint_path(config.init_from)
            upstream = {"init_from": checkpoint_identity(source)}
        elif j == 0:
            source, upstream = None, {}
        else:
            previous = chain[j - 1]
            source = previous.checkpoint
            recorded = recorded_fingerprint(source) if store is None and j == index else None
            upstream = {previous.name: recorded or previous.fingerprint.digest}
        fingerprint = stage_fingerprint(recipe, j, upstream, device_type=device_type)
        directory = store / fingerprint.digest if store is not None else out_dir / config.name
        chain.append(StageFiles(j, config.name, directory, source, fingerprint, in_store=store is not None))
    return chain[index]


def upstream_checkpoint(stage: str, source: Path | None) -> dict[str, Any] | None:
    """The checkpoint stage ``stage`` starts from (previous stage or ``init_from``), checked: it
    exists, its digest matches, it is finished and its weights are finite. None when there is none."""
    if source is None:
        return None
    if not source.is_file():
        raise CheckpointError(
            f"stage {stage!r} starts from {source}, which does not exist: run the previous stage "
            "first (pyfu train --stages ...) or set the stage's init_from")
    payload = load_checkpoint(source)
    if not payload.get("complete", False):
        raise CheckpointError(f"{source} is from an unfinished stage {payload.get('stage')!r} "
                              f"(iteration {payload.get('iteration')}): finish it with --resume first")
    check_finite(payload["model"], f"checkpoint {source}")
    return payload


def recorded_fingerprint(path: Path) -> str | None:
    """The fingerprint digest a pyfu checkpoint records (None when absent or unreadable)."""
    if not path.is_file():
        return None
    try:
        payload = load_checkpoint(path)
    except CheckpointError:
        return None  # the hand-over reports the real problem
    recorded = payload.get("fingerprint")
    return str(recorded["digest"]) if isinstance(recorded, dict) and "digest" in recorded else None


def checkpoint_identity(path: Path) -> str:
    """What identifies a checkpoint a stage starts from: its recorded fingerprint, else a hash of its bytes."""
    recorded = recorded_fingerprint(path)
    if recorded:
        return recorded
    if not path.is_file():
        return f"missing:{path}"
    return "sha256:" + hash_file(path).hexdigest()[:20]


def hold_lock(stack: ExitStack, ctx: DistContext, folder: Path, what: str, *, wait: bool = False) -> None:
    """Rank 0 takes ``folder``'s lock into ``stack`` (:mod:`..locks`); every rank learns whether it
    could, and raises :class:`LockHeld` if not (rank 0's names the holder)."""
    refused: PyfuError | None = None
    if ctx.is_main:
        try:
            stack.enter_context(folder_lock(folder, what, wait=wait))
        except PyfuError as error:
            refused = error
    if any_rank(ctx, refused is not None):
        raise refused or LockHeld(f"rank 0 could not lock {what} {folder}")
    barrier(ctx)
