"""Poly learning-rate schedule ``lr_i = lr_0 * (1 - i / i_max) ** power``, stepped per iteration
(the usual reading of the paper's printed ``1 - (i / i_max) ** 0.9``; see docs/training.md)."""

from __future__ import annotations

import torch


class PolySchedule:
    """Sets every parameter group's learning rate from its base rate and the iteration.

    State is the iteration and the base rates only (primitives, safe for ``weights_only`` loads).
    """

    def __init__(self, optimizer: torch.optim.Optimizer, max_iterations: int, power: float = 0.9) -> None:
        if max_iterations < 1:
            raise ValueError("max_iterations must be >= 1")
        self.optimizer = optimizer
        self.max_iterations = int(max_iterations)
        self.power = float(power)
        self.base_lrs = [float(g["lr"]) for g in optimizer.param_groups]
        self.iteration = 0
        self._apply()

    def factor(self, iteration: int) -> float:
        """Multiplier of the base rate at ``iteration`` (1 at 0, 0 at ``max_iterations``)."""
        return max(0.0, 1.0 - iteration / self.max_iterations) ** self.power

    def _apply(self) -> None:
        f = self.factor(self.iteration)
        for group, base in zip(self.optimizer.param_groups, self.base_lrs):
            group["lr"] = base * f

    def step(self) -> None:
        """Advance one iteration."""
        self.iteration += 1
        self._apply()

    def lr(self) -> float:
        """Current learning rate of the first parameter group."""
        return float(self.optimizer.param_groups[0]["lr"])

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "base_lrs": list(self.base_lrs),
                "max_iterations": self.max_iterations, "power": self.power}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        self.base_lrs = [float(v) for v in state["base_lrs"]]
        self._apply()
