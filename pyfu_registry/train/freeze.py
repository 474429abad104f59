"""Frozen means frozen: no gradients, not optimised, normalisation statistics untouched.

A stage names its trainable top-level submodules (``lidar_backbone``, ``camera_backbone``,
``fusion_network``); everything else is frozen: ``requires_grad`` off (so it is neither in the
optimizer nor in DDP's gradient buckets — DDP only registers parameters that require grad) and
kept in eval mode whenever the model is switched to train mode. Digests of parameters *and*
buffers prove afterwards that nothing frozen moved.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping

import torch
from torch import nn


def top_level(name: str) -> str:
    """The top-level submodule a state-dict key belongs to (``lidar_backbone.x.w`` -> ``lidar_backbone``)."""
    return name.split(".", 1)[0]


def in_scope(name: str, prefixes: Iterable[str]) -> bool:
    """True when ``name`` is ``p`` or lies under ``p.`` for one of ``prefixes``."""
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def apply_freeze(model: nn.Module, trainable: Iterable[str]) -> list[str]:
    """Set ``requires_grad`` from the trainable prefixes; returns the frozen top-level names."""
    trainable = tuple(trainable)
    for name, param in model.named_parameters():
        param.requires_grad_(in_scope(name, trainable))
    return sorted({n for n, _ in model.named_children() if n not in trainable})


def set_train_mode(model: nn.Module, trainable: Iterable[str], mode: bool = True) -> None:
    """``model.train(mode)`` but with every non-trainable child kept in eval mode."""
    trainable = tuple(trainable)
    model.train(mode)
    for name, child in model.named_children():
        if name not in trainable:
            child.eval()


def trainable_parameters(model: nn.Module, prefixes: Iterable[str]) -> list[tuple[str, nn.Parameter]]:
    """Named parameters under ``prefixes`` that require grad, in module order."""
    prefixes = tuple(prefixes)
    return [(n, p) for n, p in model.named_parameters() if p.requires_grad and in_scope(n, prefixes)]


def tensor_bytes(tensor: torch.Tensor) -> bytes:
    """Exact bytes of a tensor (any dtype), on the CPU."""
    flat = tensor.detach().to("cpu").contiguous().reshape(-1)
    return flat.view(torch.uint8).numpy().tobytes() if flat.numel() else b""


def state_digest(state: Mapping[str, torch.Tensor], prefixes: Iterable[str] | None = None) -> str:
    """SHA-256 over names, dtypes, shapes and bytes of the entries under ``prefixes`` (all if None)."""
    prefixes = None if prefixes is None else tuple(prefixes)
    h = hashlib.sha256()
    for name in sorted(state):
        if prefixes is not None and not in_scope(name, prefixes):
            continue
        value = state[name]
        h.update(f"{name}|{value.dtype}|{tuple(value.shape)}|".encode())
        h.update(tensor_bytes(value))
    return h.hexdigest()


def module_digests(model: nn.Module, prefixes: Iterable[str]) -> dict[str, str]:
    """Per top-level prefix: digest of its parameters and buffers (the state dict)."""
    state = model.state_dict()
    return {p: state_digest(state, [p]) for p in prefixes}


def checkpoint_digests(state: Mapping[str, torch.Tensor], prefixes: Iterable[str]) -> dict[str, str]:
    """The same digests computed from a checkpoint's model state."""
    return {p: state_digest(state, [p]) for p in prefixes}


def float_checksum(state: Mapping[str, torch.Tensor], prefixes: Iterable[str] | None = None) -> float:
    """Human-readable checksum: sum of all floating entries in float64 (for logs only)."""
    prefixes = None if prefixes is None else tuple(prefixes)
    total = 0.0
    for name, value in state.items():
        if (prefixes is None or in_scope(name, prefixes)) and value.is_floating_point():
            total += float(value.detach().double().sum())
    return total
