"""The fusion stage's optional start of the pyramid head from the trained lidar backbone's
semantic head (``model.head.params.init_from_lidar_head``; paper Table I, PFB-only rows)."""

from __future__ import annotations

import sys

import torch
from torch import nn

from ..errors import PyfuError
from ..layers import SemanticHead
from ..recipe.schema import Recipe

#: The recipe path of the option, named by every message about it.
OPTION = "model.head.params.init_from_lidar_head"


class HeadInitError(PyfuError):
    """The pyramid head cannot start from the lidar backbone's semantic head (structures differ)."""


def wants_lidar_head(recipe: Recipe) -> bool:
    """Whether the recipe asks the pyramid head to start from the lidar backbone's semantic head."""
    head = recipe.model.head
    return head is not None and bool(head.params.get("init_from_lidar_head", False))


def lidar_semantic_head(recipe: Recipe, lidar_backbone: nn.Module) -> SemanticHead:
    """The lidar backbone's own semantic head: its one direct ``SemanticHead`` child."""
    heads = [m for m in lidar_backbone.children() if isinstance(m, SemanticHead)]
    if len(heads) != 1:
        raise HeadInitError(
            f"recipe {recipe.label}: {OPTION} is set but the lidar backbone "
            f"{recipe.model.lidar_backbone.name!r} has {len(heads)} semantic heads (needs exactly one)")
    return heads[0]


def copy_lidar_head(recipe: Recipe, model: nn.Module) -> int:
    """Copy every tensor of the pyramid head from the lidar backbone's semantic head, strictly:
    each head tensor needs a source of the same name and shape, else nothing is copied. Returns the count."""
    head = model.fusion_network.head
    source = lidar_semantic_head(recipe, model.lidar_backbone).state_dict()
    target = head.state_dict()
    for key, tensor in target.items():
        found = source.get(key)
        if found is None or found.shape != tensor.shape:
            have = "missing" if found is None else f"shape {tuple(found.shape)}"
            raise HeadInitError(
                f"recipe {recipe.label}: {OPTION}: the pyramid head's {key!r} (shape {tuple(tensor.shape)}) "
                f"has no match in the lidar backbone's semantic head ({have}); the head's levels and "
                "channels must equal the lidar head's (model.fusion.neck.channels = the lidar fpn_channels, "
                "head channels / dpc_levels = the lidar head's), or set it to false")
    with torch.no_grad():
        for key, tensor in target.items():
            tensor.copy_(source[key])
    return len(target)


def start_head_from_lidar(recipe: Recipe, model: nn.Module, handed_over: list[str]) -> None:
    """At a fresh fusion stage's start: copy the lidar head into the pyramid head when asked
    (said on stderr), unless the fusion network itself was handed over."""
    if not wants_lidar_head(recipe) or getattr(model, "fusion_network", None) is None:
        return
    if "fusion_network" in handed_over:
        print(f"pyfu: fusion stage: the pyramid head was handed over with the fusion network; "
              f"{OPTION} left it as loaded", file=sys.stderr)
        return
    count = copy_lidar_head(recipe, model)
    print(f"pyfu: fusion stage: pyramid head starts from the lidar backbone's semantic head "
          f"({count} tensors, {OPTION})", file=sys.stderr)
