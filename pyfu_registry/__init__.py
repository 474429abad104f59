"""pyfu_registry: plugin registry, recipes, static validation, assembly and training of
Pyramid Fusion Networks for camera+lidar 3D semantic segmentation.

The public names below load on first use, so importing a light submodule (the pytest
plugin, the hook specifications) does not import the whole package.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "PLUGIN_API_VERSION": "interfaces", "BackboneFeatures": "interfaces", "CameraBackbone": "interfaces",
    "FusionBlock": "interfaces", "Head": "interfaces", "LidarBackbone": "interfaces", "PluginParams": "interfaces",
    "GraphPlan": "graph", "PyFuModel": "graph", "PyFuOutput": "graph", "build_model": "graph",
    "validate_recipe": "graph", "Recipe": "recipe", "load_recipe": "recipe", "get_registry": "registry",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'pyfu_registry' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
