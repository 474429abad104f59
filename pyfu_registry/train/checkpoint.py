"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)`` only, and carrying a
digest of their whole content (every tensor's bytes, every value) verified on every load.

A checkpoint holds tensors and primitive containers only (no pickled objects): the model state
of the parts a stage hands on, the resolved recipe (plain dict and YAML text), plugin
distributions and versions, optimizer / schedule / gradient-scaler states, the RNG states of
every rank (torch, CUDA, numpy, python — as tensors and lists), iteration and epoch.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import PyfuError
from ..outputs import current_umask
from ..outputs import error_cause as _cause
from .freeze import in_scope, top_level

FORMAT = "pyfu-checkpoint/1"
FILENAME = "checkpoint.pt"

#: The payload key of the content digest (``sha256:<hex>`` over everything else, :func:`payload_digest`).
DIGEST_KEY = "digest"


class CheckpointError(PyfuError):
    """A checkpoint that is missing, unreadable or does not fit the model."""


class CheckpointWriteError(CheckpointError, OSError):
    """A checkpoint that could not be written (full disk, read-only folder); the previous one stands."""


_PLAIN = (str, int, float, bool, type(None))


def check_plain(value: Any, where: str = "checkpoint") -> None:
    """Raise ``TypeError`` unless ``value`` holds only tensors and primitive containers
    (what ``torch.load(weights_only=True)`` reads back)."""
    if isinstance(value, torch.Tensor) or type(value) in _PLAIN:
        return
    if type(value) in (list, tuple):
        for i, item in enumerate(value):
            check_plain(item, f"{where}[{i}]")
        return
    if type(value) is dict:
        for key, item in value.items():
            if type(key) not in _PLAIN:
                raise TypeError(f"{where}: key {key!r} is a {type(key).__name__}")
            check_plain(item, f"{where}.{key}")
        return
    raise TypeError(f"{where} is a {type(value).__module__}.{type(value).__name__}, not a tensor or primitive")


def save_checkpoint(path: str | Path, payload: Mapping[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically (temporary file in the same folder + ``os.replace``).

    The payload must hold tensors and primitive containers only (checked first)."""
    check_plain(dict(payload))
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as error:
        raise CheckpointWriteError(f"cannot write checkpoint {path}: {_cause(error)}") from error
    try:
        content = {k: v for k, v in payload.items() if k != DIGEST_KEY}
        content["format"] = FORMAT
        content[DIGEST_KEY] = payload_digest(content)
        with os.fdopen(fd, "wb") as handle:
            torch.save(content, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~current_umask())  # like any other output, not mkstemp's 0600
        os.replace(tmp, path)
    except (OSError, RuntimeError) as error:  # torch reports a failed write as RuntimeError (inline_container)
        Path(tmp).unlink(missing_ok=True)
        kept = "the previous checkpoint is unchanged" if path.is_file() else "no checkpoint was written"
        raise CheckpointWriteError(f"cannot write checkpoint {path}: {_cause(error)}; {kept}") from error
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def payload_digest(payload: Mapping[str, Any]) -> str:
    """SHA-256 over ``payload`` without its digest: keys in order, every value, every tensor's dtype,
    shape and bytes. A flipped byte anywhere (weights, optimizer, recipe) changes it."""
    digest = hashlib.sha256()
    _feed(digest, {k: v for k, v in payload.items() if k != DIGEST_KEY})
    return "sha256:" + digest.hexdigest()


def _feed(digest: Any, value: Any) -> None:
    if isinstance(value, torch.Tensor):
        flat = value.detach().to("cpu").contiguous().reshape(-1)
        digest.update(f"T{flat.dtype}{tuple(value.shape)}|".encode())
        if flat.numel():
            digest.update(memoryview(flat.view(torch.uint8).numpy()))
    elif isinstance(value, dict):
        digest.update(f"D{len(value)}|".encode())
        for key in sorted(value, key=lambda k: (type(k).__name__, str(k))):
            digest.update(f"K{type(key).__name__}:{key!s}|".encode())
            _feed(digest, value[key])
    elif isinstance(value, (list, tuple)):
        digest.update(f"L{len(value)}|".encode())
        for item in value:
            _feed(digest, item)
    else:
        digest.update(f"V{json.dumps(value)}|".encode())


def verify_digest(payload: Mapping[str, Any], path: Path) -> None:
    """Refuse a checkpoint without a digest or whose content does not match it (flipped bytes, edits)."""
    recorded = payload.get(DIGEST_KEY)
    if not isinstance(recorded, str):
        raise CheckpointError(f"checkpoint {path} records no content digest (written by an older pyfu or by "
                              "another tool), so its content cannot be checked: retrain it or train into a new folder")
    actual = payload_digest(payload)
    if actual != recorded:
        raise CheckpointError(f"checkpoint {path} is corrupt: its content does not match its digest "
                              f"(recorded {recorded[:19]}..., content {actual[:19]}...); retrain the stage "
                              "or restore the file")


def resolve_checkpoint_path(path: str | Path) -> Path:
    """A checkpoint file, or a stage folder holding ``checkpoint.pt``."""
    path = Path(path)
    return path / FILENAME if path.is_dir() else path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` (tensors and primitives only) onto the CPU and
    verify its content digest (:func:`verify_digest`)."""
    path = resolve_checkpoint_path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # unreadable, truncated or holding pickled objects
        raise CheckpointError(f"checkpoint {path} cannot be read safely: {error}") from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or "model" not in payload:
        raise CheckpointError(f"{path} is not a pyfu checkpoint (format {FORMAT})")
    verify_digest(payload, path)
    return payload


def _names(keys: Iterable[str], limit: int = 8) -> str:
    keys = sorted(keys)
    more = f" ... (+{len(keys) - limit} more)" if len(keys) > limit else ""
    return ", ".join(keys[:limit]) + more


def load_model_state(
    model: nn.Module, state: Mapping[str, torch.Tensor], *, required: Iterable[str] = (),
    strict: bool = True, source: str = "checkpoint",
) -> dict[str, list[str]]:
    """Load ``state`` into ``model``.

    Strict (the default): every checkpoint key must exist in the model with the same shape
    (else "unexpected"), and every model key under the ``required`` top-level prefixes must be in
    the checkpoint (else "missing"); either is a :class:`CheckpointError` naming the keys. With
    ``strict=False`` mismatching keys are skipped and reported. Returns what was loaded/skipped.
    """
    required = tuple(required)
    not_tensors = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise CheckpointError(f"{source}: model entries that are not tensors: "
                              + _names(f"{k} ({type(state[k]).__name__})" for k in not_tensors))
    own = model.state_dict()
    unexpected = [k for k in state if k not in own]
    shape = [k for k in state if k in own and tuple(state[k].shape) != tuple(own[k].shape)]
    missing = [k for k in own if in_scope(k, required) and k not in state]
    if strict and (unexpected or shape or missing):
        parts = []
        if missing:
            parts.append(f"missing keys ({len(missing)}): {_names(missing)}")
        if unexpected:
            parts.append(f"unexpected keys ({len(unexpected)}): {_names(unexpected)}")
        if shape:
            parts.append("shape mismatch: " + _names(f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}" for k in shape))
        raise CheckpointError(
            f"{source} does not fit the model: " + "; ".join(parts)
            + " (set strict_load: false in the stage to load what fits)")
    loadable = {k: v for k, v in state.items() if k in own and k not in shape}
    merged = dict(own)
    merged.update(loadable)
    model.load_state_dict(merged, strict=True)
    return {"loaded": sorted(loadable), "unexpected": sorted(unexpected), "shape_mismatch": sorted(shape),
            "missing": sorted(missing), "modules": sorted({top_level(k) for k in loadable})}


def model_state(model: nn.Module, prefixes: Iterable[str]) -> dict[str, torch.Tensor]:
    """CPU copies of the model's state entries under ``prefixes``."""
    prefixes = tuple(prefixes)
    return {k: v.detach().to("cpu").clone() for k, v in model.state_dict().items() if in_scope(k, prefixes)}


# --- RNG states as tensors / lists -------------------------------------------------------------

def capture_rng() -> dict[str, Any]:
    """This process's RNG states (torch CPU, every CUDA device, numpy legacy, python) as tensors/lists."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                  "pos": int(pos), "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "python": {"version": int(version), "internal": [int(v) for v in internal],
                   "gauss": None if gauss is None else float(gauss)},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = [s.cpu() for s in torch.cuda.get_rng_state_all()]
    return state


def restore_rng(state: Mapping[str, Any]) -> None:
    """Restore what :func:`capture_rng` captured."""
    torch.set_rng_state(state["torch"].to(torch.uint8))
    np_state = state["numpy"]
    np.random.set_state((np_state["kind"], np_state["keys"].numpy().astype(np.uint32), int(np_state["pos"]),
                         int(np_state["has_gauss"]), float(np_state["cached_gaussian"])))
    py = state["python"]
    random.setstate((int(py["version"]), tuple(int(v) for v in py["internal"]), py["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        for device, cuda_state in enumerate(state["cuda"][: torch.cuda.device_count()]):
            torch.cuda.set_rng_state(cuda_state.to(torch.uint8), device)


# --- the checkpoint record ---------------------------------------------------------------------

@dataclass
class CheckpointRecord:
    """What a stage checkpoint holds, as typed fields (the payload keys are the field names)."""

    stage: str
    complete: bool
    iteration: int
    max_iterations: int
    epoch: int
    world_size: int
    model: dict[str, torch.Tensor]
    saved_modules: list[str]
    optimizer: dict[str, Any]
    schedule: dict[str, Any]
    scaler: dict[str, Any]
    rng: list[dict[str, Any]]
    valid: dict[str, Any]
    handover: dict[str, Any]
    fingerprint: dict[str, Any]
    recipe: dict[str, Any]
    recipe_yaml: str
    distributions: dict[str, str]
    plugins: dict[str, str]
    torch_version: str = str(torch.__version__)
    rank_checksum: dict[str, Any] | None = None
    frozen_check: dict[str, Any] | None = None

    def to_payload(self) -> dict[str, Any]:
        """Plain payload for :func:`save_checkpoint` (optional end-of-stage fields only when set)."""
        payload = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: v for k, v in payload.items() if v is not None or k not in ("rank_checksum", "frozen_check")}

    @classmethod
    def from_payload(cls, payload: Mapping[str, Any], source: str = "checkpoint") -> CheckpointRecord:
        """The record of a loaded stage checkpoint; a :class:`CheckpointError` naming what is missing."""
        names = [f.name for f in fields(cls)]
        required = [f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING]
        missing = [k for k in required if k not in payload]
        if missing:
            raise CheckpointError(f"{source} is not a stage checkpoint: it lacks {', '.join(missing)}")
        return cls(**{k: payload[k] for k in names if k in payload})


def stale_temporaries(folder: Path, name: str = FILENAME) -> list[Path]:
    """Temporary files a killed :func:`save_checkpoint` left in ``folder``."""
    return sorted(folder.glob(f".{name}.*.tmp")) if folder.is_dir() else []


def check_finite(state: Mapping[str, torch.Tensor], source: str) -> None:
    """Refuse a model state with NaN/inf values, naming the tensors."""
    bad = [k for k, v in state.items()
           if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{source} holds non-finite weights (NaN or inf) in {len(bad)} tensor(s): {_names(bad)}")
