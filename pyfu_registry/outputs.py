"""Output folders: checked before anything is written, so a bad ``--out`` is one clear message."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import PyfuError


class OutputError(PyfuError):
    """An output folder that cannot be used (a file, read-only, unreachable)."""


def prepare_output_dir(path: str | Path, what: str = "--out") -> Path:
    """Create ``path`` (and parents) if needed and check files can be written in it.

    Raises :class:`OutputError` naming ``what``, the path and the cause: a file where the folder
    should be, a read-only or full file system, missing permissions."""
    path = Path(path)
    for parent in (path, *path.parents):
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{what} {path}: {parent} is a file, not a folder")
        if parent.exists():
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".pyfu-write-check.", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise OutputError(f"{what} {path} cannot be written: {error.strerror or error}") from error
    return path
