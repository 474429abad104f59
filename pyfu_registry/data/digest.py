"""A data set's digest: what a stage fingerprint and the class-weight cache know of the data's content.

Computed from ``stats.json`` (its bytes) and the list of the data root's files with their sizes
and modification times (``predictions`` folders and hidden files left out: written beside the
data by ``pyfu predict``, not part of it). A data set regenerated or edited in place gets another
digest, so its stages are never reused as the old ones. Reading the file list costs one ``stat``
per file; the result is cached per process, keyed by the root's and ``stats.json``'s own stat.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

STATS_FILE = "stats.json"

#: Folders under a data root that hold outputs, not data.
SKIPPED_DIRS = frozenset({"predictions"})

_CACHE: dict[tuple, str] = {}


def _key(root: Path) -> tuple:
    def stat(path: Path) -> tuple:
        try:
            info = path.stat()
        except OSError:
            return ()
        return (info.st_ino, info.st_size, info.st_mtime_ns)

    return (str(root), stat(root), stat(root / STATS_FILE))


def data_digest(root: str | Path) -> str:
    """``sha256:<20 hex>`` of the data set under ``root`` (``missing:<root>`` when it is not a folder)."""
    root = Path(root).resolve()
    if not root.is_dir():
        return f"missing:{root}"
    key = _key(root)
    if key in _CACHE:
        return _CACHE[key]
    digest = hashlib.sha256()
    stats = root / STATS_FILE
    if stats.is_file():
        digest.update(b"stats:" + stats.read_bytes() + b"\n")
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and d not in SKIPPED_DIRS)
        for name in sorted(files):
            if name.startswith("."):
                continue
            path = os.path.join(folder, name)
            try:
                info = os.stat(path)
            except OSError:
                continue
            rel = os.path.relpath(path, root)
            digest.update(f"{rel}\0{info.st_size}\0{info.st_mtime_ns}\n".encode("utf-8", "surrogateescape"))
    value = "sha256:" + digest.hexdigest()[:20]
    _CACHE[key] = value
    return value
