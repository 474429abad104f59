"""A data set's digest: what a stage fingerprint and the class-weight cache know of the data's content.

The *listing* digest covers ``stats.json`` (its bytes) and the list of the data root's files with
their sizes and modification times (``predictions`` folders and hidden files left out: written
beside the data by ``pyfu predict``, not part of it). ``pyfu data synth`` also writes
``data_digest.json``: a digest of every file's bytes, with the listing it was taken over. While the
listing is unchanged that content digest is the data set's digest (the same data regenerated
gives the same digest, so its stages are reused); once a file is added, removed or rewritten it
no longer applies and the listing digest is used. Either way a data set regenerated or edited in
place with other content gets another digest, so its stages are never reused as the old ones.
Reading the file list costs one ``stat`` per file; the result is cached per process, keyed by the
root's and ``stats.json``'s own stat.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from typing import Any
from pathlib import Path

STATS_FILE = "stats.json"
#: Written by ``pyfu data synth``: the content digest and the listing it was taken over.
DIGEST_FILE = "data_digest.json"
DIGEST_FORMAT = "pyfu-data-digest/1"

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


def hash_file(path: str | Path, digest: Any = None) -> Any:
    """Feed ``path``'s bytes into ``digest`` (a new SHA-256 when None), a megabyte at a time; return it."""
    digest = digest if digest is not None else hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest


def _data_files(root: Path) -> Iterator[tuple[str, str]]:
    """``(path relative to root, absolute path)`` of the data's files, in a fixed order."""
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and d not in SKIPPED_DIRS)
        for name in sorted(files):
            if name.startswith(".") or (name == DIGEST_FILE and folder == str(root)):
                continue
            path = os.path.join(folder, name)
            yield os.path.relpath(path, root), path


def listing_digest(root: Path) -> str:
    """``sha256:<20 hex>`` over ``stats.json``'s bytes and every data file's name, size and time."""
    digest = hashlib.sha256()
    stats = root / STATS_FILE
    if stats.is_file():
        digest.update(b"stats:" + stats.read_bytes() + b"\n")
    for rel, path in _data_files(root):
        try:
            info = os.stat(path)
        except OSError:
            continue
        digest.update(f"{rel}\0{info.st_size}\0{info.st_mtime_ns}\n".encode("utf-8", "surrogateescape"))
    return "sha256:" + digest.hexdigest()[:20]


def content_digest(root: Path) -> str:
    """``sha256:<20 hex>`` over every data file's name and bytes (what ``data synth`` records)."""
    digest = hashlib.sha256()
    for rel, path in _data_files(root):
        digest.update(f"{rel}\0".encode("utf-8", "surrogateescape"))
        hash_file(path, digest)
        digest.update(b"\n")
    return "sha256:" + digest.hexdigest()[:20]


def write_data_digest(root: str | Path) -> str:
    """Record the content digest of the data set under ``root`` in ``data_digest.json`` (atomically,
    through the guarded write path) and return it; ``data synth`` calls it once the data is whole."""
    from ..outputs import write_bytes_guarded

    root = Path(root).resolve()
    record = {"format": DIGEST_FORMAT, "content": content_digest(root), "listing": listing_digest(root)}
    write_bytes_guarded(root / DIGEST_FILE, (json.dumps(record, indent=2) + "\n").encode("utf-8"), "data digest")
    _CACHE.clear()
    return str(record["content"])


def _recorded(root: Path, listing: str) -> str | None:
    """The content digest ``data_digest.json`` records, when it was taken over this very listing."""
    try:
        record = json.loads((root / DIGEST_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("format") != DIGEST_FORMAT or record.get("listing") != listing:
        return None
    content = record.get("content")
    return content if isinstance(content, str) and content.startswith("sha256:") else None


def data_digest(root: str | Path) -> str:
    """The data set's digest (``missing:<root>`` when it is not a folder): the content digest
    ``data synth`` recorded while the files are as it wrote them, else the listing digest."""
    root = Path(root).resolve()
    if not root.is_dir():
        return f"missing:{root}"
    key = _key(root)
    if key in _CACHE:
        return _CACHE[key]
    listing = listing_digest(root)
    value = _recorded(root, listing) or listing
    _CACHE[key] = value
    return value
