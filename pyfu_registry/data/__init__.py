"""Data sets (SemanticKITTI, PandaSet, KITTI semantic, synthetic), transforms and loaders.

``collate``, ``build_dataset``, ``FusionDataset`` and ``CameraDataset`` are loaded on first use,
so importing the recipe schema (``data.config``) does not import torch.
"""

from __future__ import annotations

from typing import Any

_LAZY = {
    "collate": "datasets", "build_dataset": "datasets", "FusionDataset": "datasets", "CameraDataset": "datasets",
    "load_label_config": "label_config", "LabelConfig": "label_config",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
