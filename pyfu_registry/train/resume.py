"""Whether a stage continues from its own checkpoint: resumed when asked (always in the stage
store) and the fingerprints agree; a fresh run never replaces a checkpoint without ``overwrite``."""

from __future__ import annotations

from typing import Any

from ..errors import PyfuError
from .checkpoint import CheckpointRecord, load_checkpoint
from .fingerprint import StageFingerprint, format_diff
from .layout import StagePlace


class ResumeRefused(PyfuError):
    """A stage's checkpoint was written for a different fingerprint than the recipe's now."""


class OutputExists(PyfuError):
    """A fresh run would replace a stage's existing checkpoint without ``overwrite``."""


def own_checkpoint(place: StagePlace, *, resume: bool, overwrite: bool, in_store: bool) -> CheckpointRecord | None:
    """The stage's own checkpoint to continue from (None: start fresh).

    Raises :class:`OutputExists` for a fresh run over a checkpoint without ``overwrite``, and
    :class:`ResumeRefused` when the checkpoint's fingerprint is not the recipe's."""
    path = place.checkpoint
    if not path.is_file():
        return None
    if not (resume or in_store):
        if not overwrite:
            raise OutputExists(f"{path} exists (stage {place.name!r}): continue it with --resume, "
                               "replace it with --overwrite, or train into another --out folder")
        return None
    payload = load_checkpoint(path)
    check_fingerprint(payload, place)
    return CheckpointRecord.from_payload(payload, f"checkpoint {path}")


def check_fingerprint(payload: dict[str, Any], place: StagePlace) -> None:
    """Refuse a checkpoint without a fingerprint or with another one, listing the changed recipe paths."""
    path, fingerprint = place.checkpoint, place.fingerprint
    recorded = payload.get("fingerprint")
    if not isinstance(recorded, dict):
        raise ResumeRefused(f"cannot resume stage {place.name!r} from {path}: it records no stage fingerprint "
                            "(written by an older pyfu), so it cannot be checked against the recipe; "
                            "train into a new --out folder")
    old = StageFingerprint.from_payload(recorded)
    if old.digest != fingerprint.digest and place.directory.name == fingerprint.digest:
        raise ResumeRefused(
            f"{path} records stage fingerprint {old.digest} but lies in the stage store's folder "
            f"{place.directory.name}: it was moved or copied there from another entry; move it back to "
            f"{place.directory.parent / old.digest} or delete {place.directory}")
    if old.digest != fingerprint.digest:
        raise ResumeRefused(
            f"cannot resume stage {place.name!r} from {path}: the recipe changed what determines the stage's "
            f"result (fingerprint {old.digest} -> {fingerprint.digest}); changed, checkpoint -> recipe:\n"
            f"{format_diff(old.diff(fingerprint))}\nundo these changes to resume, or train into a new --out folder")
