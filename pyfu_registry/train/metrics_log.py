"""Metrics log: one JSON object per line, per stage (``<out_dir>/<stage>/metrics.jsonl``), rank 0 only."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any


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


def read_metrics(path: str | Path, event: str | None = None) -> list[dict[str, Any]]:
    """Records of a metrics log (optionally of one event kind)."""
    path = Path(path)
    if not path.is_file():
        return []
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in records if event is None or r.get("event") == event]
