"""Resume decisions by hand, without training: a stage continues from its own checkpoint only when
asked (or in the stage store) and only when the fingerprints agree; a fresh run never replaces a
checkpoint silently. The messages name the stage, the file and the changed recipe paths."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pyfu_registry import load_recipe
from pyfu_registry.train.checkpoint import save_checkpoint
from pyfu_registry.train.fingerprint import stage_fingerprint
from pyfu_registry.train.stage_files import OutputExists, ResumeRefused, StageFiles
from test_unit_freeze_checkpoint import _record

DEMO = Path(__file__).resolve().parent.parent / "recipes" / "demo_cpu.yaml"


@pytest.fixture(scope="module")
def fingerprints():
    recipe = load_recipe(DEMO)
    changed = load_recipe(DEMO, ["train.stages[0].optimizer.lr=0.004"])
    return stage_fingerprint(recipe, 0, device_type="cpu"), stage_fingerprint(changed, 0, device_type="cpu")


def _place(folder: Path, fingerprint, in_store: bool = False) -> StageFiles:
    return StageFiles(0, "lidar", folder, None, fingerprint, in_store=in_store)


def _write(folder: Path, fingerprint, **fields) -> None:
    payload = _record(fingerprint=fingerprint.to_payload() if fingerprint is not None else {}, **fields).to_payload()
    if fingerprint is None:
        del payload["fingerprint"]
    save_checkpoint(folder / "checkpoint.pt", payload)


def test_no_checkpoint_starts_fresh(tmp_path, fingerprints) -> None:
    for resume, in_store in ((False, False), (True, False), (False, True)):
        assert _place(tmp_path, fingerprints[0], in_store).own_checkpoint(resume=resume, overwrite=False) is None


def test_a_fresh_run_over_a_checkpoint_needs_overwrite(tmp_path, fingerprints) -> None:
    _write(tmp_path, fingerprints[0])
    with pytest.raises(OutputExists) as error:
        _place(tmp_path, fingerprints[0], False).own_checkpoint(resume=False, overwrite=False)
    assert str(error.value) == (f"{tmp_path / 'checkpoint.pt'} exists (stage 'lidar'): continue it with --resume, "
                                "replace it with --overwrite, or train into another --out folder")
    assert _place(tmp_path, fingerprints[0], False).own_checkpoint(resume=False, overwrite=True) is None


def test_resume_and_the_store_continue_from_a_matching_checkpoint(tmp_path, fingerprints) -> None:
    _write(tmp_path, fingerprints[0], iteration=3, complete=False)
    for resume, in_store in ((True, False), (False, True), (True, True)):
        record = _place(tmp_path, fingerprints[0], in_store).own_checkpoint(resume=resume, overwrite=False)
        assert record is not None and record.iteration == 3 and not record.complete
        assert torch.equal(record.model["w"], torch.zeros(1))


def test_a_changed_recipe_is_refused_naming_the_change(tmp_path, fingerprints) -> None:
    old, new = fingerprints
    _write(tmp_path, old)
    with pytest.raises(ResumeRefused) as error:
        _place(tmp_path, new, False).own_checkpoint(resume=True, overwrite=True)
    message = str(error.value)
    assert message.startswith(f"cannot resume stage 'lidar' from {tmp_path / 'checkpoint.pt'}: the recipe changed "
                              f"what determines the stage's result (fingerprint {old.digest} -> {new.digest}); "
                              "changed, checkpoint -> recipe:\n")
    assert "  train.stages[0].optimizer.lr: 0.002 → 0.004" in message
    assert message.endswith("\nundo these changes to resume, or train into a new --out folder")


def test_a_checkpoint_without_fingerprint_is_refused(tmp_path, fingerprints) -> None:
    payload = _record().to_payload()
    del payload["fingerprint"]
    with pytest.raises(ResumeRefused) as error:
        _place(tmp_path, fingerprints[0]).check_fingerprint(payload)
    assert str(error.value) == (f"cannot resume stage 'lidar' from {tmp_path / 'checkpoint.pt'}: it records no stage "
                                "fingerprint (written by an older pyfu), so it cannot be checked against the "
                                "recipe; train into a new --out folder")
    _place(tmp_path, fingerprints[0]).check_fingerprint({"fingerprint": fingerprints[0].to_payload()})  # passes


def test_a_checkpoint_that_is_not_a_stage_checkpoint_is_named(tmp_path, fingerprints) -> None:
    save_checkpoint(tmp_path / "checkpoint.pt", {"model": {}, "fingerprint": fingerprints[0].to_payload()})
    with pytest.raises(Exception) as error:
        _place(tmp_path, fingerprints[0], False).own_checkpoint(resume=True, overwrite=False)
    assert str(error.value).startswith(f"checkpoint {tmp_path / 'checkpoint.pt'} is not a stage checkpoint: it lacks ")
