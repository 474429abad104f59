"""Progress lines for commands made of a few long phases (``pyfu export``, ``pyfu graph``).

One line on stderr as each phase starts, numbered and with the seconds spent so far, and one
when the command is done, so a newcomer on a slow or busy machine sees what it is doing. Only
when stderr is a terminal (like tqdm's bars with ``disable=None``): logs, pipes and the error
message's first line stay as they were; stdout (tables, ``--json``) is never touched.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Phases:
    """``pyfu export: [2/5] load the checkpoint (3 s so far)`` lines, one per :meth:`start`."""

    def __init__(self, command: str, total: int, *, enabled: bool | None = None, stream: TextIO | None = None) -> None:
        self.command = command
        self.total = total
        self.stream = stream or sys.stderr
        self.enabled = interactive(self.stream) if enabled is None else enabled
        self.count = 0
        self.t0 = time.perf_counter()

    def _print(self, text: str) -> None:
        if self.enabled:
            print(f"{self.command}: {text}", file=self.stream, flush=True)

    def start(self, name: str) -> None:
        """The next phase begins."""
        self.count += 1
        self._print(f"[{self.count}/{self.total}] {name} ({self.elapsed():.0f} s so far)")

    def done(self) -> None:
        """The command's work is over."""
        self._print(f"done in {self.elapsed():.1f} s")

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def interactive(stream: TextIO | None = None) -> bool:
    """Whether ``stream`` (default stderr) is a terminal: progress is shown there only."""
    stream = stream or sys.stderr
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # replaced or closed streams
        return False
