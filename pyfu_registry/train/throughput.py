"""Loss and timing of a stage's logging windows, and the totals the stage result reports."""

from __future__ import annotations

import time
from dataclasses import dataclass


@dataclass
class ThroughputWindow:
    """One logging window, as the ``train`` record reports it."""

    steps: int
    elapsed: float
    samples: int
    loss: float  # mean per step
    samples_per_s: float
    frozen_s: float  # per timed step
    trainable_s: float  # per timed step
    frozen_total: float
    step_total: float
    timed_steps: int


class Throughput:
    """The current window's loss, samples and step timings, and totals over the counted windows.

    Frozen-forward and trainable-step seconds come from *timed* steps only: every step on the
    CPU, the last step of each window on CUDA (timing a CUDA step needs a synchronize)."""

    def __init__(self) -> None:
        self.total_samples = 0
        self.total_time = 0.0
        self.total_frozen = 0.0
        self.total_step = 0.0
        self.total_timed = 0
        self.total_steps = 0
        self._new_window()

    def _new_window(self) -> None:
        self.loss = 0.0
        self.steps = 0
        self.samples = 0
        self.t0 = time.perf_counter()
        self.frozen = 0.0
        self.step = 0.0
        self.timed = 0

    def add(self, loss: float, samples: int, frozen_s: float | None = None, step_s: float | None = None) -> None:
        """One step: its loss, samples over all ranks and, when timed, frozen-forward and trainable-step seconds."""
        self.loss += loss
        self.steps += 1
        self.samples += samples
        if frozen_s is not None and step_s is not None:
            self.frozen += frozen_s
            self.step += step_s
            self.timed += 1

    def window(self) -> ThroughputWindow:
        """The current window up to now."""
        elapsed = time.perf_counter() - self.t0
        timed = max(self.timed, 1)
        return ThroughputWindow(steps=self.steps, elapsed=elapsed, samples=self.samples,
                                loss=self.loss / self.steps, samples_per_s=self.samples / max(elapsed, 1e-9),
                                frozen_s=self.frozen / timed, trainable_s=self.step / timed,
                                frozen_total=self.frozen, step_total=self.step, timed_steps=self.timed)

    def next_window(self, window: ThroughputWindow, *, count: bool) -> None:
        """Add ``window`` to the totals when ``count``, and start a new one."""
        if count:
            self.total_samples += window.samples
            self.total_time += window.elapsed
            self.total_frozen += window.frozen_total
            self.total_step += window.step_total
            self.total_timed += window.timed_steps
            self.total_steps += window.steps
        self._new_window()

    @property
    def samples_per_s(self) -> float:
        return self.total_samples / max(self.total_time, 1e-9) if self.total_steps else 0.0

    @property
    def frozen_s_per_step(self) -> float:
        return self.total_frozen / self.total_timed if self.total_timed else 0.0

    @property
    def trainable_s_per_step(self) -> float:
        return self.total_step / self.total_timed if self.total_timed else 0.0
