"""Built-in training loggers: TensorBoard and MLflow (each needs its optional extra installed)."""

from __future__ import annotations

import importlib
from types import ModuleType

from pyfu_registry.errors import PyfuError


def require(module: str, extra: str) -> ModuleType:
    """``module`` imported, or an error with the extra's install line (a logger failure, reported by name)."""
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise PyfuError(f"the {extra} package is not installed ({error}); pip install -e \".[{extra}]\" "
                        f"(or pip install {extra})") from None
