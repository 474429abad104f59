"""Ctrl-C and SIGTERM during training: finish the current step, then stop with a checkpoint.

The first SIGINT/SIGTERM only sets a flag the loop reads between steps, so an interrupt never
checkpoints a half-done step; a second one exits at once (the last checkpoint stands).
"""

from __future__ import annotations

import os
import signal
import threading
from types import FrameType, TracebackType


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped on SIGINT/SIGTERM (after a checkpoint when it was the first signal)."""


class StopSignals:
    """While active (a ``with`` block on the main thread), SIGINT and SIGTERM request a stop."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, what: str) -> None:
        self.what = what  # names the stage in the messages
        self.received: str | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, kind: type | None, error: BaseException | None, trace: TracebackType | None) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)  # type: ignore[arg-type]
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.received is not None:
            raise TrainingInterrupted(f"{name} again: {self.what} stopped at once; the last checkpoint stands")
        self.received = name
        # os.write, not print: a handler may run while the interrupted code is inside a print.
        os.write(2, f"pyfu: {name}: {self.what} finishes its current step, then writes a checkpoint "
                    "(send it again to exit at once)\n".encode())
