"""Freezing and checkpoint helpers on tiny modules, by hand-computed expectations: fast enough for
the mutation run of ``train/freeze.py`` and ``train/checkpoint.py`` (seconds, no training)."""

from __future__ import annotations

import errno
import hashlib
import random
from collections import namedtuple

import numpy as np
import pytest
import torch
from torch import nn

from pyfu_registry.train import checkpoint as ck
from pyfu_registry.train.freeze import (apply_freeze, checkpoint_digests, float_checksum, in_scope, module_digests,
                                        set_train_mode, state_digest, tensor_bytes, top_level, trainable_parameters)


class Tiny(nn.Module):
    """Two top-level parts with parameters and a BatchNorm buffer, and a name that shares a prefix."""

    def __init__(self) -> None:
        super().__init__()
        self.lidar_backbone = nn.Sequential(nn.Conv2d(1, 2, 1), nn.BatchNorm2d(2))
        self.lidar_backbone2 = nn.Linear(2, 2)
        self.fusion_network = nn.Linear(2, 3)


def test_top_level_and_scope() -> None:
    assert top_level("lidar_backbone.0.weight") == "lidar_backbone" and top_level("x") == "x"
    assert in_scope("a", ["a"]) and in_scope("a.b", ["a"]) and in_scope("a.b", ["z", "a"])
    assert not in_scope("ab", ["a"]) and not in_scope("a", ["a.b"]) and not in_scope("a", [])


def test_apply_freeze_sets_grad_by_prefix_and_names_the_frozen() -> None:
    model = Tiny()
    frozen = apply_freeze(model, (p for p in ["fusion_network"]))  # a generator is read once
    assert frozen == ["lidar_backbone", "lidar_backbone2"]
    grads = {n: p.requires_grad for n, p in model.named_parameters()}
    assert grads == {n: n.startswith("fusion_network.") for n in grads}
    assert apply_freeze(model, ["lidar_backbone"]) == ["fusion_network", "lidar_backbone2"]
    assert not model.lidar_backbone2.weight.requires_grad and model.lidar_backbone[0].weight.requires_grad
    assert [n for n, _ in trainable_parameters(model, ["lidar_backbone"])] == [
        "lidar_backbone.0.weight", "lidar_backbone.0.bias", "lidar_backbone.1.weight", "lidar_backbone.1.bias"]
    assert trainable_parameters(model, ["fusion_network"]) == []  # in scope but frozen


def test_set_train_mode_keeps_the_frozen_in_eval() -> None:
    model = Tiny()
    set_train_mode(model, (p for p in ["fusion_network"]))
    assert model.training and model.fusion_network.training
    assert not model.lidar_backbone.training and not model.lidar_backbone[1].training
    assert not model.lidar_backbone2.training
    set_train_mode(model, ["fusion_network"], mode=False)
    assert not any(m.training for m in model.modules())


def test_tensor_bytes_are_the_logical_values() -> None:
    t = torch.arange(6, dtype=torch.int16).reshape(2, 3)
    assert tensor_bytes(t) == np.arange(6, dtype=np.int16).tobytes()
    assert tensor_bytes(t.t()) == np.arange(6, dtype=np.int16).reshape(2, 3).T.copy().tobytes()
    assert tensor_bytes(torch.tensor([True, False])) == b"\x01\x00"
    assert tensor_bytes(torch.zeros(0)) == b""
    assert tensor_bytes(torch.tensor([1.5], requires_grad=True)) == np.float32(1.5).tobytes()


def test_state_digest_by_hand_and_what_changes_it() -> None:
    state = {"b.x": torch.tensor([1, 2], dtype=torch.int32), "a.y": torch.tensor([0.5])}
    h = hashlib.sha256()
    for name in ("a.y", "b.x"):
        value = state[name]
        h.update(f"{name}|{value.dtype}|{tuple(value.shape)}|".encode())
        h.update(value.numpy().tobytes())
    assert state_digest(state) == h.hexdigest()
    assert state_digest(dict(reversed(list(state.items())))) == state_digest(state)  # insertion order is irrelevant
    only_b = state_digest(state, ["b"])
    assert only_b == state_digest({"b.x": state["b.x"]}) != state_digest(state)
    assert state_digest(state, []) == hashlib.sha256().hexdigest()
    changed = [
        {"b.x": state["b.x"], "a.z": state["a.y"]},                                   # a name
        {"b.x": state["b.x"].to(torch.int64), "a.y": state["a.y"]},                   # a dtype
        {"b.x": state["b.x"].reshape(2, 1), "a.y": state["a.y"]},                     # a shape
        {"b.x": torch.tensor([1, 3], dtype=torch.int32), "a.y": state["a.y"]},        # a value
    ]
    assert len({state_digest(state), *(state_digest(s) for s in changed)}) == 5


def test_module_and_checkpoint_digests_agree_and_see_buffers() -> None:
    model = Tiny()
    digests = module_digests(model, ["lidar_backbone", "fusion_network"])
    assert list(digests) == ["lidar_backbone", "fusion_network"]
    assert digests == checkpoint_digests(model.state_dict(), ["lidar_backbone", "fusion_network"])
    model.lidar_backbone[1].running_mean += 1  # a buffer moved: the digest says so
    after = module_digests(model, ["lidar_backbone", "fusion_network"])
    assert after["lidar_backbone"] != digests["lidar_backbone"] and after["fusion_network"] == digests["fusion_network"]


def test_float_checksum_sums_floating_entries_only() -> None:
    state = {"a.w": torch.tensor([1.5, 2.0]), "a.n": torch.tensor([7]), "b.w": torch.tensor([[0.25]], dtype=torch.float64)}
    assert float_checksum(state) == 3.75
    assert float_checksum(state, ["a"]) == 3.5 and float_checksum(state, ["b"]) == 0.25
    assert float_checksum(state, []) == 0.0


# --- checkpoint.py ------------------------------------------------------------------------------

def test_check_plain_accepts_tensors_and_primitives_and_names_the_rest() -> None:
    ck.check_plain({"a": [1, 2.0, "s", None, True, (torch.zeros(1),)], "b": {"c": {}}})
    with pytest.raises(TypeError, match=r"checkpoint\.a\[1\] is a builtins\.set"):
        ck.check_plain({"a": [0, {1}]})
    with pytest.raises(TypeError, match=r"checkpoint: key \(1, 2\) is a tuple"):
        ck.check_plain({(1, 2): 0})
    with pytest.raises(TypeError, match="is a .*Point"):
        ck.check_plain([namedtuple("Point", "x")(1)])  # a tuple subclass would need pickle to load
    with pytest.raises(TypeError, match=r"payload\.x"):
        ck.check_plain({"x": object()}, "payload")


def test_save_is_atomic_and_load_reads_it_back(tmp_path) -> None:
    path = tmp_path / "deep" / "stage" / "checkpoint.pt"
    assert ck.save_checkpoint(path, {"model": {"w": torch.ones(2)}, "n": 3}) == path
    assert ck.stale_temporaries(path.parent) == [] and sorted(p.name for p in path.parent.iterdir()) == ["checkpoint.pt"]
    payload = ck.load_checkpoint(path.parent)  # a stage folder names its checkpoint.pt
    assert payload["format"] == ck.FORMAT and payload["n"] == 3 and torch.equal(payload["model"]["w"], torch.ones(2))
    before = path.read_bytes()
    with pytest.raises(TypeError):
        ck.save_checkpoint(path, {"model": {}, "bad": object()})  # refused before anything is written
    assert path.read_bytes() == before and ck.stale_temporaries(path.parent) == []


def test_load_refuses_what_is_not_a_pyfu_checkpoint(tmp_path) -> None:
    with pytest.raises(ck.CheckpointError, match="does not exist"):
        ck.load_checkpoint(tmp_path / "none.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ck.CheckpointError, match="cannot be read safely"):
        ck.load_checkpoint(junk)
    for name, payload in (("other.pt", {"format": "x", "model": {}}), ("nomodel.pt", {"format": ck.FORMAT}),
                          ("list.pt", [1])):
        torch.save(payload, tmp_path / name)
        with pytest.raises(ck.CheckpointError, match=f"{name} is not a pyfu checkpoint"):
            ck.load_checkpoint(tmp_path / name)
    assert ck.resolve_checkpoint_path(junk) == junk and ck.resolve_checkpoint_path(tmp_path) == tmp_path / ck.FILENAME


def test_stale_temporaries_pattern(tmp_path) -> None:
    (tmp_path / ".checkpoint.pt.abc.tmp").write_bytes(b"")
    (tmp_path / "checkpoint.pt").write_bytes(b"")
    (tmp_path / ".other.pt.abc.tmp").write_bytes(b"")
    assert ck.stale_temporaries(tmp_path) == [tmp_path / ".checkpoint.pt.abc.tmp"]
    assert ck.stale_temporaries(tmp_path, "other.pt") == [tmp_path / ".other.pt.abc.tmp"]
    assert ck.stale_temporaries(tmp_path / "absent") == []


def test_cause_words() -> None:
    assert ck._cause(OSError(errno.ENOSPC, "No space left on device")) == "No space left on device"
    wrapped = RuntimeError("writer failed")
    wrapped.__cause__ = OSError(errno.EROFS, "Read-only file system")
    assert ck._cause(wrapped) == "Read-only file system"
    assert ck._cause(RuntimeError("PytorchStreamWriter: No space left")) == "No space left on device"
    assert ck._cause(RuntimeError("[enforce fail] file write failed")) == "the write failed (is the disk full?)"
    assert ck._cause(RuntimeError("first line\nsecond")) == "first line"
    assert ck._cause(RuntimeError()) == "RuntimeError"


def test_names_lists_sorted_with_a_limit() -> None:
    assert ck._names(["b", "a"]) == "a, b"
    assert ck._names([f"k{i}" for i in range(10)], limit=2) == "k0, k1 ... (+8 more)"
    assert ck._names([f"k{i}" for i in range(3)], limit=3) == "k0, k1, k2"


def test_load_model_state_strict_and_lenient() -> None:
    model = Tiny()
    own = {k: v.clone() for k, v in model.state_dict().items()}
    state = {k: torch.full_like(v, 2) for k, v in own.items() if k.startswith("fusion_network.")}
    report = ck.load_model_state(model, state, required=["fusion_network"])
    assert report["loaded"] == ["fusion_network.bias", "fusion_network.weight"] and report["modules"] == ["fusion_network"]
    assert report["missing"] == report["unexpected"] == report["shape_mismatch"] == []
    assert torch.equal(model.fusion_network.weight, torch.full((3, 2), 2.0))
    assert torch.equal(model.lidar_backbone2.weight, own["lidar_backbone2.weight"])  # untouched

    with pytest.raises(ck.CheckpointError, match=r"missing keys \(2\): lidar_backbone2.bias, lidar_backbone2.weight"):
        ck.load_model_state(model, state, required=["lidar_backbone2"], source="ckpt")
    bad = {"fusion_network.weight": torch.zeros(4, 2), "ghost": torch.zeros(1)}
    with pytest.raises(ck.CheckpointError) as error:
        ck.load_model_state(model, bad, source="ckpt")
    message = str(error.value)
    assert message.startswith("ckpt does not fit the model: ")
    assert "unexpected keys (1): ghost" in message and "fusion_network.weight (4, 2) vs (3, 2)" in message
    assert "strict_load: false" in message

    lenient = ck.load_model_state(model, {**bad, "fusion_network.bias": torch.ones(3)}, strict=False)
    assert lenient["loaded"] == ["fusion_network.bias"] and lenient["unexpected"] == ["ghost"]
    assert lenient["shape_mismatch"] == ["fusion_network.weight"] and torch.equal(model.fusion_network.bias, torch.ones(3))
    with pytest.raises(ck.CheckpointError, match=r"not tensors: fusion_network.bias \(list\)"):
        ck.load_model_state(model, {"fusion_network.bias": [1, 2, 3]})


def test_model_state_is_a_detached_cpu_copy_under_the_prefixes() -> None:
    model = Tiny()
    state = ck.model_state(model, ["lidar_backbone"])
    assert sorted(state) == sorted(k for k in model.state_dict() if k.startswith("lidar_backbone."))
    state["lidar_backbone.0.weight"] += 1
    assert not torch.equal(state["lidar_backbone.0.weight"], model.lidar_backbone[0].weight)
    assert not state["lidar_backbone.0.weight"].requires_grad


def test_rng_round_trip_through_a_checkpoint(tmp_path) -> None:
    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    np.random.standard_normal()  # leave a cached gaussian behind
    random.gauss(0, 1)
    saved = ck.capture_rng()
    expected = (torch.rand(3), np.random.rand(3), random.random(), np.random.standard_normal(), random.gauss(0, 1))
    ck.save_checkpoint(tmp_path / "c.pt", {"model": {}, "rng": saved})
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    ck.restore_rng(ck.load_checkpoint(tmp_path / "c.pt")["rng"])
    again = (torch.rand(3), np.random.rand(3), random.random(), np.random.standard_normal(), random.gauss(0, 1))
    assert torch.equal(expected[0], again[0]) and np.array_equal(expected[1], again[1])
    assert expected[2:] == again[2:]


def _record(**overrides) -> ck.CheckpointRecord:
    fields = dict(stage="lidar", complete=True, iteration=5, max_iterations=5, epoch=1, world_size=1,
                  model={"w": torch.zeros(1)}, saved_modules=["lidar_backbone"], optimizer={}, schedule={}, scaler={},
                  rng=[], valid={}, handover={}, fingerprint={}, recipe={}, recipe_yaml="", distributions={}, plugins={})
    return ck.CheckpointRecord(**{**fields, **overrides})


def test_checkpoint_record_payload_round_trip() -> None:
    payload = _record().to_payload()
    assert "rank_checksum" not in payload and "frozen_check" not in payload and payload["torch_version"]
    assert ck.CheckpointRecord.from_payload(payload) == _record()
    with_check = _record(frozen_check={"ok": True}).to_payload()
    assert with_check["frozen_check"] == {"ok": True}
    assert ck.CheckpointRecord.from_payload({**payload, "extra": 1}).stage == "lidar"  # unknown keys ignored
    del payload["epoch"], payload["stage"]
    with pytest.raises(ck.CheckpointError, match="old.pt is not a stage checkpoint: it lacks stage, epoch"):
        ck.CheckpointRecord.from_payload(payload, "old.pt")


def test_check_finite_names_the_bad_tensors() -> None:
    ck.check_finite({"a": torch.ones(2), "i": torch.tensor([1]), "x": "not a tensor"}, "ckpt")
    with pytest.raises(ck.CheckpointError, match=r"ckpt holds non-finite weights \(NaN or inf\) in 2 tensor\(s\): b, c"):
        ck.check_finite({"a": torch.ones(1), "c": torch.tensor([float("inf")]), "b": torch.tensor([float("nan")])}, "ckpt")


def test_the_temporary_file_is_a_hidden_sibling_that_a_failed_write_removes(tmp_path, monkeypatch) -> None:
    path = tmp_path / "stage" / "checkpoint.pt"
    seen: list[list] = []
    real_save = ck.torch.save

    def save(obj, handle):  # while torch writes: exactly one temporary, next to the target, named for it
        seen.append(ck.stale_temporaries(path.parent))
        real_save(obj, handle)

    monkeypatch.setattr(ck.torch, "save", save)
    ck.save_checkpoint(path, {"model": {}})
    assert len(seen[0]) == 1 and seen[0][0].parent == path.parent and seen[0][0].name.startswith(".checkpoint.pt.")
    assert seen[0][0].name.endswith(".tmp") and ck.stale_temporaries(path.parent) == []
    before = path.read_bytes()

    def full_disk(obj, handle):
        handle.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ck.torch, "save", full_disk)
    with pytest.raises(ck.CheckpointWriteError) as error:
        ck.save_checkpoint(path, {"model": {}})
    assert str(error.value) == f"cannot write checkpoint {path}: No space left on device; the previous checkpoint is unchanged"
    assert path.read_bytes() == before and ck.stale_temporaries(path.parent) == []
    fresh = tmp_path / "other" / "checkpoint.pt"
    with pytest.raises(ck.CheckpointWriteError, match="No space left on device; no checkpoint was written$"):
        ck.save_checkpoint(fresh, {"model": {}})
    assert not fresh.exists() and ck.stale_temporaries(fresh.parent) == []

    def interrupted(obj, handle):
        raise KeyboardInterrupt

    monkeypatch.setattr(ck.torch, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):  # not turned into another error; the temporary is gone
        ck.save_checkpoint(path, {"model": {}})
    assert path.read_bytes() == before and ck.stale_temporaries(path.parent) == []


def test_a_folder_that_cannot_be_made_is_a_write_error(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ck.CheckpointWriteError) as error:
        ck.save_checkpoint(blocker / "stage" / "checkpoint.pt", {"model": {}})
    assert str(error.value).startswith(f"cannot write checkpoint {blocker / 'stage' / 'checkpoint.pt'}: ")
    assert str(error.value).endswith(("Not a directory", "File exists"))


def test_loading_refuses_pickled_objects(tmp_path) -> None:
    path = tmp_path / "pickled.pt"
    torch.save({"format": ck.FORMAT, "model": {}, "object": Tiny}, path)  # a class: needs pickle to load
    with pytest.raises(ck.CheckpointError, match="cannot be read safely"):
        ck.load_checkpoint(path)


def test_default_sources_and_single_problems_in_messages() -> None:
    model = Tiny()
    with pytest.raises(ck.CheckpointError) as error:
        ck.load_model_state(model, {"ghost": torch.zeros(1)})  # only an unexpected key
    assert str(error.value) == ("checkpoint does not fit the model: unexpected keys (1): ghost "
                                "(set strict_load: false in the stage to load what fits)")
    with pytest.raises(ck.CheckpointError) as error:
        ck.load_model_state(model, {"fusion_network.bias": torch.zeros(5)})  # only a shape mismatch
    assert str(error.value).startswith("checkpoint does not fit the model: shape mismatch: fusion_network.bias (5,) vs (3,)")
    with pytest.raises(ck.CheckpointError) as error:
        ck.load_model_state(model, {"ghost": torch.zeros(1)}, required=["lidar_backbone2"])
    assert ": missing keys (2): lidar_backbone2.bias, lidar_backbone2.weight; unexpected keys (1): ghost (set" in str(error.value)
    with pytest.raises(ck.CheckpointError, match="^checkpoint is not a stage checkpoint: it lacks stage"):
        ck.CheckpointRecord.from_payload({})
    assert ck._names([f"k{i}" for i in range(9)]) == "k0, k1, k2, k3, k4, k5, k6, k7 ... (+1 more)"


def test_non_plain_values_are_named_with_their_module() -> None:
    from pathlib import PurePosixPath

    with pytest.raises(TypeError, match=r"^checkpoint\.p is a pathlib\.PurePosixPath, not a tensor or primitive$"):
        ck.check_plain({"p": PurePosixPath("x")})


def test_rng_state_stores_numpy_keys_as_int64() -> None:
    state = ck.capture_rng()
    assert state["numpy"]["keys"].dtype == torch.int64 and state["torch"].dtype == torch.uint8
    assert "cuda" not in state or torch.cuda.is_available()
