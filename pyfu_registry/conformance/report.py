"""Results of the conformance checks: one value per check, gathered into a report per plugin."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class CheckResult:
    """The outcome of one check: which promise, kept or not, and the numbers when not.

    ``detail`` holds a traceback when the check failed because the plugin raised; a
    ``skipped`` check (a missing optional package) counts as passed and says why.
    """

    name: str
    passed: bool
    message: str
    seconds: float = 0.0
    detail: str = ""
    skipped: bool = False

    def line(self) -> str:
        """One line for a terminal: ``PASS name  message (0.12 s)`` (or FAIL, or SKIP)."""
        status = "SKIP" if self.skipped else "PASS" if self.passed else "FAIL"
        return f"{status}  {self.name:<20} {self.message} ({self.seconds:.2f} s)"


@dataclass(frozen=True)
class ConformanceReport:
    """Every check run on one plugin with one set of parameters."""

    plugin: str
    kind: str
    params: dict[str, Any]
    results: tuple[CheckResult, ...] = field(default_factory=tuple)
    #: The input the checks fed the plugin, in words (spec and reference sizes).
    input: str = ""

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.results)

    @property
    def failures(self) -> list[CheckResult]:
        return [r for r in self.results if not r.passed]

    def result(self, name: str) -> CheckResult:
        """The result of the check called ``name`` (KeyError when it did not run)."""
        for r in self.results:
            if r.name == name:
                return r
        raise KeyError(f"check {name!r} did not run on {self.plugin}; ran: {', '.join(r.name for r in self.results)}")

    @property
    def skipped(self) -> list[CheckResult]:
        return [r for r in self.results if r.skipped]

    def summary(self) -> str:
        failed, skipped = len(self.failures), len(self.skipped)
        return (f"{self.plugin}: {len(self.results) - failed - skipped} passed, {failed} failed"
                + (f", {skipped} skipped" if skipped else ""))

    def __str__(self) -> str:
        lines = [f"{self.kind} {self.plugin} params={self.params}"]
        lines += [r.line() for r in self.results]
        lines.append(self.summary())
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``pyfu check-plugin --json``)."""
        return {
            "plugin": self.plugin, "kind": self.kind, "params": self.params, "input": self.input, "passed": self.passed,
            "results": [asdict(r) for r in self.results],
        }
