"""Faults that lose nothing and errors that name their cause: refused overwrites, a full disk
during a save, unusable output folders, worker errors, non-finite losses and weights."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from pyfu_registry.cli.main import main
from pyfu_registry.errors import PyfuError
from pyfu_registry.train import checkpoint as checkpoint_module
from pyfu_registry.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from pyfu_registry.train.engine import DataSource, train
from pyfu_registry.train.metrics_log import MetricsLog, read_metrics
from pyfu_registry.train.workers import original_message
from train_fixtures import tiny_recipe, tiny_recipe_data, tiny_root, trained_run, write_recipe  # noqa: F401

LIDAR = [{"name": "lidar", "iterations": 3, "batch_size": 2, "checkpoint_every": 1, "class_weights": "none",
          "optimizer": {"name": "adam", "lr": 0.002}}]


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".pyfu.lock"}  # the run's lock


@pytest.fixture
def finished(trained_run, tmp_path) -> tuple[Path, Path]:
    """A copy of a finished lidar stage and the recipe file that trained it."""
    recipe, out, _ = trained_run
    run = tmp_path / "run"
    shutil.copytree(out / "lidar", run / "lidar")
    path = write_recipe(tmp_path / "recipe.yaml", tiny_recipe_data(Path(recipe.data.root), run))
    return run, path


def test_fresh_run_over_a_finished_one_is_refused_or_loses_nothing(finished, capsys):
    run, recipe = finished
    before = _digests(run)
    assert main(["train", str(recipe), "--stages", "lidar"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    # With --overwrite but bad data: the failure comes before anything is replaced.
    assert main(["train", str(recipe), "--stages", "lidar", "--overwrite", "--set", "data.root=/nonexistent/data"]) == 2
    assert "/nonexistent/data" in capsys.readouterr().err
    assert _digests(run) == before


def test_disk_full_during_a_save_exits_2_and_keeps_the_previous_checkpoint(tiny_root, tmp_path, monkeypatch, capsys):
    recipe = write_recipe(tmp_path / "recipe.yaml", tiny_recipe_data(tiny_root, tmp_path / "run", LIDAR))
    assert main(["train", str(recipe), "--stop-after", "1", "--json"]) == 0
    stage = tmp_path / "run" / "lidar"
    printed = json.loads(capsys.readouterr().out)
    assert printed[0]["fingerprint"] == load_checkpoint(stage / "checkpoint.pt")["fingerprint"]["digest"]
    real_save = torch.save

    def full_disk(obj, handle, *args, **kwargs):
        handle.write(b"PK\x03\x04 half a checkpoint")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(checkpoint_module.torch, "save", full_disk)
    assert main(["train", str(recipe), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and str(stage / "checkpoint.pt") in err and "Traceback" not in err
    monkeypatch.setattr(checkpoint_module.torch, "save", real_save)
    assert load_checkpoint(stage / "checkpoint.pt")["iteration"] == 1
    assert not list(stage.glob(".checkpoint.pt.*.tmp"))


def test_unusable_output_folders_exit_2_naming_the_path(trained_run, tmp_path, read_only_folder, capsys):
    recipe, out, _ = trained_run
    path = write_recipe(tmp_path / "recipe.yaml", tiny_recipe_data(Path(recipe.data.root), tmp_path / "x", LIDAR))
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    for argv in (["train", str(path), "--out", str(a_file)],
                 ["predict", str(path), "--checkpoint", str(out / "fusion"), "--out", str(a_file / "sub")],
                 ["data", "synth", "--out", str(a_file), "--scans", "1", "--beams", "4", "--columns", "16"]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert str(a_file) in err and "is a file, not a folder" in err and "Traceback" not in err, argv
    read_only = read_only_folder()
    assert main(["train", str(path), "--out", str(read_only / "run")]) == 2
    err = capsys.readouterr().err
    assert str(read_only / "run") in err and ("Read-only" in err or "Permission denied" in err), err


def test_worker_error_keeps_its_original_message(tiny_root, tmp_path):
    default = DataSource.default()

    class Broken(torch.utils.data.Dataset):
        def __init__(self, inner):
            self.inner = inner

        def __len__(self):
            return len(self.inner)

        def __getitem__(self, index):
            raise PyfuError(f"scan /data/000{index}.bin: truncated (12 bytes, not a multiple of 16)")

    def build(config, split, purpose, augment):
        dataset = default.build_dataset(config, split, purpose, augment)
        return Broken(dataset) if split == "train" and augment is not None else dataset

    recipe = tiny_recipe(tiny_root, tmp_path / "run", LIDAR, overrides=["data.num_workers=1"])
    with pytest.raises(PyfuError) as caught:
        train(recipe, data=DataSource(build, default.collate))
    message = str(caught.value)
    assert message.startswith("scan /data/000") and message.endswith("truncated (12 bytes, not a multiple of 16)")
    assert "Traceback" not in message and "worker" not in message
    assert original_message("plain message") is None


def test_non_finite_loss_names_the_inputs_and_files(tiny_root, tmp_path):
    default = DataSource.default()

    class WithNaN(torch.utils.data.Dataset):
        def __init__(self, inner):
            self.inner = inner

        def __len__(self):
            return len(self.inner)

        def __getitem__(self, index):
            sample = self.inner[index]
            sample["range_image"][0, 0, 0] = float("nan")
            return sample

    def build(config, split, purpose, augment):
        dataset = default.build_dataset(config, split, purpose, augment)
        return WithNaN(dataset) if split == "train" else dataset

    with pytest.raises(PyfuError, match=r"loss is nan at iteration 0; the batch's inputs are not finite: "
                                         r"range_image \(2 non-finite\) of scans .*\.bin"):
        train(tiny_recipe(tiny_root, tmp_path / "run", LIDAR),
              data=DataSource(build, default.collate))


@pytest.mark.parametrize("poison, message", [
    (lambda state, key: state.__setitem__(key, torch.full_like(state[key], float("nan"))), "non-finite weights"),
    (lambda state, key: state.__setitem__(key, "not a tensor"), "not tensors"),
])
def test_bad_checkpoint_weights_are_refused_naming_the_key(trained_run, tmp_path, capsys, poison, message):
    recipe, out, _ = trained_run
    payload = load_checkpoint(out / "fusion")
    key = next(k for k in payload["model"] if k.endswith(".weight"))
    poison(payload["model"], key)
    save_checkpoint(tmp_path / "bad.pt", {k: v for k, v in payload.items() if k != "format"})
    path = write_recipe(tmp_path / "recipe.yaml", tiny_recipe_data(Path(recipe.data.root), tmp_path / "x"))
    assert main(["eval", str(path), "--checkpoint", str(tmp_path / "bad.pt")]) == 2
    err = capsys.readouterr().err
    assert message in err and key in err and "Traceback" not in err


def test_torn_metrics_line_is_skipped_and_cut_on_resume(tmp_path):
    log = MetricsLog(tmp_path / "metrics.jsonl")
    for i in (1, 2, 3):
        log.write("train", iteration=i, loss=1.0)
    with (tmp_path / "metrics.jsonl").open("a") as handle:
        handle.write('{"event": "train", "iteration": 4, "lo')
    assert [r["iteration"] for r in read_metrics(tmp_path / "metrics.jsonl")] == [1, 2, 3]
    log.truncate_after(2)
    assert [r["iteration"] for r in read_metrics(tmp_path / "metrics.jsonl")] == [1, 2]
    assert (tmp_path / "metrics.jsonl").read_text().endswith("}\n")


def test_checkpoint_record_round_trip_and_missing_fields(trained_run):
    from pyfu_registry.train.checkpoint import CheckpointRecord

    _, out, _ = trained_run
    payload = load_checkpoint(out / "camera")
    record = CheckpointRecord.from_payload(payload)
    assert record.stage == "camera" and record.complete and record.frozen_check["ok"]
    assert record.to_payload().keys() <= set(payload)
    with pytest.raises(CheckpointError, match="lacks .*fingerprint"):
        CheckpointRecord.from_payload({k: v for k, v in payload.items() if k != "fingerprint"})
