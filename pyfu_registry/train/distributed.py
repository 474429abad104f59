"""Distributed training through ``torchrun``: process group from its environment (``env://``),
NCCL on CUDA and gloo on CPU, rank-0 helpers, and cross-rank parameter checks.

Nothing home-made for rendezvous: ``torchrun`` sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR`` and ``MASTER_PORT``; :func:`init_distributed` hands them to
``torch.distributed.init_process_group``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from ..errors import PyfuError
from .freeze import tensor_bytes


@dataclass(frozen=True)
class DistContext:
    """Where this process runs: rank, world size, device, and whether a process group exists."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None

    @property
    def enabled(self) -> bool:
        return self.backend is not None

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def launched_by_torchrun() -> bool:
    """True when the torchrun (elastic) environment variables are present."""
    return all(k in os.environ for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"))


def resolve_device(preference: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> CUDA when available (``cuda:LOCAL_RANK``) else CPU; ``cpu``; ``cuda``; ``cuda:N``."""
    if preference == "auto":
        preference = "cuda" if torch.cuda.is_available() else "cpu"
    if preference.startswith("cuda"):
        if not torch.cuda.is_available():
            raise PyfuError(f"train.device is {preference!r} but no CUDA device is available")
        if preference == "cuda":
            return torch.device("cuda", local_rank % torch.cuda.device_count())
        return torch.device(preference)
    if preference != "cpu":
        raise PyfuError(f"train.device {preference!r} is not one of auto, cpu, cuda, cuda:N")
    return torch.device("cpu")


#: Minutes a collective waits for the other ranks (``train.collective_timeout_min``'s default).
DEFAULT_TIMEOUT_MIN = 10.0


class RankLost(PyfuError):
    """A collective failed or timed out: another rank died or stopped."""


def collective_failure(error: BaseException) -> bool:
    """Whether ``error`` is a process-group collective that failed (a peer gone, a timeout)."""
    if isinstance(error, getattr(dist, "DistError", ())):
        return True
    text = str(error)
    return any(s in text for s in ("gloo", "Gloo", "NCCL", "Connection closed", "Connection reset",
                                   "Timed out", "timed out", "Broken pipe"))


def lost_rank_message(ctx: DistContext, stage: str, error: BaseException, timeout_min: float) -> str:
    """Our message for a failed collective: this rank, the stage, what torch said, what to look at."""
    first = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
    return (f"rank {ctx.rank} of {ctx.world_size}: stage {stage!r}: lost contact with the other ranks "
            f"({first}); another rank died or stopped (its own log says why); collectives wait at most "
            f"train.collective_timeout_min = {timeout_min:g} min")


def init_distributed(device_preference: str = "auto", timeout_min: float = DEFAULT_TIMEOUT_MIN) -> DistContext:
    """Join the process group torchrun prepared (if any), with collectives bounded by ``timeout_min``
    minutes; otherwise a single-process context."""
    if not launched_by_torchrun():
        return DistContext(device=resolve_device(device_preference))
    rank, world, local = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), int(os.environ["LOCAL_RANK"])
    device = resolve_device(device_preference, local)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        kwargs: dict[str, Any] = {"backend": backend, "init_method": "env://", "timeout": timedelta(minutes=timeout_min)}
        if device.type == "cuda":
            kwargs["device_id"] = device
        dist.init_process_group(**kwargs)
    return DistContext(rank=rank, world_size=world, local_rank=local, device=device, backend=backend)


def shutdown(ctx: DistContext) -> None:
    """Leave the process group (when this context joined one)."""
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        if ctx.device.type == "cuda":
            dist.barrier(device_ids=[ctx.device.index])
        else:
            dist.barrier()


def gather_objects(ctx: DistContext, obj: Any) -> list[Any]:
    """Every rank's ``obj`` (picklable, sent over the process group only, never written as pickle)."""
    if not ctx.enabled:
        return [obj]
    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast_state(module: nn.Module, ctx: DistContext) -> None:
    """Copy rank 0's parameters and buffers to every rank (e.g. BN statistics after training)."""
    if not ctx.enabled:
        return
    with torch.no_grad():
        for tensor in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(tensor.data, src=0)


def reduce_mean(value: float, ctx: DistContext) -> float:
    """Mean of a scalar over ranks."""
    if not ctx.enabled:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    return float(t.item()) / ctx.world_size


def rank_checksum(module: nn.Module) -> torch.Tensor:
    """Order-sensitive integer checksum of every parameter and buffer's bytes (int64 vector of 2)."""
    import hashlib

    h = hashlib.sha256()
    for name, value in sorted(module.state_dict().items()):
        h.update(name.encode())
        h.update(tensor_bytes(value))
    digest = h.digest()
    return torch.tensor([int.from_bytes(digest[:7], "little"), int.from_bytes(digest[7:14], "little")], dtype=torch.int64)


def check_identical(module: nn.Module, ctx: DistContext) -> dict[str, Any]:
    """All-reduce (MIN and MAX) each rank's checksum: equal extremes mean identical state on all ranks."""
    local = rank_checksum(module)
    if not ctx.enabled:
        return {"world_size": 1, "identical": True, "checksum": [int(v) for v in local]}
    device = ctx.device if ctx.backend == "nccl" else torch.device("cpu")
    low, high = local.clone().to(device), local.clone().to(device)
    dist.all_reduce(low, op=dist.ReduceOp.MIN)
    dist.all_reduce(high, op=dist.ReduceOp.MAX)
    per_rank = gather_objects(ctx, [int(v) for v in local])
    return {"world_size": ctx.world_size, "identical": bool(torch.equal(low, high)),
            "checksum": [int(v) for v in local], "per_rank": per_rank}


def any_rank(ctx: DistContext, flag: bool) -> bool:
    """True on every rank when ``flag`` is True on any rank (no communication when not distributed)."""
    if not ctx.enabled:
        return flag
    value = torch.tensor([1.0 if flag else 0.0], device=ctx.device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item() > 0)
