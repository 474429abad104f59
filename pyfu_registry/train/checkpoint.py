"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)`` only.

A checkpoint holds tensors and primitive containers only (no pickled objects): the model state
of the parts a stage hands on, the resolved recipe (plain dict and YAML text), plugin
distributions and versions, optimizer / schedule / gradient-scaler states, the RNG states of
every rank (torch, CUDA, numpy, python — as tensors and lists), iteration and epoch.
"""

from __future__ import annotations

import os
import random
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import PyfuError
from .freeze import in_scope, top_level

FORMAT = "pyfu-checkpoint/1"
FILENAME = "checkpoint.pt"


class CheckpointError(PyfuError):
    """A checkpoint that is missing, unreadable or does not fit the model."""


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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(dict(payload, format=FORMAT), handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def resolve_checkpoint_path(path: str | Path) -> Path:
    """A checkpoint file, or a stage folder holding ``checkpoint.pt``."""
    path = Path(path)
    return path / FILENAME if path.is_dir() else path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` (tensors and primitives only) onto the CPU."""
    path = resolve_checkpoint_path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # unreadable, truncated or holding pickled objects
        raise CheckpointError(f"checkpoint {path} cannot be read safely: {error}") from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or "model" not in payload:
        raise CheckpointError(f"{path} is not a pyfu checkpoint (format {FORMAT})")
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
