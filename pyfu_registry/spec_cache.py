"""An on-disk cache of static specs that are expensive to derive (a timm model's taps need timm's
import and a meta-device model): later processes validate a recipe without building anything.

Entries are JSON values under a key that names everything the value depends on (the caller puts
library versions and a digest of its own source in it), in one JSON file per cache name under
``$PYFU_CACHE_DIR`` (default ``$XDG_CACHE_HOME/pyfu`` or ``~/.cache/pyfu``; an empty
``PYFU_CACHE_DIR`` turns the cache off). A missing, unreadable or corrupt file is an empty cache,
never an error; writes are atomic (a temporary file, then a rename). Each entry carries a digest
of its key and value: an edited or damaged entry is named on stderr and not used (the caller
derives the value again and checks what it reads against its own spec types).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

CACHE_ENV = "PYFU_CACHE_DIR"


def cache_dir() -> Path | None:
    """Where the caches live, or None when ``PYFU_CACHE_DIR`` is set empty (cache off)."""
    configured = os.environ.get(CACHE_ENV)
    if configured is not None:
        return Path(configured) if configured.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pyfu"


def source_digest(path: str | Path) -> str:
    """12 hex characters of SHA-256 over a source file: a key part that changes with the code."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


class SpecCache:
    """A named JSON cache; ``get`` and ``put`` by a key mapping (serialised canonically)."""

    def __init__(self, name: str) -> None:
        self.name = name

    @property
    def path(self) -> Path | None:
        folder = cache_dir()
        return folder / f"{self.name}.json" if folder is not None else None

    @staticmethod
    def _key(key: dict[str, Any]) -> str:
        return json.dumps(key, sort_keys=True, separators=(",", ":"))

    def _read(self) -> dict[str, Any]:
        path = self.path
        if path is None:
            return {}
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    @staticmethod
    def _digest(key: str, value: Any) -> str:
        text = json.dumps([key, value], sort_keys=True, separators=(",", ":"))
        return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:20]

    def get(self, key: dict[str, Any]) -> Any | None:
        """The value stored under ``key``, or None (also for an entry whose digest does not match, said once)."""
        text = self._key(key)
        entry = self._read().get(text)
        if entry is None:
            return None
        if isinstance(entry, dict) and set(entry) == {"value", "digest"} and \
                entry["digest"] == self._digest(text, entry["value"]):
            return entry["value"]
        self.refuse(key, "does not match its digest (edited or damaged)")
        return None

    def refuse(self, key: dict[str, Any], why: str) -> None:
        """Say on stderr that the entry under ``key`` is not used, and why (the value is derived again)."""
        print(f"pyfu: spec cache {self.path}: the entry for {self._key(key)[:120]} {why}; deriving it again",
              file=sys.stderr)

    def put(self, key: dict[str, Any], value: Any) -> None:
        """Store ``value`` (JSON data) under ``key``; a cache that cannot be written is skipped silently."""
        path = self.path
        if path is None:
            return
        data = self._read()
        text = self._key(key)
        data[text] = {"value": value, "digest": self._digest(text, value)}
        tmp: str | None = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            handle, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            with os.fdopen(handle, "w", encoding="utf-8") as stream:
                json.dump(data, stream, sort_keys=True)
            os.replace(tmp, path)
        except OSError:  # a read-only home or a full disk: validation still works, only slower
            if tmp is not None:
                Path(tmp).unlink(missing_ok=True)
