"""Metrics log: one JSON object per line, per stage (``<out_dir>/<stage>/metrics.jsonl``), rank 0 only.

A line torn by a crash mid-write is skipped when read; a resume cuts the log back to the
checkpoint's iteration, so replayed iterations are not recorded twice.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from ..outputs import write_bytes_guarded


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item):
        return _plain(value.item())
    return value


class MetricsLog:
    """Appends records ``{"event": ..., "time": ..., ...}``; disabled (no file) on other ranks."""

    def __init__(self, path: str | Path, enabled: bool = True) -> None:
        self.path = Path(path)
        self.enabled = enabled
        if enabled:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, event: str, **fields: Any) -> None:
        if not self.enabled:
            return
        record = {"event": event, "time": round(time.time(), 3), **_plain(fields)}
        with self.path.open("a") as handle:
            handle.write(json.dumps(record, sort_keys=False) + "\n")

    def reset(self) -> None:
        """Start an empty log (a fresh stage run)."""
        if self.enabled:
            self.path.unlink(missing_ok=True)

    def truncate_after(self, iteration: int) -> None:
        """Keep only the records up to ``iteration`` (and those without one); drop torn lines. Atomic."""
        if not (self.enabled and self.path.is_file()):
            return
        kept = [r for r in read_metrics(self.path) if int(r.get("iteration", 0) or 0) <= iteration]
        text = "".join(json.dumps(r, sort_keys=False) + "\n" for r in kept)
        write_bytes_guarded(self.path, text.encode("utf-8"), "metrics log")


def _records(text: str) -> list[dict[str, Any]]:
    records = []
    for line in text.splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # a line torn by a crash mid-write
            continue
        if isinstance(record, dict):
            records.append(record)
    return records


def read_metrics(path: str | Path, event: str | None = None) -> list[dict[str, Any]]:
    """Records of a metrics log (optionally of one event kind); torn lines are skipped."""
    path = Path(path)
    if not path.is_file():
        return []
    return [r for r in _records(path.read_text()) if event is None or r.get("event") == event]
