"""The data set's content in the stage fingerprint and the class-weight cache: a data set
regenerated in place is never reused as the old one, and an edited class-weight cache is not used."""

from __future__ import annotations

import json
import os
import shutil

from pyfu_registry.data.digest import data_digest
from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, write_dataset
from pyfu_registry.train.engine import train
from pyfu_registry.train.fingerprint import stage_fingerprint
from pyfu_registry.train.losses import cached_class_weights
from train_fixtures import tiny_recipe, tiny_root  # noqa: F401  (fixture)

STAGES = [{"name": "lidar", "iterations": 1, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}}]


def _regenerate(root, seed: int) -> None:
    write_dataset(root, SynthConfig(sequences=("00", "08"), scans=6, seed=seed,
                                    scanner=ScannerConfig(beams=16, columns=128), image_hw=(32, 96)))


def test_the_digest_follows_the_content_not_the_predictions(tiny_root, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(tiny_root, root)
    before = data_digest(root)
    assert before.startswith("sha256:") and data_digest(root) == before
    (root / "sequences" / "08" / "predictions").mkdir()
    (root / "sequences" / "08" / "predictions" / "000000.label").write_bytes(b"\0" * 8)
    assert data_digest(root) == before  # predictions written beside the data are not data
    scan = next((root / "sequences" / "00" / "velodyne").glob("*.bin"))
    info = scan.stat()
    os.utime(scan, ns=(info.st_atime_ns, info.st_mtime_ns + 1_000_000_000))  # the file rewritten
    (root / "stats.json").write_text((root / "stats.json").read_text() + " ")  # and stats.json: the cache key
    assert data_digest(root) != before
    assert data_digest(tmp_path / "nowhere").startswith("missing:")


def test_a_data_set_regenerated_in_place_is_retrained_not_reused(tiny_root, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(tiny_root, root)
    store = tmp_path / "store"
    first = train(tiny_recipe(root, tmp_path / "a", STAGES), stage_store=store)
    assert "data.digest" in first[0].fingerprint.parts
    _regenerate(root, seed=11)
    recipe = tiny_recipe(root, tmp_path / "b", STAGES)
    second = train(recipe, stage_store=store)
    assert [r.reused for r in second] == [False]
    changed = first[0].fingerprint.diff(stage_fingerprint(recipe, 0, {}, device_type="cpu"))
    assert [path for path, _, _ in changed] == ["data.digest"]
    weights = json.loads((store / "class_weights.json").read_text())["lidar"]
    assert weights["fingerprint"]["data"] == data_digest(root)


def test_an_edited_class_weight_cache_is_counted_again(tmp_path, capsys):
    import torch

    cache = tmp_path / "class_weights.json"
    labels = [torch.tensor([1, 1, 1, 2, 0])]
    first = cached_class_weights(cache, "lidar", {"data": "x"}, iter(labels), 3)
    entries = json.loads(cache.read_text())
    entries["lidar"]["weights"][1] = 100.0
    cache.write_text(json.dumps(entries))
    again = cached_class_weights(cache, "lidar", {"data": "x"}, iter(labels), 3)
    assert again == first
    assert "do not match their recorded digest" in capsys.readouterr().err
    # The data changed: the old entry is not this data's.
    other = cached_class_weights(cache, "lidar", {"data": "y"}, iter([torch.tensor([2, 2, 1])]), 3)
    assert other != first


def test_data_synth_records_a_content_digest_that_holds_while_the_files_are_untouched(tmp_path):
    from pyfu_registry.data.digest import DIGEST_FILE, content_digest, listing_digest

    root = tmp_path / "data"
    _regenerate(root, seed=3)
    record = json.loads((root / DIGEST_FILE).read_text())
    assert record["content"] == content_digest(root) and record["listing"] == listing_digest(root.resolve())
    assert data_digest(root) == record["content"]
    _regenerate(root, seed=3)  # the same data written again (new times): the same digest, stages reusable
    assert data_digest(root) == record["content"]
    scan = next((root / "sequences" / "00" / "velodyne").glob("*.bin"))
    scan.write_bytes(scan.read_bytes()[:-16])  # edited after data synth: the record no longer applies
    (root / "stats.json").write_text((root / "stats.json").read_text() + " ")  # (the per-process cache key)
    assert data_digest(root) == listing_digest(root.resolve()) != record["content"]
    _regenerate(root, seed=4)  # other data
    assert data_digest(root) not in (record["content"], listing_digest(root.resolve()))
    assert data_digest(root) == json.loads((root / DIGEST_FILE).read_text())["content"]
